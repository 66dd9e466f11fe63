//! Rendering checks against known geometry (issue 2's "must be true" list).

use std::path::{Path, PathBuf};

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz, transform};
use cmp_messages::{Action, Rot3, Vec3};
use env_mujoco::{EnvConfig, EnvError, MujocoEnv, ObjectSource, SensorSpec};
use environment::{CameraImage, Environment, ObjectPlacement};
use nalgebra::{Point3, UnitQuaternion};
use object_assets::mesh::uv_sphere;
use object_assets::ObjectAsset;

const OBJECT_POSITION: [f64; 3] = [0.0, 1.5, 0.0];

fn ycb_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"))
}

fn placement(object: &str, rotation: Rot3) -> ObjectPlacement {
    ObjectPlacement {
        object: object.into(),
        body_from_model: transform(rotation, OBJECT_POSITION.into()),
    }
}

/// A closed axis-aligned box, outward-wound, as an OBJ file.
fn write_box(path: &Path, half: [f64; 3]) {
    let [x, y, z] = half;
    let v: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { -x } else { x },
                if i & 2 == 0 { -y } else { y },
                if i & 4 == 0 { -z } else { z },
            ]
        })
        .collect();
    // Faces as quads (outward, counter-clockwise seen from outside), 1-based.
    let quads = [
        [1, 3, 4, 2],
        [5, 6, 8, 7],
        [1, 2, 6, 5],
        [3, 7, 8, 4],
        [1, 5, 7, 3],
        [2, 4, 8, 6],
    ];
    let mut text = String::new();
    for p in &v {
        text += &format!("v {} {} {}\n", p[0], p[1], p[2]);
    }
    for q in quads {
        text += &format!(
            "f {} {} {}\nf {} {} {}\n",
            q[0], q[1], q[2], q[0], q[2], q[3]
        );
    }
    std::fs::write(path, text).unwrap();
}

fn flat_asset(name: &str, mesh_obj: PathBuf, rgba: [f32; 4], half: [f64; 3]) -> ObjectAsset {
    ObjectAsset {
        name: name.into(),
        mesh_obj,
        texture_png: None,
        rgba,
        bbox_half_extents_m: half,
        source_digest: format!("test-{name}"),
    }
}

fn env_with(config: EnvConfig) -> MujocoEnv {
    MujocoEnv::new(config)
        .expect("a headless GL context (install libegl1 libegl-mesa0 libgl1-mesa-dri)")
}

fn builtin_env(dir: &Path) -> MujocoEnv {
    env_with(EnvConfig::distant(ObjectSource::Builtin, dir))
}

fn on_object_points(image: &CameraImage) -> Vec<Vec3> {
    let mut points = Vec::new();
    for row in 0..image.height {
        for col in 0..image.width {
            if image.depth_m[image.index(row, col)] < 1.0 {
                points.push(image.point_in_body(row, col));
            }
        }
    }
    points
}

#[test]
fn sphere_depth_back_projects_onto_the_sphere() {
    let dir = tempfile::tempdir().unwrap();
    let radius = 0.05;
    let mesh_path = dir.path().join("sphere.obj");
    uv_sphere(radius, 256, 512).write_obj(&mesh_path).unwrap();
    let mut env = builtin_env(dir.path());
    env.add_object(flat_asset(
        "fine_sphere",
        mesh_path,
        [0.7, 0.7, 0.7, 1.0],
        [radius; 3],
    ));
    let obs = env
        .reset(&placement("fine_sphere", Rot3::identity()))
        .unwrap();
    let centre = Vec3::from(OBJECT_POSITION);
    // The patch sees the front cap from 0.2 m; the view finder sees the whole sphere.
    // At 0.15 m the sphere fills the patch and spans about 20 px of the 90 degree view
    // finder (64 px): expect the full 4096 and about 300 points.
    for (id, min_points) in [("patch", 4096), ("view_finder", 200)] {
        let points = on_object_points(obs.image(id).unwrap());
        assert!(
            points.len() >= min_points,
            "{id}: only {} points on the sphere",
            points.len()
        );
        let worst = points
            .iter()
            .map(|p| ((p - centre).norm() - radius).abs())
            .fold(0.0, f64::max);
        // A 256x512 tessellation deviates from the true sphere by at most
        // r (1 - cos(pi/512)) = 0.9 um; depth quantisation is far below that.
        assert!(worst < 1e-3, "{id}: a point lies {worst} m off the sphere");
    }
}

