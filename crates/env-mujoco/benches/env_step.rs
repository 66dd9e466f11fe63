//! Steps per second for one distant-agent step: move (turn 5 degrees, alternating
//! left and right so the view stays on the object) + render the patch and the view
//! finder. Runs on the built-in mug, and on the YCB mug when `../shared/ycb` exists.

use std::path::PathBuf;

use cmp_messages::geometry::transform;
use cmp_messages::{Action, Rot3, Vec3};
use criterion::{criterion_group, criterion_main, Criterion};
use env_mujoco::{default_cache_dir, EnvConfig, MujocoEnv, ObjectSource};
use environment::{Environment, ObjectPlacement};

fn bench_source(c: &mut Criterion, label: &str, source: ObjectSource, object: &str) {
    let mut env =
        MujocoEnv::new(EnvConfig::distant(source, default_cache_dir())).expect("environment");
    let placement = ObjectPlacement {
        object: object.into(),
        body_from_model: transform(Rot3::identity(), Vec3::new(0.0, 1.5, 0.0)),
    };
    env.reset(&placement).expect("reset");
    let mut left = true;
    c.bench_function(&format!("distant_step_{label}"), |b| {
        b.iter(|| {
            let action = if left {
                Action::TurnLeft {
                    agent_id: "agent_0".into(),
                    rotation_degrees: 5.0,
                }
            } else {
                Action::TurnRight {
                    agent_id: "agent_0".into(),
                    rotation_degrees: 5.0,
                }
            };
            left = !left;
            env.step(&[action]).expect("step")
        })
    });
}

fn env_step(c: &mut Criterion) {
    bench_source(c, "builtin_mug", ObjectSource::Builtin, "mug");
    let ycb = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"));
    if ycb.is_dir() {
        bench_source(c, "ycb_mug", ObjectSource::Ycb { dir: ycb }, "mug");
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = env_step
}
criterion_main!(benches);
