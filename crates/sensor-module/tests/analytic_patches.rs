//! Issue 3's "must be true" list on analytic patches: planes, spheres, cylinders, saddles,
//! depth gaps and random quadrics, ray-cast into 64x64 patches (tests/common).

mod common;

use cmp_messages::geometry::{angle_between, from_euler_xyz_deg, Rot3, Vec3};
use common::*;
use nalgebra::Unit;
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use sensor_module::{Percept, SensorModuleConfig, SurfaceFeatures};

fn extract(render: &Render) -> Percept {
    Percept::extract(&render.image, &SensorModuleConfig::training_distant())
}

fn features(percept: &Percept) -> &SurfaceFeatures {
    percept.surface.as_ref().expect("features extracted")
}

/// A camera `distance_m` from `target` along `view`, looking at it; `roll_deg` turns the
/// camera about its optical axis (so patches are seen at arbitrary image orientations).
fn camera(
    target: Vec3,
    view: Vec3,
    distance_m: f64,
    roll_deg: f64,
) -> cmp_messages::geometry::Transform {
    let up = if view.y.abs() > 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let roll = Rot3::from_axis_angle(&Unit::new_normalize(view), roll_deg.to_radians());
    look_at(target + view * distance_m, target, roll * up)
}

/// `v` rotated by `angle_deg` about an axis perpendicular to it, chosen by `azimuth_deg`.
fn tilt(v: Vec3, angle_deg: f64, azimuth_deg: f64) -> Vec3 {
    let helper = if v.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let e1 = v.cross(&helper).normalize();
    let e2 = v.cross(&e1);
    let a = azimuth_deg.to_radians();
    let axis = Unit::new_normalize(e1 * a.cos() + e2 * a.sin());
    Rot3::from_axis_angle(&axis, angle_deg.to_radians()) * v
}

/// Angle between two lines (direction sign ignored), degrees.
fn line_angle_deg(a: &Vec3, b: &Vec3) -> f64 {
    let angle = angle_between(a, b).to_degrees();
    angle.min(180.0 - angle)
}

// ---- plane ----------------------------------------------------------------------------

/// A plane through the target, its normal `tilt_deg` away from the viewing direction.
fn check_plane(distance_m: f64, tilt_deg: f64, tilt_azimuth_deg: f64, view: Vec3) {
    let view = view.normalize();
    let normal = tilt(view, tilt_deg, tilt_azimuth_deg);
    let target = object_centre();
    let render = render(
        &[Shape::new(Surface::Plane {
            point: target,
            normal,
        })],
        camera(target, view, distance_m, 17.0),
    );
    let percept = extract(&render);
    let f = features(&percept);
    let label = format!("plane d={distance_m} tilt={tilt_deg} az={tilt_azimuth_deg}");
    assert!(f.valid(), "{label}: invalid fit");
    // Tolerances of issue 3; ALGORITHM.md 2.4 expects < 1e-5 deg with exact mapping.
    let error_deg = angle_between(&f.normal.normal, &normal).to_degrees();
    assert!(error_deg < 1.0, "{label}: normal off by {error_deg} deg");
    let c = &f.curvatures;
    assert!(
        c.k1.abs() < 2.0 && c.k2.abs() < 2.0,
        "{label}: k = {}, {}",
        c.k1,
        c.k2
    );
    assert!(!f.pose_fully_defined, "{label}");
}

#[test]
fn oblique_planes_give_the_normal_and_no_curvature() {
    for distance_m in [0.1, 0.2] {
        for tilt_deg in [0.0, 30.0, 45.0, 60.0] {
            for azimuth_deg in [0.0, 90.0, 200.0] {
                check_plane(distance_m, tilt_deg, azimuth_deg, Vec3::z());
            }
        }
    }
    // Views other than along +z.
    check_plane(0.15, 60.0, 45.0, Vec3::new(1.0, 0.5, -0.3));
    check_plane(0.05, 50.0, 300.0, Vec3::new(0.0, 1.0, 0.0));
}

// ---- sphere ---------------------------------------------------------------------------

