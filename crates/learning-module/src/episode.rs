//! The learning-module side of an evaluation episode, shared by the orchestrator's
//! episode engine (`orchestrator::engine::evaluate`, States from an environment) and
//! the stream replay (`orchestrator::replay`, States from a file): one LM with the
//! single-LM terminal rule (ALGORITHM.md 4.4) or several voting with the multi-LM
//! rule (5.4), the episode's step limits, the time-out, and the one outcome rule of
//! 8.9. The end-of-step checks live here and nowhere else, so that a replayed
//! episode ends where the recorded one did.

use cmp_messages::{Rot3, State};
use stream::Outcome;

use crate::config::ConfigError;
use crate::lm::{Detection, LearningModule, StepResult};
use crate::outcome::{episode_outcome, outcome_of};
use crate::voting::{VotingConfig, VotingLms};
use crate::LmError;

/// The learning modules of an episode.
#[derive(Debug)]
pub enum EpisodeLms {
    /// One LM, which checks its terminal state after each processed step.
    One(Box<LearningModule>),
    /// Several LMs that vote; the multi-LM rule ends the episode.
    Voting(VotingLms),
}

impl EpisodeLms {
    /// One LM alone, or several voting with `voting`. The LMs' step limits are those
    /// of the first LM's `terminal` config.
    pub fn new(mut lms: Vec<LearningModule>, voting: &VotingConfig) -> Result<Self, ConfigError> {
        match lms.len() {
            0 => Err(ConfigError {
                key: "patches.count".into(),
                value: "0".into(),
                expected: "at least one learning module per episode",
            }),
            1 => Ok(Self::One(Box::new(lms.remove(0)))),
            _ => Ok(Self::Voting(VotingLms::new(lms, voting.clone())?)),
        }
    }

    /// Starts a new episode in every LM.
    pub fn reset(&mut self) {
        match self {
            Self::One(lm) => lm.reset(),
            Self::Voting(voting) => voting.reset(),
        }
    }

    /// One step of every LM on its patch's State (`states[i]` for LM `i`; a State with
    /// `pass_message = false` leaves a lone LM as it is).
    pub fn step(&mut self, states: &[State]) -> Result<Vec<StepResult>, LmError> {
        match self {
            Self::One(lm) => Ok(vec![lm.step(&states[0])?]),
            Self::Voting(voting) => Ok(voting.step(states)?.results),
        }
    }

    /// The end-of-step check of env step `env_step` (0-based), after [`Self::step`]:
    /// true when the episode is over, because the LMs reached a terminal state or
    /// because `max_total_steps` env steps or `max_eval_steps` matching steps are
    /// reached (then every LM not yet done times out).
    pub fn end_of_step(&mut self, env_step: usize) -> bool {
        if self.is_done() {
            return true;
        }
        let terminal = &self.lm(0).config().terminal;
        if env_step >= terminal.max_total_steps || self.matching_steps() >= terminal.max_eval_steps
        {
            self.time_out();
            return true;
        }
        false
    }

    /// The end-of-step checks of the env steps `from..to` at which no LM received a
    /// State (a replay's steps without lines): nothing changes in the LMs there, so only
    /// `max_total_steps` can end the episode. True when it did (the LMs timed out).
    pub fn end_within_skipped(&mut self, from: usize, to: usize) -> bool {
        if from.max(self.lm(0).config().terminal.max_total_steps) < to {
            self.time_out();
            return true;
        }
        false
    }

    /// True once the episode's terminal rule is met.
    pub fn is_done(&self) -> bool {
        match self {
            Self::One(lm) => lm.is_done(),
            Self::Voting(voting) => voting.is_done(),
        }
    }

    /// Ends the episode now: an LM not yet done times out.
    pub fn time_out(&mut self) {
        match self {
            Self::One(lm) => {
                lm.time_out();
            }
            Self::Voting(voting) => {
                voting.time_out();
            }
        }
    }

    /// The episode's matching steps: the steps on which any LM processed features.
    pub fn matching_steps(&self) -> usize {
        match self {
            Self::One(lm) => lm.lm_steps(),
            Self::Voting(voting) => voting.matching_steps(),
        }
    }

    /// LM `i`.
    pub fn lm(&self, i: usize) -> &LearningModule {
        match self {
            Self::One(lm) => lm,
            Self::Voting(voting) => &voting.lms()[i],
        }
    }

    /// The number of LMs.
    pub fn count(&self) -> usize {
        match self {
            Self::One(_) => 1,
            Self::Voting(voting) => voting.lms().len(),
        }
    }

    /// Every LM's detection; an LM still without one (the episode has not ended) is
    /// left out.
    pub fn detections(&self) -> Vec<&Detection> {
        (0..self.count())
            .filter_map(|i| self.lm(i).detection())
            .collect()
    }

    /// The episode's outcome (8.9; with several LMs the combined label of 5.4) after
    /// `env_steps` env steps, for `object` shown at `truth`. Ends the episode first if
    /// it has not ended (a replayed stream that stops early).
    pub fn outcome(&mut self, object: &str, truth: Option<&Rot3>, env_steps: usize) -> Outcome {
        if !self.is_done() {
            self.time_out();
        }
        let matching_steps = self.matching_steps();
        episode_outcome(&self.detections(), object, truth, matching_steps, env_steps)
    }

    /// With several LMs, each LM's own outcome (as a single LM would report it).
    pub fn per_lm_outcomes(
        &self,
        object: &str,
        truth: Option<&Rot3>,
        env_steps: usize,
    ) -> Option<Vec<Outcome>> {
        (self.count() > 1).then(|| {
            self.detections()
                .into_iter()
                .map(|d| outcome_of(d, object, truth, env_steps))
                .collect()
        })
    }
}
