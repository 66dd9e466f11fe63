//! Environments on two threads render on two EGL displays, that is two llvmpipe screens
//! (Mesa 22.3 walks every context of a screen when one maps a resource, which crashed
//! two-worker runs), and give exactly the pixels one thread gives alone. The only test
//! of its binary, so that no other test's thread holds a display meanwhile.

use std::path::Path;
use std::sync::{Arc, Barrier};

use cmp_messages::geometry::{from_euler_xyz_deg, transform};
use cmp_messages::Action;
use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{Environment, ObjectPlacement, Observation};

fn placement(object: &str) -> ObjectPlacement {
    ObjectPlacement {
        object: object.into(),
        body_from_model: transform(
            from_euler_xyz_deg([20.0, 40.0, 0.0]),
            [0.0, 1.5, 0.0].into(),
        ),
    }
}

/// Renders the built-in mug and spoon, alternating (so scenes are loaded and evicted
/// while the other thread renders), from a fixed sequence of small turns.
fn render(env: &mut MujocoEnv, rounds: usize) -> Vec<Observation> {
    let mut out = Vec::new();
    for round in 0..rounds {
        let object = if round % 2 == 0 { "mug" } else { "spoon" };
        out.push(env.reset(&placement(object)).unwrap());
        for i in 0..20 {
            let action = if i % 2 == 0 {
                Action::TurnLeft {
                    agent_id: "agent_0".into(),
                    rotation_degrees: 1.0,
                }
            } else {
                Action::LookUp {
                    agent_id: "agent_0".into(),
                    rotation_degrees: 1.0,
                    constraint_degrees: 90.0,
                }
            };
            out.push(env.step(&[action]).unwrap());
        }
    }
    out
}

fn config(cache: &Path) -> EnvConfig {
    let mut config = EnvConfig::distant(ObjectSource::Builtin, cache);
    // Evict scenes while rendering.
    config.scene_cache_size = 1;
    config
}

fn same_pixels(a: &[Observation], b: &[Observation]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.images.len() == y.images.len()
                && x.images.iter().zip(&y.images).all(|(p, q)| {
                    p.rgb == q.rgb
                        && p.depth_m
                            .iter()
                            .map(|z| z.to_bits())
                            .eq(q.depth_m.iter().map(|z| z.to_bits()))
                })
        })
}

#[test]
fn two_threads_render_on_their_own_displays_with_the_same_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().to_owned();
    // Convert the assets once, on a thread that ends (releasing its display) before the
    // two start.
    let alone = {
        let cache = cache.clone();
        std::thread::spawn(move || render(&mut MujocoEnv::new(config(&cache)).unwrap(), 4))
            .join()
            .unwrap()
    };
    let barrier = Arc::new(Barrier::new(2));
    let threads: Vec<_> = (0..2)
        .map(|_| {
            let (barrier, cache) = (barrier.clone(), cache.clone());
            std::thread::spawn(move || {
                let mut env = MujocoEnv::new(config(&cache)).unwrap();
                // Both threads hold a display before either renders.
                barrier.wait();
                let observations = render(&mut env, 4);
                (env.gl_display(), observations)
            })
        })
        .collect();
    let results: Vec<(usize, Vec<Observation>)> =
        threads.into_iter().map(|t| t.join().unwrap()).collect();
    if env_mujoco::gl_display_count().unwrap() == 2 {
        assert_ne!(
            results[0].0, results[1].0,
            "both threads rendered on one display"
        );
    }
    for (display, observations) in &results {
        assert!(
            same_pixels(&alone, observations),
            "display {display} rendered other pixels than one thread alone"
        );
    }
}