/// A sphere of radius `radius_m` seen from `distance_m` above its surface along `view`.
fn check_sphere(radius_m: f64, distance_m: f64, view: Vec3, roll_deg: f64) {
    let view = view.normalize();
    let centre = object_centre();
    let target = centre + view * radius_m;
    let render = render(
        &[Shape::new(Surface::Sphere {
            centre,
            radius: radius_m,
        })],
        camera(target, view, distance_m, roll_deg),
    );
    let percept = extract(&render);
    let f = features(&percept);
    let label = format!("sphere r={radius_m} d={distance_m} view={view:?}");
    assert!(f.valid(), "{label}: invalid fit");
    // ALGORITHM.md 2.4 sign convention: bulging towards the sensor is negative.
    let expected = -1.0 / radius_m;
    for k in [f.curvatures.k1, f.curvatures.k2] {
        assert!(
            (k - expected).abs() < 0.1 * expected.abs(),
            "{label}: k = {k}, expected {expected}"
        );
    }
    assert!(!f.pose_fully_defined, "{label}");
    let true_normal = (percept.location - centre).normalize();
    let error_deg = angle_between(&f.normal.normal, &true_normal).to_degrees();
    assert!(error_deg < 1.0, "{label}: normal off by {error_deg} deg");
}

#[test]
fn spheres_have_equal_negative_curvatures() {
    for distance_m in [0.025, 0.05, 0.1] {
        for (view, roll_deg) in [
            (Vec3::z(), 0.0),
            (Vec3::new(1.0, 1.0, 1.0), 30.0),
            (Vec3::new(-0.2, -1.0, 0.4), 100.0),
        ] {
            check_sphere(0.05, distance_m, view, roll_deg);
        }
    }
}

/// One cell of ALGORITHM.md 2.4's reference table (exact pixel-centre mapping): the
/// curvature of a sphere (`k1 = k2`) or a cylinder (`k2`; `k1 ~ 0`) seen straight
/// on from `distance_m` above its surface.
fn check_reference(surface: &str, distance_m: f64, expected_k: f64) {
    let centre = object_centre();
    let (shape, radius_m) = match surface {
        "sphere" => (
            Surface::Sphere {
                centre,
                radius: 0.05,
            },
            0.05,
        ),
        _ => (
            Surface::Cylinder {
                point: centre,
                axis: Vec3::y(),
                radius: 0.03,
            },
            0.03,
        ),
    };
    let target = centre + Vec3::z() * radius_m;
    let c = features(&extract(&render(
        &[Shape::new(shape)],
        camera(target, Vec3::z(), distance_m, 0.0),
    )))
    .curvatures;
    // The table gives two decimals.
    assert!(
        (c.k2 - expected_k).abs() < 0.01,
        "{surface} at {distance_m}: k2 = {}, table {expected_k}",
        c.k2
    );
    let expected_k1 = if surface == "sphere" { expected_k } else { 0.0 };
    assert!(
        (c.k1 - expected_k1).abs() < 0.01,
        "{surface} at {distance_m}: k1 = {}",
        c.k1
    );
}

#[test]
fn curvatures_match_the_reference_table() {
    // The footprint bias grows with distance: 12 % high for the cylinder at 0.2 m.
    check_reference("sphere", 0.025, -20.02);
    check_reference("sphere", 0.1, -20.29);
    check_reference("sphere", 0.2, -21.35);
    check_reference("cylinder", 0.025, -33.38);
    check_reference("cylinder", 0.1, -34.16);
    check_reference("cylinder", 0.2, -37.45);
}

// ---- cylinder -------------------------------------------------------------------------

/// A cylinder of radius `radius_m` along `axis`, seen along `view` (perpendicular or
/// oblique to the axis) from `distance_m` above its surface.
fn check_cylinder(radius_m: f64, axis: Vec3, view: Vec3, distance_m: f64, roll_deg: f64) {
    let axis = axis.normalize();
    let view = (view - axis * axis.dot(&view)).normalize();
    let point = object_centre();
    let target = point + view * radius_m;
    let render = render(
        &[Shape::new(Surface::Cylinder {
            point,
            axis,
            radius: radius_m,
        })],
        camera(target, view, distance_m, roll_deg),
    );
    let percept = extract(&render);
    let f = features(&percept);
    let label = format!("cylinder axis={axis:?} d={distance_m}");
    assert!(f.valid(), "{label}: invalid fit");
    let c = &f.curvatures;
    let (k_max, k_min, zero_dir) = if c.k1.abs() >= c.k2.abs() {
        (c.k1, c.k2, c.dir2)
    } else {
        (c.k2, c.k1, c.dir1)
    };
    assert!(
        (k_max.abs() - 1.0 / radius_m).abs() < 0.1 / radius_m,
        "{label}: |k_max| = {}",
        k_max.abs()
    );
    assert!(k_min.abs() < 3.0, "{label}: k_min = {k_min}");
    // ALGORITHM.md 2.4: k1 ~ 0 along the axis, k2 = -1/r.
    assert!(k_max < 0.0 && c.k2 == k_max, "{label}: sign");
    let axis_error_deg = line_angle_deg(&zero_dir, &axis);
    assert!(
        axis_error_deg < 5.0,
        "{label}: zero-curvature direction {axis_error_deg} deg off the axis"
    );
    assert!(f.pose_fully_defined, "{label}");
}

