//! One distant-agent step on the YCB mug (turn 5 degrees, alternating left and right so
//! the view stays on the object), rendering the patch alone or the patch and the view
//! finder, on the ray-cast backend and on MuJoCo in the same run (one core each).

use std::path::PathBuf;

use cmp_messages::geometry::transform;
use cmp_messages::{Action, Rot3, Vec3};
use criterion::{criterion_group, criterion_main, Criterion};
use environment::config::{EnvConfig, ObjectSource};
use environment::{Environment, ObjectPlacement};

fn ycb() -> ObjectSource {
    ObjectSource::Ycb {
        dir: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb")),
    }
}

fn bench_env<E: Environment>(c: &mut Criterion, name: &str, env: &mut E, sensors: &[&str]) {
    let placement = ObjectPlacement {
        object: "mug".into(),
        body_from_model: transform(Rot3::identity(), Vec3::new(0.0, 1.5, 0.0)),
    };
    env.reset(&placement).expect("reset");
    let mut left = true;
    c.bench_function(name, |b| {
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
            env.step_rendering(&[action], sensors).expect("step")
        })
    });
}

fn steps(c: &mut Criterion) {
    let cache = env_mujoco::default_cache_dir();
    let config = EnvConfig::distant(ycb(), cache);
    let mut raycast = env_raycast::RaycastEnv::new(config.clone()).expect("raycast");
    let mut mujoco = env_mujoco::MujocoEnv::new(config).expect("mujoco");
    for sensors in [&["patch"][..], &["patch", "view_finder"][..]] {
        let label = sensors.join("_and_");
        bench_env(
            c,
            &format!("raycast_ycb_mug_{label}"),
            &mut raycast,
            sensors,
        );
        bench_env(c, &format!("mujoco_ycb_mug_{label}"), &mut mujoco, sensors);
    }
}

criterion_group!(benches, steps);
criterion_main!(benches);