#[test]
fn plane_depth_back_projects_onto_the_plane() {
    let dir = tempfile::tempdir().unwrap();
    let mesh_path = dir.path().join("slab.obj");
    write_box(&mesh_path, [0.2, 0.2, 0.005]);
    let mut env = builtin_env(dir.path());
    env.add_object(flat_asset(
        "slab",
        mesh_path,
        [0.5, 0.5, 0.5, 1.0],
        [0.2, 0.2, 0.005],
    ));
    // Tilt the slab 30 degrees about y: its front face is the plane n.(x - c) = 0.
    let rotation = from_euler_xyz_deg([0.0, 30.0, 0.0]);
    let obs = env.reset(&placement("slab", rotation)).unwrap();
    let normal = rotation * Vec3::z();
    let on_plane = Vec3::from(OBJECT_POSITION) + normal * 0.005;
    for id in ["patch", "view_finder"] {
        let image = obs.image(id).unwrap();
        let points = on_object_points(image);
        assert!(points.len() > 2000, "{id}: {} points", points.len());
        let worst = points
            .iter()
            .map(|p| (p - on_plane).dot(&normal).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-4, "{id}: a point lies {worst} m off the plane");
    }
}

#[test]
fn centre_pixel_is_on_the_object_and_camera_pose_matches_the_mocap_pose() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = builtin_env(dir.path());
    let obs = env.reset(&placement("mug", Rot3::identity())).unwrap();
    let patch = obs.image("patch").unwrap();
    assert!(
        patch.depth_m[patch.index(32, 32)] < 1.0,
        "centre pixel misses the mug"
    );
    assert!(
        patch.depth_m[patch.index(32, 32)] > 0.1,
        "the mug's front is ~0.15 m away"
    );

    // Move the agent through several actions, then compare the camera poses MuJoCo
    // computed with the pose the environment wrote to the mocap body.
    let agent = "agent_0".to_string();
    let actions = [
        Action::TurnLeft {
            agent_id: agent.clone(),
            rotation_degrees: 10.0,
        },
        Action::LookUp {
            agent_id: agent.clone(),
            rotation_degrees: 15.0,
            constraint_degrees: 90.0,
        },
        Action::MoveForward {
            agent_id: agent.clone(),
            distance: 0.03,
        },
    ];
    let obs = env.step(&actions).unwrap();
    let mount = env.agent_pose().body_from_mount();
    for image in &obs.images {
        let delta = mount.inverse() * image.body_from_camera;
        assert!(
            delta.translation.vector.norm() < 1e-9,
            "{}: offset {:?}",
            image.sensor_id,
            delta.translation
        );
        assert!(
            delta.rotation.angle() < 1e-9,
            "{}: rotation off by {}",
            image.sensor_id,
            delta.rotation.angle()
        );
    }
    // The agent-state report agrees with the same pose.
    let state = env.agent_state();
    let patch_pose = state.body_from_agent * state.sensors[0].agent_from_sensor;
    assert!((patch_pose.translation.vector - mount.translation.vector).norm() < 1e-12);
    assert!((patch_pose.rotation.angle_to(&mount.rotation)) < 1e-9);
}

