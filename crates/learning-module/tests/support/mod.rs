//! Helpers of the learning module's tests, benchmarks and examples: the synthetic
//! objects and walks ([`synthetic`], re-exported here), the small test memories, and
//! the benchmarks' memory ([`bench_memory`]).

#![allow(dead_code)] // each test binary uses a different part of the support module

use cmp_messages::geometry::from_euler_xyz_deg;
use learning_module::{Learner, LearnerConfig, LearningModule, ModelStore};
use rand::Rng;

pub mod bench_memory;
pub mod synthetic;

pub use synthetic::*;

/// The test memory: each object learned from `episodes` supervised episodes of
/// `points_per_episode` noise-free samples, at the first training rotations.
pub fn learn_objects(
    objects: &[SyntheticObject],
    config: &LearnerConfig,
    episodes: usize,
    points_per_episode: usize,
    rng: &mut impl Rng,
) -> ModelStore {
    let mut store = ModelStore::new();
    let mut learner = Learner::new(config.clone()).unwrap();
    for euler in cmp_messages::geometry::TRAINING_ROTATIONS_EULER_XYZ_DEG
        .iter()
        .take(episodes)
    {
        let body_from_model = from_euler_xyz_deg(*euler);
        for object in objects {
            let points = object.sample(points_per_episode, rng);
            learn_episode(
                &mut learner,
                &mut store,
                &object.name,
                &body_from_model,
                &points,
                |_, _| {},
            );
        }
    }
    store
}

/// The bits of the evidence of every hypothesis of `lm`, per object.
pub fn evidence_bits(lm: &LearningModule) -> Vec<Vec<u64>> {
    (0..lm.store().len())
        .map(|m| {
            lm.hypotheses(m)
                .evidence()
                .iter()
                .map(|e| e.to_bits())
                .collect()
        })
        .collect()
}

/// The mug, the rounded box and the cylinder, learned at 2 rotations from 1000 points
/// each: the small memory of the recognition, voting and terminal-rule tests.
pub fn three_object_memory(rng: &mut impl Rng) -> std::sync::Arc<ModelStore> {
    std::sync::Arc::new(learn_objects(
        &[mug(), rounded_box(), cylinder()],
        &LearnerConfig::default(),
        2,
        1000,
        rng,
    ))
}
