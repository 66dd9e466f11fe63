//! Steps per second for one distant-agent step: move (turn 5 degrees, alternating
//! left and right so the view stays on the object) + render the patch and the view
//! finder, or the patch alone, with the mesh whole or chunked for frustum culling
//! (`EnvConfig::render_chunk_m`). Runs on the built-in mug, and on the YCB mug when
//! `../shared/ycb` exists.

use std::path::PathBuf;

use cmp_messages::geometry::transform;
use cmp_messages::{Action, Rot3, Vec3};
use criterion::{criterion_group, criterion_main, Criterion};
use env_mujoco::{default_cache_dir, EnvConfig, MujocoEnv, ObjectSource};
use environment::{Environment, ObjectPlacement};

fn bench_source(
    c: &mut Criterion,
    label: &str,
    source: ObjectSource,
    object: &str,
    chunk: Option<f64>,
    patch_only: bool,
) {
    let mut config = EnvConfig::distant(source, default_cache_dir());
    config.render_chunk_m = chunk;
    let mut env = MujocoEnv::new(config).expect("environment");
    let placement = ObjectPlacement {
        object: object.into(),
        body_from_model: transform(Rot3::identity(), Vec3::new(0.0, 1.5, 0.0)),
    };
    env.reset(&placement).expect("reset");
    let mut left = true;
    let name = format!(
        "distant_step_{label}_{}_{}",
        if patch_only {
            "patch"
        } else {
            "patch_and_view_finder"
        },
        if chunk.is_some() { "chunked" } else { "whole" }
    );
    c.bench_function(&name, |b| {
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
            if patch_only {
                env.step_rendering(&[action], &["patch"]).expect("step")
            } else {
                env.step(&[action]).expect("step")
            }
        })
    });
}

fn env_step(c: &mut Criterion) {
    let ycb = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"));
    for chunk in [None, Some(env_mujoco::DEFAULT_RENDER_CHUNK_M)] {
        for patch_only in [false, true] {
            bench_source(
                c,
                "builtin_mug",
                ObjectSource::Builtin,
                "mug",
                chunk,
                patch_only,
            );
            if ycb.is_dir() {
                let source = ObjectSource::Ycb { dir: ycb.clone() };
                bench_source(c, "ycb_mug", source, "mug", chunk, patch_only);
            }
        }
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = env_step
}
criterion_main!(benches);
