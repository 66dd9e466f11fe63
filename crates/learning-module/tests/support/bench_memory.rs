//! The synthetic memory of the issue 4 benchmark (`benches/lm_step.rs`) and of the
//! `lm_step_quick` example: mugs, boxes and cylinders with random sizes and hues, and a
//! noisy surface walk over object 0.

use cmp_messages::geometry::sample_uniform_rotation;
use cmp_messages::State;
use learning_module::{
    EvidenceThreshold, FeatureObservation, HypothesesUpdater, LmConfig, ModelStore, ObjectModel,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::*;

/// `objects` objects: mugs, boxes and cylinders with random sizes (0.7 to 1.3 times the
/// test objects) and hues, each sampled at exactly `points` points in its model frame.
/// Also returns a dense independent sample of object 0's surface for the walk.
pub fn memory(
    objects: usize,
    points: usize,
    rng: &mut ChaCha8Rng,
) -> (ModelStore, Vec<SurfacePoint>) {
    let mut store = ModelStore::new();
    let mut walk_cloud = Vec::new();
    for i in 0..objects {
        let base = match i % 3 {
            0 => mug(),
            1 => rounded_box(),
            _ => cylinder(),
        };
        let scale = rng.gen_range(0.7..1.3);
        let hue_shift = rng.gen::<f64>();
        let scaled: Vec<SurfacePoint> = base
            .sample(if i == 0 { points + 20_000 } else { points }, rng)
            .iter()
            .map(|p| {
                let mut p = *p;
                p.location *= scale;
                p.k1 /= scale;
                p.k2 /= scale;
                p.hsv[0] = (p.hsv[0] + hue_shift).fract();
                p
            })
            .collect();
        if i == 0 {
            walk_cloud = scaled[points..].to_vec();
        }
        let observations: Vec<FeatureObservation> = scaled[..points]
            .iter()
            .map(|p| FeatureObservation {
                location: p.location + object_position(),
                pose_vectors: p.pose_vectors(),
                pose_fully_defined: p.pose_fully_defined(),
                hsv: Some(p.hsv),
                principal_curvatures_log: Some(p.curvatures_log()),
            })
            .collect();
        store.insert(ObjectModel::from_points(
            format!("object_{i}"),
            object_position(),
            &observations,
        ));
    }
    (store, walk_cloud)
}

/// A noisy walk (2 mm, 2 degrees) of `steps` States over object 0 at a random rotation.
pub fn noisy_walk(cloud: &[SurfacePoint], steps: usize, rng: &mut ChaCha8Rng) -> Vec<State> {
    let body_from_model = sample_uniform_rotation(rng);
    noisy_surface_walk(cloud, steps, &body_from_model, WALK_NOISE, rng)
}

/// The benchmarks' LM config: the paper default (default updater, "80%" threshold), or
/// Monty HEAD's burst sampling (4.6) with the evidence threshold "all".
pub fn lm_config(burst: bool) -> LmConfig {
    if burst {
        LmConfig {
            hypotheses_updater: HypothesesUpdater::BurstSampling,
            evidence_threshold_config: EvidenceThreshold::All,
            ..LmConfig::default()
        }
    } else {
        LmConfig::default()
    }
}

/// Steps of the benchmark episode not timed (issue 4: "after the first 5 steps").
pub const WARM_UP_STEPS: usize = 5;

/// States of the benchmark episode: the warm-up, then the 31 timed steps.
pub const EPISODE_STEPS: usize = 36;

/// The benchmark walks' noise: 2 mm, 2 degrees.
pub const WALK_NOISE: Noise = Noise {
    location_m: 0.002,
    pose_deg: 2.0,
};

/// The machine a benchmark runs on, for its report: the CPU model, the logical CPUs
/// this process may use, and the last-level cache, from Linux's `/proc/cpuinfo` and
/// `/sys` (each part "unknown" where those are not readable, e.g. on other systems).
/// Timings from different CPUs of the same core count differ by 2x and more.
pub fn machine() -> String {
    provenance::machine()
}
