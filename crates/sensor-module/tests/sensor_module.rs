//! The whole step (ALGORITHM.md 2: extraction, noise, motor-only flag, filter, new colour)
//! through `SensorModule`, on analytic patches.

mod common;

use cmp_messages::geometry::{transform, Rot3, Vec3};
use cmp_messages::State;
use common::*;
use environment::CameraImage;
use sensor_module::noise::NEW_COLOUR_HSV;
use sensor_module::{FeatureName, SensorModule, SensorModuleConfig};

/// A sphere of radius 5 cm seen from 0.1 m above its surface, the camera shifted
/// sideways by `shift_m` (so successive images sense different points).
fn sphere_patch(shift_m: f64) -> CameraImage {
    let centre = object_centre();
    let eye = centre + Vec3::new(shift_m, 0.0, 0.15);
    let body_from_camera = look_at(eye, eye - Vec3::z(), Vec3::y());
    render(
        &[Shape::new(Surface::Sphere {
            centre,
            radius: 0.05,
        })
        .with_rgb([40, 90, 200])],
        body_from_camera,
    )
    .image
}

/// Nothing in view.
fn empty_patch() -> CameraImage {
    render(
        &[],
        look_at(Vec3::new(0.0, 1.5, 0.2), object_centre(), Vec3::y()),
    )
    .image
}

fn module(config: SensorModuleConfig, seed: u64) -> SensorModule {
    SensorModule::new("patch", config, seed).expect("valid config")
}

#[test]
fn a_fixed_seed_gives_the_same_noisy_states() {
    let images: Vec<CameraImage> = (0..4).map(|i| sphere_patch(0.004 * f64::from(i))).collect();
    let run = |seed: u64| -> Vec<State> {
        let mut sm = module(SensorModuleConfig::paper_eval_distant(), seed);
        images.iter().map(|image| sm.step(image, false)).collect()
    };
    let first = run(7);
    assert_eq!(first, run(7));
    assert_ne!(first, run(8));
    // reset(episode_seed) restarts the generator and the filter: the episode replays.
    let mut sm = module(SensorModuleConfig::paper_eval_distant(), 99);
    for image in &images {
        sm.step(image, false);
    }
    sm.reset(7);
    let replay: Vec<State> = images.iter().map(|image| sm.step(image, false)).collect();
    assert_eq!(replay, first);
    // And the noise is really there: the location differs from the noise-free one.
    let clean =
        module(SensorModuleConfig::paper_eval_distant().without_noise(), 7).step(&images[0], false);
    assert_ne!(clean.location, first[0].location);
}

#[test]
fn noise_free_states_carry_the_configured_features() {
    let mut sm = module(SensorModuleConfig::paper_eval_distant().without_noise(), 0);
    let (state, percept) = sm.step_with_percept(&sphere_patch(0.0), false);
    assert!(state.pass_message && state.process_features_in_lm && state.validate().is_ok());
    assert_eq!((state.sender_id.as_str(), state.confidence), ("patch", 1.0));
    let f = &state.non_morphological_features;
    // Paper eval distant features only: hsv and principal_curvatures_log.
    assert!(f.hsv.is_some() && f.principal_curvatures_log.is_some());
    assert!(f.principal_curvatures.is_none() && f.object_coverage.is_none() && f.rgba.is_none());
    let surface = percept.surface.unwrap();
    let [k1, k2] = f.principal_curvatures_log.unwrap();
    assert_eq!(k1, sensor_module::percept::log_sign(surface.curvatures.k1));
    // k2 = -20.29 (ALGORITHM.md 2.4 table), so log k2 = -ln(21.29).
    assert!((k2 + 21.29_f64.ln()).abs() < 0.01, "log k2 = {k2}");
    // skimage hsv of (40, 90, 200): blue max, h = (4 + (40 - 90) / 160) / 6.
    let hsv = f.hsv.unwrap();
    assert!(
        (hsv[0] - (4.0 - 50.0 / 160.0) / 6.0).abs() < 1e-12
            && (hsv[2] - 200.0 / 255.0).abs() < 1e-12
    );
    assert_eq!(state.location, Some(percept.location));
    assert_eq!(
        state.morphological_features.pose_vectors,
        Some(surface.pose_vectors())
    );
    assert_eq!(state.morphological_features.pose_fully_defined, Some(false));

    // The training config sends every curvature feature.
    let training =
        module(SensorModuleConfig::training_distant(), 0).step(&sphere_patch(0.0), false);
    let f = &training.non_morphological_features;
    let [k1, k2] = f.principal_curvatures.unwrap();
    assert_eq!(f.gaussian_curvature, Some(k1 * k2));
    assert_eq!(f.mean_curvature, Some(0.5 * (k1 + k2)));
    assert_eq!(f.mean_curvature_sc, Some(-(0.5 * (k1 + k2)).abs().sqrt()));
    assert_eq!(f.rgba, Some([40, 90, 200, 255]));
    assert!(f.object_coverage.unwrap() > 0.99);
}

