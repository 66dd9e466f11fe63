//! Chunked meshes with frustum culling render exactly the pixels of the whole mesh
//! (`EnvConfig::render_chunk_m`, the `chunks` module): same RGB, same depth, for the
//! patch and the view finder, from far and from close, on- and off-object.

use std::path::PathBuf;

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz, transform};
use cmp_messages::{Action, Vec3};
use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{Environment, ObjectPlacement, Observation};
use nalgebra::UnitQuaternion;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBJECT_POSITION: [f64; 3] = [0.0, 1.5, 0.0];

fn ycb() -> ObjectSource {
    ObjectSource::Ycb {
        dir: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb")),
    }
}

fn env(mut config: EnvConfig, chunk: Option<f64>) -> MujocoEnv {
    config.render_chunk_m = chunk;
    MujocoEnv::new(config)
        .expect("a headless GL context (install libegl1 libegl-mesa0 libgl1-mesa-dri)")
}

/// `n` seeded agent poses around the object: at 3 to 30 cm from its centre, looking at
/// a point up to 6 cm off the centre (so some patches miss the object).
fn poses(n: usize, seed: u64) -> Vec<Action> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centre = Vec3::from(OBJECT_POSITION);
    (0..n)
        .map(|_| {
            let d = loop {
                let v = Vec3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                );
                if v.norm() > 0.1 && v.norm() <= 1.0 {
                    break v.normalize();
                }
            };
            let position = centre + d * rng.gen_range(0.03..0.3);
            let target = centre
                + Vec3::new(
                    rng.gen_range(-0.06..0.06),
                    rng.gen_range(-0.06..0.06),
                    rng.gen_range(-0.06..0.06),
                );
            let back = (position - target).normalize();
            let up = if back.y.abs() > 0.9 {
                Vec3::z()
            } else {
                Vec3::y()
            };
            // face_towards points +z along `back`; the cameras look along -z.
            let rotation = UnitQuaternion::face_towards(&back, &up);
            Action::SetAgentPose {
                agent_id: "agent_0".into(),
                location: position,
                rotation_quat_wxyz: quat_to_wxyz(&rotation),
            }
        })
        .collect()
}

/// Renders `object` from `actions` and returns every observation.
fn render_all(env: &mut MujocoEnv, object: &str, actions: &[Action]) -> Vec<Observation> {
    let placement = ObjectPlacement {
        object: object.into(),
        body_from_model: transform(
            from_euler_xyz_deg([30.0, 70.0, 10.0]),
            OBJECT_POSITION.into(),
        ),
    };
    let mut out = vec![env.reset(&placement).unwrap()];
    for a in actions {
        out.push(env.step(std::slice::from_ref(a)).unwrap());
    }
    out
}

/// Asserts identical images and returns how many patch images show the object.
fn assert_same(object: &str, whole: &[Observation], chunked: &[Observation]) -> usize {
    let mut on_object = 0;
    for (step, (a, b)) in whole.iter().zip(chunked).enumerate() {
        assert_eq!(a.images.len(), b.images.len());
        for (x, y) in a.images.iter().zip(&b.images) {
            let rgb_diff = x.rgb.iter().zip(&y.rgb).filter(|(p, q)| p != q).count();
            let depth_diff = x
                .depth_m
                .iter()
                .zip(&y.depth_m)
                .filter(|(p, q)| p.to_bits() != q.to_bits())
                .count();
            assert!(
                rgb_diff == 0 && depth_diff == 0,
                "{object}, step {step}, {}: {rgb_diff} RGB bytes and {depth_diff} depth values differ",
                x.sensor_id
            );
        }
        let patch = &a.images[0];
        if patch.depth_m.iter().any(|&z| z < 1.0) {
            on_object += 1;
        }
    }
    on_object
}

fn check(config: impl Fn() -> EnvConfig, objects: &[&str], seed: u64) {
    let actions = poses(60, seed);
    let mut whole = env(config(), None);
    let mut chunked = env(config(), Some(env_mujoco::DEFAULT_RENDER_CHUNK_M));
    let mut facing_away = 0;
    for object in objects {
        let a = render_all(&mut whole, object, &actions);
        let b = render_all(&mut chunked, object, &actions);
        let seen = assert_same(object, &a, &b);
        // Patches alone: culling leaves most chunks out.
        let before = chunked.culling_stats().expect("a chunked scene");
        facing_away += before.facing_away;
        for action in &actions {
            chunked
                .step_rendering(std::slice::from_ref(action), &["patch"])
                .unwrap();
        }
        let after = chunked.culling_stats().unwrap();
        let share = (after.drawn - before.drawn) as f64 / (after.offered - before.offered) as f64;
        assert!(
            share < 0.5,
            "{object}: patches drew {:.0} % of the chunks",
            100.0 * share
        );
        // The comparison means something: most patches see the object, some do not.
        assert!(
            (10..a.len()).contains(&seen),
            "{object}: {seen} of {} patches on the object",
            a.len()
        );
    }
    // The comparison covered chunks left out as facing away from the camera.
    assert!(
        facing_away > 0,
        "{objects:?}: no chunk was left out as facing away"
    );
}