#[test]
fn rendering_some_sensors_gives_the_same_images_as_rendering_all() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = env_with(EnvConfig::surface(ObjectSource::Builtin, dir.path()));
    env.reset(&placement("mug", from_euler_xyz_deg([10.0, 30.0, 0.0])))
        .unwrap();
    let step = |agent_id: &str| {
        vec![Action::MoveTangentially {
            agent_id: agent_id.into(),
            distance: 0.002,
            direction: Vec3::new(1.0, 0.0, 0.0),
        }]
    };
    let all = env.step(&step("agent_0")).unwrap();
    let patch_only = env.step_rendering(&step("agent_0"), &["patch"]).unwrap();
    assert_eq!(patch_only.images.len(), 1);
    assert_eq!(patch_only.images[0].sensor_id, "patch");
    // One more full step from the same start gives the same patch, and the view finder
    // rendered afterwards on its own equals the one a full step returns.
    let finder = env.render_sensor("view_finder").unwrap();
    let mut reference = env_with(EnvConfig::surface(ObjectSource::Builtin, dir.path()));
    reference
        .reset(&placement("mug", from_euler_xyz_deg([10.0, 30.0, 0.0])))
        .unwrap();
    let first = reference.step(&step("agent_0")).unwrap();
    assert_eq!(first, all);
    let second = reference.step(&step("agent_0")).unwrap();
    assert_eq!(second.image("patch"), Some(&patch_only.images[0]));
    assert_eq!(second.image("view_finder"), Some(&finder));
    assert_eq!(second.agent, patch_only.agent);
    assert!(patch_only.images[0].depth_m[32 * 64 + 32] < 1.0);

    let unknown = env.step_rendering(&step("agent_0"), &["eye"]).unwrap_err();
    assert!(unknown.to_string().contains("'eye'"), "{unknown}");
    assert!(env.render_sensor("nose").is_err());
}

/// Switching back to a cached scene after another object's scene was loaded renders
/// exactly what a fresh environment renders.
#[test]
fn a_cached_scene_renders_like_a_freshly_loaded_one() {
    let dir = tempfile::tempdir().unwrap();
    let walk = |env: &mut MujocoEnv, object: &str, rotation: [f64; 3]| {
        let mut all = vec![env
            .reset(&placement(object, from_euler_xyz_deg(rotation)))
            .unwrap()];
        for i in 0..6 {
            let actions = vec![
                Action::MoveForward {
                    agent_id: "agent_0".into(),
                    distance: 0.004,
                },
                Action::OrientHorizontal {
                    agent_id: "agent_0".into(),
                    rotation_degrees: 7.0 + i as f64,
                    left_distance: 0.002,
                    forward_distance: 0.001,
                },
            ];
            all.push(env.step(&actions).unwrap());
        }
        all
    };
    let source = ObjectSource::Ycb { dir: ycb_dir() };
    let mut used = env_with(EnvConfig::surface(source.clone(), dir.path()));
    walk(&mut used, "mug", [40.0, 0.0, 10.0]);
    walk(&mut used, "bowl", [0.0, 70.0, 0.0]);
    let again = walk(&mut used, "mug", [10.0, 20.0, 30.0]);
    let mut fresh = env_with(EnvConfig::surface(source, dir.path()));
    let first = walk(&mut fresh, "mug", [10.0, 20.0, 30.0]);
    // Before the fix the first patch image after switching back to the cached mug
    // scene was another buffer's stale pixels (all 4096 depths differed).
    for (step, (a, b)) in again.iter().zip(&first).enumerate() {
        assert!(a == b, "step {step} differs after a scene-cache hit");
    }
}

#[test]
fn surface_agent_view_finder_sits_behind_the_patch() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = env_with(EnvConfig::surface(ObjectSource::Builtin, dir.path()));
    let obs = env.reset(&placement("can", Rot3::identity())).unwrap();
    let patch = obs.image("patch").unwrap().body_from_camera;
    let finder = obs.image("view_finder").unwrap().body_from_camera;
    let offset = patch.inverse() * Point3::from(finder.translation.vector);
    assert!((offset.coords - Vec3::new(0.0, 0.0, 0.03)).norm() < 1e-9);
}