#[test]
fn cylinders_have_one_zero_curvature_along_the_axis() {
    for (axis, view, roll_deg) in [
        (Vec3::y(), Vec3::z(), 0.0),
        (Vec3::x(), Vec3::z(), 40.0),
        (Vec3::new(1.0, 1.0, 0.0), Vec3::z(), 0.0),
        (Vec3::new(0.3, -0.2, 1.0), Vec3::new(1.0, 0.0, 0.0), 75.0),
    ] {
        for distance_m in [0.05, 0.1] {
            check_cylinder(0.03, axis, view, distance_m, roll_deg);
        }
    }
}

// ---- saddle ---------------------------------------------------------------------------

/// The saddle `h = (x^2 - y^2) / (2R)` in a frame rotated by `euler_deg`, seen along its
/// normal from `distance_m`.
fn check_saddle(radius_m: f64, euler_deg: [f64; 3], distance_m: f64) {
    let frame = from_euler_xyz_deg(euler_deg);
    let origin = object_centre();
    let c = [0.5 / radius_m, -0.5 / radius_m, 0.0];
    let normal = frame * Vec3::z();
    let render = render(
        &[Shape::new(Surface::Quadric { origin, frame, c })],
        camera(origin, normal, distance_m, 0.0),
    );
    let percept = extract(&render);
    let f = features(&percept);
    let label = format!("saddle R={radius_m} frame={euler_deg:?}");
    assert!(f.valid(), "{label}: invalid fit");
    let k = &f.curvatures;
    assert!(k.k1 > 0.0 && k.k2 < 0.0, "{label}: k = {}, {}", k.k1, k.k2);
    for magnitude in [k.k1.abs(), k.k2.abs()] {
        assert!(
            (magnitude * radius_m - 1.0).abs() < 0.15,
            "{label}: |k| = {magnitude}"
        );
    }
    // ALGORITHM.md 2.4: k1 = +1/R along x.
    let x_error_deg = line_angle_deg(&k.dir1, &(frame * Vec3::x()));
    assert!(x_error_deg < 5.0, "{label}: d1 {x_error_deg} deg off x");
}

#[test]
fn saddles_have_opposite_curvatures() {
    for euler_deg in [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 30.0],
        [20.0, -35.0, 110.0],
        [90.0, 0.0, 45.0],
    ] {
        check_saddle(0.05, euler_deg, 0.1);
    }
    check_saddle(0.1, [10.0, 10.0, 10.0], 0.05);
}

// ---- depth gap ------------------------------------------------------------------------

/// Which side of a depth gap the mask must keep.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kept {
    Near,
    Far,
}

/// A near plane at 0.1 m (normal tilted 30 deg) covering the image half with camera
/// `x >= cut_x_m` (or `x <= cut_x_m` when `near_on_left`), in front of `far_depth_m`
/// (a second plane, or nothing when it is beyond 1 m).
fn check_depth_gap(
    near_on_left: bool,
    cut_x_m: f64,
    far_depth_m: f64,
    kept: Kept,
    centre_on_object: bool,
) {
    let body_from_camera = camera(object_centre(), Vec3::z(), 0.1, 0.0);
    let forward = -camera_backward(&body_from_camera);
    let right = body_from_camera.rotation * Vec3::x();
    let near_point = body_from_camera.translation.vector + forward * 0.1;
    let near_normal = tilt(-forward, 30.0, 0.0);
    let side = if near_on_left { -right } else { right };
    let near = Shape::new(Surface::Plane {
        point: near_point,
        normal: near_normal,
    })
    .keep(near_point + right * cut_x_m, side);
    let mut shapes = vec![near];
    if far_depth_m < 1.0 {
        let far_point = body_from_camera.translation.vector + forward * far_depth_m;
        shapes.push(Shape::new(Surface::Plane {
            point: far_point,
            normal: -forward,
        }));
    }
    let r = render(&shapes, body_from_camera);
    let percept = extract(&r);
    let label = format!("near_on_left={near_on_left} far={far_depth_m}");
    let mask = sensor_module::mask::ObjectMask::new(&r.image, None);
    let expected_shape = match kept {
        Kept::Near => 0,
        Kept::Far => 1,
    };
    let expected: Vec<bool> = r
        .shape_index
        .iter()
        .map(|s| *s == Some(expected_shape))
        .collect();
    assert_eq!(mask.mask, expected, "{label}: mask");
    assert_eq!(mask.far_side, kept == Kept::Far, "{label}");
    let n_expected = expected.iter().filter(|&&m| m).count();
    assert!(
        n_expected > 1000 && n_expected < 3000,
        "{label}: the case does not split the patch"
    );
    assert_eq!(
        percept.object_coverage,
        n_expected as f64 / 4096.0,
        "{label}"
    );
    assert_eq!(percept.on_object, centre_on_object, "{label}");
    if !centre_on_object {
        assert!(
            percept.surface.is_none(),
            "{label}: features extracted off the object"
        );
        return;
    }
    let f = features(&percept);
    let true_normal = if kept == Kept::Near {
        near_normal
    } else {
        -forward
    };
    let error_deg = angle_between(&f.normal.normal, &true_normal).to_degrees();
    assert!(error_deg < 1.0, "{label}: normal off by {error_deg} deg");
    assert!(
        f.valid() && f.curvatures.k1.abs() < 2.0 && f.curvatures.k2.abs() < 2.0,
        "{label}: {f:?}"
    );
}