#[test]
fn chunked_ycb_objects_render_the_same_pixels_as_whole_meshes() {
    let cache = env_mujoco::default_cache_dir();
    check(
        || EnvConfig::distant(ycb(), &cache),
        &["mug", "power_drill", "golf_ball"],
        1,
    );
}

#[test]
fn chunked_surface_agent_views_render_the_same_pixels() {
    let cache = env_mujoco::default_cache_dir();
    // The dice fits in one chunk (its geom then shares the body's inertial frame).
    check(
        || EnvConfig::surface(ycb(), &cache),
        &["banana", "bowl", "dice"],
        2,
    );
}

#[test]
fn chunked_builtin_objects_render_the_same_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().to_owned();
    check(
        || EnvConfig::distant(ObjectSource::Builtin, &path),
        &["mug", "spoon"],
        3,
    );
}

#[test]
fn a_relative_cache_dir_gets_chunked_meshes() {
    // Integration tests run in the crate's folder; the workspace's target/ is ignored.
    let relative = PathBuf::from("../../target/tbs-test-relative-cache");
    let mut env = env(
        EnvConfig::distant(ObjectSource::Builtin, &relative),
        Some(env_mujoco::DEFAULT_RENDER_CHUNK_M),
    );
    env.reset(&ObjectPlacement {
        object: "mug".into(),
        body_from_model: transform(from_euler_xyz_deg([0.0; 3]), OBJECT_POSITION.into()),
    })
    .unwrap();
    assert!(env.culling_stats().is_some(), "the mug was rendered whole");
}

/// A patch's `max_depth_m` (the surface agent's clip) leaves out the chunks beyond it:
/// every pixel nearer than it, and every view-finder pixel, is the whole mesh's; the
/// pixels beyond it read at least `max_depth_m`; and fewer chunks are drawn.
#[test]
fn a_patch_max_depth_changes_no_pixel_nearer_than_it() {
    const MAX_DEPTH_M: f64 = 0.05;
    let cache = env_mujoco::default_cache_dir();
    let limited_config = || {
        let mut config = EnvConfig::surface(ycb(), &cache);
        config.sensors[0].max_depth_m = Some(MAX_DEPTH_M);
        config
    };
    let mut whole = env(EnvConfig::surface(ycb(), &cache), None);
    let mut full = env(
        EnvConfig::surface(ycb(), &cache),
        Some(env_mujoco::DEFAULT_RENDER_CHUNK_M),
    );
    let mut limited = env(limited_config(), Some(env_mujoco::DEFAULT_RENDER_CHUNK_M));
    // Close views, so that many patches see the surface within the limit.
    let actions = poses(80, 4);
    let (mut near_pixels, mut beyond_pixels, mut changed_beyond) = (0usize, 0usize, 0usize);
    for object in ["mug", "power_drill"] {
        let a = render_all(&mut whole, object, &actions);
        let b = render_all(&mut limited, object, &actions);
        render_all(&mut full, object, &actions);
        for (step, (x, y)) in a.iter().zip(&b).enumerate() {
            let (patch, limited_patch) = (&x.images[0], &y.images[0]);
            for (i, (&z, &z_limited)) in
                patch.depth_m.iter().zip(&limited_patch.depth_m).enumerate()
            {
                if f64::from(z) < MAX_DEPTH_M {
                    near_pixels += 1;
                    assert_eq!(
                        (z.to_bits(), &patch.rgb[3 * i..3 * i + 3]),
                        (z_limited.to_bits(), &limited_patch.rgb[3 * i..3 * i + 3]),
                        "{object}, step {step}, pixel {i}: a pixel nearer than the limit changed"
                    );
                } else {
                    assert!(
                        f64::from(z_limited) >= MAX_DEPTH_M,
                        "{object}, step {step}, pixel {i}: {z_limited} m, beyond {MAX_DEPTH_M} m before"
                    );
                    if z < 1.0 {
                        beyond_pixels += 1;
                        changed_beyond += usize::from(z_limited.to_bits() != z.to_bits());
                    }
                }
            }
            // The view finder has no limit.
            let (finder, limited_finder) = (&x.images[1], &y.images[1]);
            assert!(
                finder.rgb == limited_finder.rgb
                    && finder
                        .depth_m
                        .iter()
                        .map(|z| z.to_bits())
                        .eq(limited_finder.depth_m.iter().map(|z| z.to_bits())),
                "{object}, step {step}: the view finder changed"
            );
        }
    }
    println!("{near_pixels} pixels nearer, {beyond_pixels} beyond, {changed_beyond} changed");
    let (limited, full) = (
        limited.culling_stats().unwrap(),
        full.culling_stats().unwrap(),
    );
    let (drawn, drawn_full) = (limited.drawn, full.drawn);
    assert_eq!(limited.offered, full.offered);
    assert!(
        drawn < drawn_full,
        "{drawn} chunks drawn with the limit, {drawn_full} without"
    );
    // The test means something: pixels on both sides of the limit, and some of those
    // beyond it now show the background.
    assert!(
        near_pixels > 10_000,
        "{near_pixels} pixels nearer than the limit"
    );
    assert!(
        beyond_pixels > 10_000,
        "{beyond_pixels} object pixels beyond the limit"
    );
    assert!(changed_beyond > 0, "no pixel beyond the limit changed");
}
