//! The sphere and cylinder cases of issue 3, rendered through the real MuJoCo
//! environment instead of ray-cast analytically.

use std::path::Path;

use cmp_messages::geometry::{angle_between, quat_to_wxyz, transform, Rot3, Vec3};
use cmp_messages::Action;
use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{Environment, ObjectPlacement};
use object_assets::mesh::{revolve, uv_sphere, Mesh};
use object_assets::ObjectAsset;
use sensor_module::{Percept, SensorModuleConfig};

const CENTRE: [f64; 3] = [0.0, 1.5, 0.0];

fn asset(dir: &Path, name: &str, mesh: &Mesh) -> ObjectAsset {
    let path = dir.join(format!("{name}.obj"));
    mesh.write_obj(&path).unwrap();
    ObjectAsset {
        name: name.into(),
        mesh_obj: path,
        texture_png: None,
        rgba: [0.6, 0.6, 0.6, 1.0],
        bbox_half_extents_m: [0.1; 3],
        source_digest: format!("test-{name}"),
    }
}

/// Renders `asset` with the patch `distance_m` in front of the surface point
/// `surface_point`, looking along -z, and extracts the percept.
fn percept_at(dir: &Path, asset: ObjectAsset, agent_position: Vec3) -> Percept {
    let mut env =
        MujocoEnv::new(EnvConfig::distant(ObjectSource::Builtin, dir)).expect("headless GL");
    let name = asset.name.clone();
    env.add_object(asset);
    env.reset(&ObjectPlacement {
        object: name,
        body_from_model: transform(Rot3::identity(), CENTRE.into()),
    })
    .unwrap();
    let obs = env
        .step(&[Action::SetAgentPose {
            agent_id: "agent_0".into(),
            location: agent_position,
            rotation_quat_wxyz: quat_to_wxyz(&cmp_messages::Quat::identity()),
        }])
        .unwrap();
    Percept::extract(
        obs.image("patch").unwrap(),
        &SensorModuleConfig::training_distant(),
    )
}

#[test]
fn rendered_sphere_curvatures_are_minus_one_over_r() {
    let dir = tempfile::tempdir().unwrap();
    let radius = 0.05;
    let sphere = asset(dir.path(), "sphere5", &uv_sphere(radius, 256, 512));
    // The front of the sphere is at z = 0.05; the patch is 0.1 m in front of it.
    let percept = percept_at(dir.path(), sphere, Vec3::new(0.0, 1.5, 0.15));
    let surface = percept.surface.expect("features extracted");
    assert!(surface.valid());
    let k = -1.0 / radius;
    for (name, value) in [("k1", surface.curvatures.k1), ("k2", surface.curvatures.k2)] {
        assert!(
            (value - k).abs() < 0.1 * k.abs(),
            "{name} = {value}, expected {k} +- 10%"
        );
    }
    assert!(!surface.pose_fully_defined);
    // The normal at the front of the sphere points at the camera (+z).
    assert!(angle_between(&surface.normal.normal, &Vec3::z()).to_degrees() < 1.0);
}

#[test]
fn rendered_cylinder_has_one_zero_curvature_along_the_axis() {
    let dir = tempfile::tempdir().unwrap();
    let radius = 0.03;
    let half_height = 0.08;
    // A closed cylinder about y (revolve's axis).
    let mesh = revolve(
        &[
            [0.0, -half_height],
            [radius, -half_height],
            [radius, half_height],
            [0.0, half_height],
        ],
        1024,
    );
    let cylinder = asset(dir.path(), "cylinder3", &mesh);
    let percept = percept_at(dir.path(), cylinder, Vec3::new(0.0, 1.5, radius + 0.1));
    let surface = percept.surface.expect("features extracted");
    assert!(surface.valid());
    let c = surface.curvatures;
    let (k_max, k_min, dir_min) = if c.k1.abs() >= c.k2.abs() {
        (c.k1, c.k2, c.dir2)
    } else {
        (c.k2, c.k1, c.dir1)
    };
    assert!(
        (k_max.abs() - 1.0 / radius).abs() < 0.1 / radius,
        "|k_max| = {}",
        k_max.abs()
    );
    assert!(k_min.abs() < 3.0, "|k_min| = {}", k_min.abs());
    let axis_error = angle_between(&dir_min, &Vec3::y()).min(angle_between(&-dir_min, &Vec3::y()));
    assert!(
        axis_error.to_degrees() < 5.0,
        "zero-curvature direction {} deg off the axis",
        axis_error.to_degrees()
    );
    assert!(surface.pose_fully_defined);
}