#[test]
fn depth_gap_keeps_the_near_side_unless_the_centre_is_beyond_it() {
    // The centre pixel sits 0.5 px right of the axis; cut 1 mm to its left or right.
    // Half on the object, half on a background 20 cm behind: the near side, its normal.
    check_depth_gap(false, -0.001, 0.3, Kept::Near, true);
    // The same with the background beyond 1 m (a MuJoCo far-plane miss).
    check_depth_gap(false, -0.001, FAR_PLANE_M, Kept::Near, true);
    // ALGORITHM.md 2.2 (Monty's rule): the centre on the far, on-object side keeps the
    // far side.
    check_depth_gap(true, -0.001, 0.3, Kept::Far, true);
    // The centre on a miss: the near side is kept, nothing is extracted.
    check_depth_gap(true, -0.001, FAR_PLANE_M, Kept::Near, false);
}

// ---- surface agent --------------------------------------------------------------------

#[test]
fn surface_agent_clips_at_5_cm_and_extracts_with_any_coverage() {
    let config = SensorModuleConfig::training_surface();
    let body_from_camera = camera(object_centre(), Vec3::z(), 0.03, 0.0);
    let forward = -camera_backward(&body_from_camera);
    let right = body_from_camera.rotation * Vec3::x();
    let eye = body_from_camera.translation.vector;
    // A plane at 3 cm on the right half, one at 8 cm (beyond the clip) behind.
    let near = Shape::new(Surface::Plane {
        point: eye + forward * 0.03,
        normal: -forward,
    });
    let far = Shape::new(Surface::Plane {
        point: eye + forward * 0.08,
        normal: -forward,
    });
    let r = render(
        &[near.keep(eye + forward * 0.03 - right * 0.0005, right), far],
        body_from_camera,
    );
    let percept = Percept::extract(&r.image, &config);
    let near_pixels = r.shape_index.iter().filter(|s| **s == Some(0)).count();
    assert_eq!(percept.object_coverage, near_pixels as f64 / 4096.0);
    let (min_depth, mean_depth) = percept.min_mean_depth_m.unwrap();
    assert!((min_depth - 0.03).abs() < 1e-6 && (mean_depth - 0.03).abs() < 1e-6);
    assert!(percept.on_object && features(&percept).valid());

    // Centre off the object (near plane on the left only): still extracted, because
    // coverage > 0, but location-only; the invalid pose vectors are Monty's defaults.
    let r = render(
        &[
            near.keep(eye + forward * 0.03 - right * 0.0005, -right),
            far,
        ],
        body_from_camera,
    );
    let percept = Percept::extract(&r.image, &config);
    assert!(!percept.on_object && percept.object_coverage > 0.3);
    let f = features(&percept);
    assert!(!f.valid() && !f.pose_fully_defined);
    assert_eq!(f.normal.normal, Vec3::z());
    assert_eq!(f.curvatures.dir1, Vec3::zeros());
    // The clipped depth puts the off-object location 5 cm ahead.
    assert!((percept.location - (eye + forward * 0.05)).norm() < 1e-3);
    let state = percept.to_state("patch", &config);
    assert!(state.pass_message && !state.process_features_in_lm);
    assert_eq!(state.morphological_features.on_object, 0.0);
    assert!(state
        .non_morphological_features
        .principal_curvatures
        .is_none());
    assert_eq!(
        state.non_morphological_features.min_depth,
        percept.min_mean_depth_m.map(|(min, _)| min)
    );
}