#[test]
fn flat_colour_renders_true_under_the_headlight() {
    let dir = tempfile::tempdir().unwrap();
    let mesh_path = dir.path().join("block.obj");
    write_box(&mesh_path, [0.05, 0.05, 0.05]);
    let mut env = builtin_env(dir.path());
    let rgba = [0.8, 0.3, 0.1, 1.0];
    env.add_object(flat_asset("block", mesh_path, rgba, [0.05; 3]));
    let obs = env.reset(&placement("block", Rot3::identity())).unwrap();
    let patch = obs.image("patch").unwrap();
    for (row, col) in [(32, 32), (10, 50), (60, 3)] {
        let rgb = patch.rgb_at(row, col);
        for channel in 0..3 {
            let expected = f64::from(rgba[channel]) * 255.0;
            let got = f64::from(rgb[channel]);
            assert!(
                (got - expected).abs() <= 5.0,
                "pixel ({row},{col}) channel {channel}: {got} vs {expected}"
            );
        }
    }
}

/// Renders the object from 14 viewpoints around it (fixed in B) and returns all
/// on-object points mapped into the model frame with the ground-truth placement.
fn model_frame_cloud(env: &mut MujocoEnv, object: &str, rotation: Rot3) -> Vec<Vec3> {
    let placement = placement(object, rotation);
    env.reset(&placement).unwrap();
    let model_from_body = placement.body_from_model.inverse();
    let centre = Vec3::from(OBJECT_POSITION);
    let mut directions: Vec<Vec3> = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut d = Vec3::zeros();
            d[axis] = sign;
            directions.push(d);
        }
    }
    for corner in 0..8 {
        let d = Vec3::new(
            if corner & 1 == 0 { -1.0 } else { 1.0 },
            if corner & 2 == 0 { -1.0 } else { 1.0 },
            if corner & 4 == 0 { -1.0 } else { 1.0 },
        );
        directions.push(d.normalize());
    }
    let mut cloud = Vec::new();
    for d in directions {
        let position = centre + d * 0.3;
        // Look along -d with some up vector not parallel to it.
        let up = if d.y.abs() > 0.9 {
            Vec3::z()
        } else {
            Vec3::y()
        };
        let rotation = UnitQuaternion::face_towards(&d, &up);
        let obs = env
            .step(&[Action::SetAgentPose {
                agent_id: "agent_0".into(),
                location: position,
                rotation_quat_wxyz: quat_to_wxyz(&rotation),
            }])
            .unwrap();
        for p in on_object_points(obs.image("camera").unwrap()) {
            cloud.push((model_from_body * Point3::from(p)).coords);
        }
    }
    cloud
}

/// Mean nearest-neighbour distance from each point of `a` to `b`, over a voxel hash.
fn mean_nn_distance(a: &[Vec3], b: &[Vec3]) -> f64 {
    use std::collections::HashMap;
    let cell = 0.005;
    let key = |p: &Vec3| {
        (
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in b.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    let mut total = 0.0;
    for p in a {
        let (x, y, z) = key(p);
        let mut best = f64::INFINITY;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(ids) = grid.get(&(x + dx, y + dy, z + dz)) {
                        for &i in ids {
                            best = best.min((b[i] - p).norm());
                        }
                    }
                }
            }
        }
        total += best.min(cell);
    }
    total / a.len() as f64
}

