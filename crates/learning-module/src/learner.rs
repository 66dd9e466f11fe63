//! Supervised learning from CMP States (ALGORITHM.md 3.3): buffer the processed
//! percepts of an episode, then build or extend the object's model with the ground truth.

use cmp_messages::{Rot3, State, Vec3};

use crate::config::LearnerConfig;
use crate::observation::FeatureObservation;
use crate::store::ModelStore;
use crate::LmError;

/// Buffers one training episode's processed States (3.3) and writes them into a
/// [`ModelStore`] at the episode end (3.2 to 3.5).
#[derive(Debug, Clone)]
pub struct Learner {
    config: LearnerConfig,
    buffer: Vec<FeatureObservation>,
}

impl Learner {
    /// A learner; the config is validated here.
    pub fn new(config: LearnerConfig) -> Result<Self, LmError> {
        config.validate()?;
        Ok(Self {
            config,
            buffer: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// Buffers `state` if it processes features (location-only States are ignored).
    /// Returns whether it was buffered.
    pub fn observe(&mut self, state: &State) -> Result<bool, LmError> {
        if !state.pass_message {
            return Ok(false);
        }
        match FeatureObservation::from_state(state)? {
            Some(o) => {
                self.buffer.push(o);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// The observations buffered so far this episode.
    pub fn buffered(&self) -> &[FeatureObservation] {
        &self.buffer
    }

    /// Ends the episode: learns the buffer as `object` placed at
    /// `(body_from_model, position)` and clears it. Returns the number of points added.
    pub fn finish_episode(
        &mut self,
        store: &mut ModelStore,
        object: &str,
        body_from_model: &Rot3,
        position: &Vec3,
    ) -> usize {
        self.finish_episode_counted(store, object, body_from_model, position, None)
    }

    /// [`Self::finish_episode`], adding the learning's operations to `flops` when given
    /// (ALGORITHM.md 8.10).
    pub fn finish_episode_counted(
        &mut self,
        store: &mut ModelStore,
        object: &str,
        body_from_model: &Rot3,
        position: &Vec3,
        flops: Option<&mut cmp_messages::flops::Flops>,
    ) -> usize {
        let added = store.learn_episode_counted(
            &self.config,
            object,
            body_from_model,
            position,
            &self.buffer,
            flops,
        );
        tracing::debug!(
            object,
            buffered = self.buffer.len(),
            added,
            "learned episode"
        );
        self.buffer.clear();
        added
    }

    /// Drops the buffer without learning.
    pub fn reset(&mut self) {
        self.buffer.clear();
    }
}
