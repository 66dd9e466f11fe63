//! The evidence-based learning module of a thousand-brains system (ALGORITHM.md
//! sections 3 and 4): object models as point clouds in their own reference frames,
//! learned under supervision, and inference of object identity and pose by
//! accumulating evidence for hypotheses `(object, location, rotation)` as a sensor moves
//! over an object. Also the model file format ([`store`]), the one scoring rule of an
//! episode ([`outcome`]) and the LM side of an evaluation episode ([`episode`]).
//!
//! Invariant: `learning-module` never sees simulator types; it consumes CMP States
//! only. It does no IO except the explicit save/load ([`ModelStore::save`],
//! [`ModelStore::load`]). It holds no observation-stream format and no replay: the
//! format is the `stream` crate (whose `Outcome`, `TerminalState` and `Performance`
//! this crate's episodes report), and the replay of a
//! stream is `orchestrator::replay`, which runs [`episode::EpisodeLms`]. Inference is a
//! pure function of (models, config, States), so a run can be replayed exactly, and its
//! result does not depend on the number of threads.
//!
//! Options: the paper's default hypotheses updater (4.1, no resampling) with the "80%"
//! threshold is the default; Monty HEAD's burst sampling (4.6) is
//! `hypotheses_updater = "burst_sampling"` with `evidence_threshold_config = "all"`. Voting
//! between several LMs (section 5) is in [`voting`].

pub mod config;
pub mod episode;
pub mod evidence;
pub mod hypotheses;
pub mod learner;
pub mod lm;
pub mod model;
mod neighbours;
// Not API: the neighbour index's handles for `benches/neighbour_query.rs`.
#[cfg(any(test, feature = "bench-internals"))]
#[doc(hidden)]
pub use neighbours::bench_internals;
pub mod observation;
pub mod outcome;
mod par;
pub mod stats;
pub mod store;
pub mod voting;

pub use config::{
    BurstConfig, ConfigError, EvidenceThreshold, GraphDeltaThresholds, HypothesesUpdater,
    LearnerConfig, LmConfig, TerminalConfig,
};
pub use hypotheses::Hypotheses;
pub use learner::Learner;
pub use lm::{Detection, LearningModule, Mlh, StepResult, TerminalState};
pub use model::ObjectModel;
pub use observation::FeatureObservation;
pub use store::{ModelStore, StoreError};

use thiserror::Error;

/// Errors of learning and inference.
#[derive(Debug, Error)]
pub enum LmError {
    /// A State failed the CMP checks.
    #[error(transparent)]
    Message(#[from] cmp_messages::MessageError),
    /// A delivered State without a location.
    #[error("state from '{sender}' has no location")]
    MissingLocation {
        /// The sender id.
        sender: String,
    },
    /// An invalid configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
}