/// Every number a State carries.
fn numbers(state: &cmp_messages::State) -> Vec<f64> {
    let m = &state.morphological_features;
    let f = &state.non_morphological_features;
    let mut all: Vec<f64> = state
        .location
        .iter()
        .flat_map(|l| l.iter().copied())
        .collect();
    if let Some(p) = m.pose_vectors {
        all.extend(p.as_matrix().iter());
    }
    all.push(m.on_object);
    all.extend(f.hsv.iter().flatten());
    all.extend(f.principal_curvatures_log.iter().flatten());
    all.extend(f.principal_curvatures.iter().flatten());
    all.extend(
        [
            f.object_coverage,
            f.min_depth,
            f.mean_depth,
            f.gaussian_curvature,
            f.mean_curvature,
        ]
        .into_iter()
        .chain([f.gaussian_curvature_sc, f.mean_curvature_sc])
        .flatten(),
    );
    all
}

// ---- random quadrics ------------------------------------------------------------------

/// The closest a rendered surface may come to the camera in the random-quadric test.
const MIN_REALISTIC_DEPTH_M: f64 = 0.01;

proptest! {
    // A fixed seed: CI runs the same 96 cases every time (a failure reproduces).
    #![proptest_config(ProptestConfig {
        cases: 96,
        rng_seed: RngSeed::Fixed(0x5eed_0a11),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Random quadric patches at random poses: the emitted State never carries a NaN, and
    /// processed pose vectors are unit rows with n perpendicular to d1 and d2 and
    /// (n, d1, d2) right-handed. d1 and d2 are not exactly orthogonal (ALGORITHM.md 2.4):
    /// |d1 . d2| is bounded by D^2 + E^2 of the fit; (n, d1, n x d1) is a proper rotation.
    #[test]
    fn quadric_patches_give_orthonormal_right_handed_pose_vectors(
        c in [-25.0..25.0f64, -25.0..25.0f64, -25.0..25.0f64],
        euler_deg in [-180.0..180.0f64, -180.0..180.0f64, -180.0..180.0f64],
        view_tilt_deg in 0.0..45.0f64,
        view_azimuth_deg in 0.0..360.0f64,
        distance_m in 0.03..0.2f64,
        roll_deg in 0.0..360.0f64,
    ) {
        let frame = from_euler_xyz_deg(euler_deg);
        let origin = object_centre();
        let view = tilt(frame * Vec3::z(), view_tilt_deg, view_azimuth_deg);
        let r = render(&[Shape::new(Surface::Quadric { origin, frame, c })], camera(origin, view, distance_m, roll_deg));
        let percept = extract(&r);
        // A strongly curved quadric can bend back to within a fraction of a millimetre of
        // the camera; no agent gets that close (the surface agent keeps 2.5 cm), and the
        // fit's condition test (in metres, as Monty's) then rejects the micron-wide patch.
        prop_assume!(percept.min_mean_depth_m.is_some_and(|(min, _)| min >= MIN_REALISTIC_DEPTH_M));
        let state = percept.to_state("patch", &SensorModuleConfig::training_distant());
        prop_assert!(state.validate().is_ok(), "{:?}", state);
        prop_assert!(numbers(&state).iter().all(|x| x.is_finite()), "{:?}", state);
        prop_assert!(percept.on_object);
        prop_assert!(state.process_features_in_lm, "centre on the object but not processed: {:?}", percept);
        let p = state.morphological_features.pose_vectors.unwrap();
        let (n, d1, d2) = (p.normal, p.dir1, p.dir2);
        for row in [n, d1, d2] {
            prop_assert!((row.norm() - 1.0).abs() < 1e-9);
        }
        prop_assert!(n.dot(&d1).abs() < 1e-9 && n.dot(&d2).abs() < 1e-9);
        prop_assert!(d1.cross(&d2).dot(&n) > 0.0, "left-handed");
        let slope = features(&percept).curvatures.slope;
        prop_assert!(d1.dot(&d2).abs() <= slope[0].powi(2) + slope[1].powi(2) + 1e-9,
            "d1.d2 = {} with slope {:?}", d1.dot(&d2), slope);
        let frame = p.body_from_surface().unwrap();
        let m = frame.matrix();
        prop_assert!((m.transpose() * m - nalgebra::Matrix3::identity()).norm() < 1e-9);
        prop_assert!((m.determinant() - 1.0).abs() < 1e-9);
        prop_assert!((frame * Vec3::y() - d1).norm() < 1e-9);
        prop_assert!(n.dot(&camera_backward(&r.image.body_from_camera)) >= 0.0);
    }
}
