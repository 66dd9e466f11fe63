//! The orchestrator: experiment configs, training and evaluation episodes on the real
//! environment, per-episode results, summaries and reports (ALGORITHM.md sections 8, 9),
//! and the observation stream of a run: recorded ([`record`]) and replayed through the
//! learning modules alone ([`replay`], STREAM.md).
//!
//! Invariant: the only library crate that wires modules together and touches files and
//! clocks (results, model cache, timings). Episodes run in parallel with one environment
//! per worker thread; results are identical to a serial run with the same seed, because
//! every random choice is seeded from the episode's index, never from the worker.

pub mod backends;
pub mod config;
pub mod continual;
pub mod engine;
pub mod episode;
pub mod flops;
pub mod lock;
pub mod merge;
pub mod paper;
pub mod record;
pub mod replay;
pub mod report;
pub mod results;
pub mod results_folder;
pub mod run;
pub mod seeds;
pub mod setup;
pub mod shard;
pub mod training;
