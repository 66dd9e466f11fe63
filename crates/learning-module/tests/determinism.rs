//! Inference is a pure function of (models, config, States): bit-identical across thread
//! counts and across a save/load round trip of the models (issue 4).

mod support;

use std::sync::Arc;

use cmp_messages::geometry::sample_uniform_rotation;
use learning_module::{
    LearnerConfig, LearningModule, LmConfig, ModelStore, StepResult, StoreError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::*;

/// Every step's result plus the final evidence of every hypothesis, as bits.
fn run(store: Arc<ModelStore>, states: &[cmp_messages::State]) -> (Vec<StepResult>, Vec<Vec<u64>>) {
    let mut lm = LearningModule::new(LmConfig::default(), store).unwrap();
    let results: Vec<StepResult> = states.iter().map(|s| lm.step(s).unwrap()).collect();
    (results, evidence_bits(&lm))
}

fn fixture() -> (ModelStore, Vec<cmp_messages::State>) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let store = learn_objects(
        &[mug(), rounded_box(), cylinder()],
        &LearnerConfig::default(),
        2,
        800,
        &mut rng,
    );
    let cloud = mug().sample(10_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let noise = Noise {
        location_m: 0.002,
        pose_deg: 2.0,
    };
    let mut states = noisy_surface_walk(&cloud, 30, &body_from_model, noise, &mut rng);
    // A location-only State in the middle (4.2).
    states[10].process_features_in_lm = false;
    (store, states)
}

#[test]
fn serial_and_parallel_inference_are_bit_identical() {
    let (store, states) = fixture();
    let store = Arc::new(store);
    let in_pool = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run(store.clone(), &states))
    };
    let one = in_pool(1);
    let two = in_pool(2);
    assert_eq!(one.1, two.1);
    assert_eq!(one.0, two.0);
    assert!(!one.0[10].processed);
    assert!(one.0.iter().any(|r| r.hypotheses_updated > 0));
}

#[test]
fn save_load_infer_is_bit_identical_and_corruption_is_an_error() {
    let (store, states) = fixture();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("memory.lmm");
    store.save(&path).unwrap();
    let loaded = ModelStore::load(&path).unwrap();
    assert_eq!(loaded, store);
    assert_eq!(
        run(Arc::new(store), &states),
        run(Arc::new(loaded), &states)
    );

    let bytes = std::fs::read(&path).unwrap();
    let mut flipped = bytes.clone();
    let middle = bytes.len() / 2;
    flipped[middle] ^= 0x01;
    std::fs::write(&path, &flipped).unwrap();
    assert!(matches!(
        ModelStore::load(&path),
        Err(StoreError::ChecksumMismatch { .. })
    ));
    std::fs::write(&path, &bytes[..bytes.len() - 7]).unwrap();
    let err = ModelStore::load(&path).unwrap_err();
    assert!(matches!(err, StoreError::Truncated { .. }), "{err}");
    assert!(err.to_string().contains("memory.lmm"));
}

#[test]
fn burst_sampling_serial_and_parallel_are_bit_identical() {
    let (store, states) = fixture();
    let store = Arc::new(store);
    let config = LmConfig {
        hypotheses_updater: learning_module::HypothesesUpdater::BurstSampling,
        evidence_threshold_config: learning_module::EvidenceThreshold::All,
        ..LmConfig::default()
    };
    let in_pool = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut lm = LearningModule::new(config.clone(), store.clone()).unwrap();
            let results: Vec<StepResult> = states.iter().map(|s| lm.step(s).unwrap()).collect();
            let bits: Vec<Vec<u64>> = (0..store.len())
                .map(|m| {
                    let h = lm.hypotheses(m);
                    h.evidence()
                        .iter()
                        .chain(h.locations().iter().flatten())
                        .map(|e| e.to_bits())
                        .collect()
                })
                .collect();
            (results, bits)
        })
    };
    let one = in_pool(1);
    assert_eq!(one, in_pool(2));
    assert!(one.0.iter().any(|r| r.hypotheses_updated > 0));
}

/// Location-only States displace every hypothesis by `R_k d` (ALGORITHM.md 4.2); the
/// LM queues these displacements, and the locations it reports must be exactly the
/// eagerly displaced ones.
#[test]
fn location_only_steps_displace_hypotheses_exactly() {
    let (store, mut states) = fixture();
    states[11].process_features_in_lm = false;
    let mut lm = LearningModule::new(LmConfig::default(), Arc::new(store)).unwrap();
    for s in &states[..10] {
        lm.step(s).unwrap();
    }
    let snapshot = |lm: &LearningModule| -> Vec<Vec<[f64; 3]>> {
        (0..lm.store().len())
            .map(|m| lm.hypotheses(m).locations().to_vec())
            .collect()
    };
    let mut expected = snapshot(&lm);
    for i in [10, 11] {
        let d = states[i].location.unwrap() - states[i - 1].location.unwrap();
        let r = lm.step(&states[i]).unwrap();
        assert!(!r.processed);
        for (m, locations) in expected.iter_mut().enumerate() {
            for (x, rot) in locations.iter_mut().zip(lm.hypotheses(m).rotations()) {
                x[0] += rot[0] * d.x + rot[1] * d.y + rot[2] * d.z;
                x[1] += rot[3] * d.x + rot[4] * d.y + rot[5] * d.z;
                x[2] += rot[6] * d.x + rot[7] * d.y + rot[8] * d.z;
            }
        }
        assert_eq!(snapshot(&lm), expected, "after state {i}");
    }
    // The next processed step applies the same displacements before its own.
    let d = states[12].location.unwrap() - states[11].location.unwrap();
    lm.step(&states[12]).unwrap();
    for (m, locations) in expected.iter_mut().enumerate() {
        for (x, rot) in locations.iter_mut().zip(lm.hypotheses(m).rotations()) {
            x[0] += rot[0] * d.x + rot[1] * d.y + rot[2] * d.z;
            x[1] += rot[3] * d.x + rot[4] * d.y + rot[5] * d.z;
            x[2] += rot[6] * d.x + rot[7] * d.y + rot[8] * d.z;
        }
    }
    assert_eq!(snapshot(&lm), expected, "after the processed state 12");
}