#[test]
fn ycb_mug_at_two_rotations_maps_back_to_one_model_cloud() {
    let ycb = ycb_dir();
    assert!(
        ycb.is_dir(),
        "tests need ../shared/ycb beside the checkout: {}",
        ycb.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let mut config = EnvConfig::distant(ObjectSource::Ycb { dir: ycb }, dir.path());
    // One 256x256 camera, 40 degrees wide: about 1 mm per pixel at 0.3 m.
    config.sensors = vec![SensorSpec {
        id: "camera".into(),
        offset_m: [0.0; 3],
        width: 256,
        height: 256,
        tan_half_fov: 0.364,
        max_depth_m: None,
    }];
    let mut env = env_with(config);
    let first = model_frame_cloud(&mut env, "mug", from_euler_xyz_deg([0.0, 0.0, 0.0]));
    let second = model_frame_cloud(&mut env, "mug", from_euler_xyz_deg([35.0, 135.0, 20.0]));
    assert!(first.len() > 20_000 && second.len() > 20_000);
    let chamfer = 0.5 * (mean_nn_distance(&first, &second) + mean_nn_distance(&second, &first));
    eprintln!(
        "Chamfer distance between the two model-frame clouds: {:.3} mm ({} and {} points)",
        chamfer * 1e3,
        first.len(),
        second.len()
    );
    assert!(chamfer < 0.002, "Chamfer distance {chamfer} m");
    // A wrong transform (the transposed rotation) must be far off, or the test is blind.
    let rotation = from_euler_xyz_deg([35.0, 135.0, 20.0]);
    let wrong: Vec<Vec3> = second.iter().map(|p| rotation * rotation * p).collect();
    let wrong_chamfer = 0.5 * (mean_nn_distance(&first, &wrong) + mean_nn_distance(&wrong, &first));
    assert!(
        wrong_chamfer > 2.0 * chamfer.max(0.001),
        "a wrong rotation gives {wrong_chamfer}"
    );
}

#[test]
fn unknown_objects_and_missing_files_are_named_in_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut env = builtin_env(dir.path());
    let err = env
        .reset(&placement("no_such_thing", Rot3::identity()))
        .unwrap_err();
    assert!(matches!(err, EnvError::UnknownObject { .. }), "{err}");
    assert!(err.to_string().contains("no_such_thing"));

    let missing_mesh = dir.path().join("missing.obj");
    env.add_object(flat_asset(
        "ghost",
        missing_mesh.clone(),
        [1.0; 4],
        [0.05; 3],
    ));
    let err = env
        .reset(&placement("ghost", Rot3::identity()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.obj"), "{err}");

    let mesh_path = dir.path().join("box.obj");
    write_box(&mesh_path, [0.05; 3]);
    let mut textured = flat_asset("textured", mesh_path, [1.0; 4], [0.05; 3]);
    textured.texture_png = Some(dir.path().join("missing_texture.png"));
    env.add_object(textured);
    let err = env
        .reset(&placement("textured", Rot3::identity()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing_texture.png"), "{err}");

    // The environment still works after failed loads.
    env.reset(&placement("mug", Rot3::identity())).unwrap();
}

#[test]
fn ycb_directory_without_meshes_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = MujocoEnv::new(EnvConfig::distant(
        ObjectSource::Ycb {
            dir: dir.path().to_owned(),
        },
        dir.path(),
    ))
    .unwrap_err()
    .to_string();
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
}

/// Run in a child process with the Mesa EGL vendor hidden: the error names the packages.
#[test]
fn missing_gl_names_the_packages_to_install() {
    if std::env::var_os("TBS_GL_FAILURE_CHILD").is_some() {
        let dir = tempfile::tempdir().unwrap();
        let err = MujocoEnv::new(EnvConfig::distant(ObjectSource::Builtin, dir.path()))
            .unwrap_err()
            .to_string();
        println!("GL-ERROR: {err}");
        return;
    }
    let output = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "missing_gl_names_the_packages_to_install",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("TBS_GL_FAILURE_CHILD", "1")
        .env("__EGL_VENDOR_LIBRARY_DIRS", "/nonexistent")
        .env("LIBGL_DRIVERS_PATH", "/nonexistent")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let line = stdout
        .lines()
        .find(|l| l.contains("GL-ERROR:"))
        .unwrap_or_else(|| panic!("child printed: {stdout}"));
    assert!(
        line.contains("libegl-mesa0") && line.contains("libgl1-mesa-dri"),
        "{line}"
    );
}

#[test]
fn environments_on_two_threads_render_the_same_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let render = |dir: PathBuf| {
        let mut env = builtin_env(&dir);
        let obs = env
            .reset(&placement("bowl", from_euler_xyz_deg([20.0, 40.0, 0.0])))
            .unwrap();
        obs.image("patch").unwrap().rgb.clone()
    };
    let a = dir.path().to_owned();
    let b = dir.path().to_owned();
    let first = std::thread::spawn(move || render(a)).join().unwrap();
    let second = std::thread::spawn(move || render(b)).join().unwrap();
    assert_eq!(first, second);
}