#[test]
fn off_object_steps_are_location_only() {
    let mut config = SensorModuleConfig::paper_eval_distant().without_noise();
    config.features.push(FeatureName::ObjectCoverage);
    let state = module(config, 0).step(&empty_patch(), false);
    assert!(state.pass_message && !state.process_features_in_lm);
    assert_eq!(state.morphological_features.on_object, 0.0);
    assert_eq!(state.morphological_features.pose_vectors, None);
    assert_eq!(state.non_morphological_features.object_coverage, Some(0.0));
    assert_eq!(state.non_morphological_features.hsv, None);
    // The location is the far-plane point of the centre pixel.
    assert!((state.location.unwrap() - Vec3::new(0.0, 1.5, 0.2)).norm() > 999.0);
}

#[test]
fn motor_only_steps_are_not_delivered_but_get_location_noise() {
    let mut sm = module(SensorModuleConfig::paper_eval_distant(), 3);
    let image = sphere_patch(0.0);
    let state = sm.step(&image, true);
    assert!(!state.pass_message && state.process_features_in_lm);
    let clean =
        module(SensorModuleConfig::paper_eval_distant().without_noise(), 3).step(&image, true);
    assert_ne!(state.location, clean.location);
    // The filter ignores undelivered steps: the next delivered one is the episode's first.
    assert!(sm.filter().unwrap().reference().is_none());
    assert!(sm.step(&image, false).process_features_in_lm);
}

#[test]
fn the_filter_runs_across_steps_and_resets_per_episode_only() {
    let mut sm = module(SensorModuleConfig::paper_eval_distant().without_noise(), 0);
    let processed: Vec<bool> = [0.0, 0.004, 0.008, 0.012, 0.0]
        .iter()
        .map(|&shift| sm.step(&sphere_patch(shift), false).process_features_in_lm)
        .collect();
    // Sensed points move ~4 mm a step; the 4th is > 1 cm from the 1st; back at the start
    // is > 1 cm from the 4th. A jump does not reset the filter, so no step is "first".
    assert_eq!(processed, [true, false, false, true, true]);
    assert!(!sm.step(&sphere_patch(0.001), false).process_features_in_lm);
    sm.reset(0);
    assert!(sm.step(&sphere_patch(0.001), false).process_features_in_lm);
}

#[test]
fn new_colour_overrides_hsv_of_processed_states() {
    let mut sm = module(
        SensorModuleConfig::paper_eval_distant().with_new_colour(),
        1,
    );
    let first = sm.step(&sphere_patch(0.0), false);
    assert_eq!(first.non_morphological_features.hsv, Some(NEW_COLOUR_HSV));
    // Filtered out: not processed, so its (noisy) hsv is left alone.
    let second = sm.step(&sphere_patch(0.001), false);
    assert!(!second.process_features_in_lm);
    assert_ne!(second.non_morphological_features.hsv, Some(NEW_COLOUR_HSV));
}

#[test]
fn a_non_finite_camera_pose_never_leaks_nan() {
    let mut image = sphere_patch(0.0);
    image.body_from_camera = transform(Rot3::identity(), Vec3::new(f64::NAN, 1.5, 0.2));
    let state = module(SensorModuleConfig::paper_eval_distant(), 0).step(&image, false);
    assert!(state.validate().is_ok());
    assert!(!state.process_features_in_lm);
    assert_eq!(state.location, None);
    assert_eq!(state.morphological_features.pose_vectors, None);
    assert_eq!(state.non_morphological_features, Default::default());
}

#[test]
fn invalid_configs_are_rejected_by_new() {
    let config = SensorModuleConfig {
        pc1_is_pc2_threshold: f64::NAN,
        ..SensorModuleConfig::default()
    };
    let error = SensorModule::new("patch", config, 0).unwrap_err();
    assert!(
        error.to_string().contains("pc1_is_pc2_threshold"),
        "{error}"
    );
}

#[test]
fn motor_only_steps_that_read_no_curvatures_skip_only_the_fit() {
    let image = sphere_patch(0.002);
    // Training configs: no noise, no filter.
    let mut sm = module(SensorModuleConfig::training_distant(), 0);
    let (full_state, full) = sm.step_with_percept_reading(&image, true, true);
    let (lite_state, lite) = sm.step_with_percept_reading(&image, true, false);
    let (f, l) = (full.surface.unwrap(), lite.surface.unwrap());
    assert!(f.curvatures.valid && !l.curvatures.valid);
    // Everything a policy reads on a motor-only step is the full step's.
    assert_eq!(l.normal.normal, f.normal.normal);
    assert_eq!(
        (
            lite.location,
            lite.on_object,
            lite.object_coverage,
            lite.min_mean_depth_m
        ),
        (
            full.location,
            full.on_object,
            full.object_coverage,
            full.min_mean_depth_m
        )
    );
    assert!(!lite_state.pass_message && !full_state.pass_message);
    assert_eq!(lite_state.location, full_state.location);
    let normal = |s: &State| s.morphological_features.pose_vectors.map(|p| p.normal);
    assert_eq!(normal(&lite_state), normal(&full_state));
    // A delivered step always fits.
    let (_, delivered) = sm.step_with_percept_reading(&image, false, false);
    assert!(delivered.surface.unwrap().curvatures.valid);
    // With noise (which draws for the curvature features) and a filter, it fits too.
    let mut noisy = module(SensorModuleConfig::paper_eval_distant(), 0);
    let (_, percept) = noisy.step_with_percept_reading(&image, true, false);
    assert!(percept.surface.unwrap().curvatures.valid);
}
