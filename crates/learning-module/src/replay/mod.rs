//! Replay of an observation stream through the learning modules alone (STREAM.md
//! "Replay"): train on the train episodes, evaluate the eval episodes, report. Streams
//! of one LM and of several LMs that vote (ALGORITHM.md section 5) are replayed; the
//! evaluation runs the same LM stepping and end-of-step checks as the orchestrator's
//! episode engine ([`crate::episode`]), so it reproduces the recorded episodes step for
//! step.
//!
//! Timings cover only learning-module work: reading and parsing lines is outside the
//! timed sections.

use std::collections::BTreeSet;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cmp_messages::{Features, MorphologicalFeatures, Rot3, SenderType, State, Vec3};
use thiserror::Error;

use crate::episode::EpisodeLms;
use crate::learner::Learner;
use crate::lm::LearningModule;
use crate::observation::Observation;
use crate::store::ModelStore;
use crate::stream::{EpisodeStart, Line, Mode, StateLine, StreamError, StreamReader};
use crate::voting::VotingConfig;
use crate::LmError;

mod config;
mod report;

use config::{configs, voting_config};
pub use config::{header_config, voting_header_config, ReplayOptions};
use report::percent;
pub use report::{Agreement, EpisodeReport, Reference, ReplayReport};

/// Why a replay failed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The stream file could not be opened.
    #[error("stream {path}: {source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The stream is malformed.
    #[error("stream {path}: {source}")]
    Stream {
        /// The file.
        path: PathBuf,
        /// What was wrong, with the line.
        source: StreamError,
    },
    /// The stream needs something this replay does not implement.
    #[error("stream {path} line {line}: {message}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is unsupported.
        message: String,
    },
    /// A line contradicts the header or the line order of STREAM.md (for example a
    /// `state` line for an LM the header does not list).
    #[error("stream {path} line {line}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The header's configuration or an override is invalid.
    #[error("stream {path}: config key '{key}': {message}")]
    Config {
        /// The file.
        path: PathBuf,
        /// The key path.
        key: String,
        /// What was wrong.
        message: String,
    },
    /// The LM rejected a State.
    #[error("stream {path} line {line}: {source}")]
    Lm {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The LM's error.
        source: LmError,
    },
}

use crate::stats::{mean, median};

/// The lines of one env step of an eval episode: `(line number, LM index, line)`,
/// never empty.
#[derive(Debug)]
struct Group {
    env_step: usize,
    lines: Vec<(usize, usize, StateLine)>,
}

/// An eval episode in progress.
#[derive(Debug)]
struct EvalEpisode {
    start: EpisodeStart,
    step_ms: Vec<f64>,
    /// The env step of the episode's last processed group (the producer's env steps
    /// taken when it ended).
    env_steps: usize,
    /// The env-step group being collected.
    group: Option<Group>,
    /// The env step of the last group processed.
    last_env_step: Option<usize>,
    /// The episode's terminal condition was reached.
    finished: bool,
}

impl EvalEpisode {
    fn new(start: EpisodeStart) -> Self {
        Self {
            start,
            step_ms: Vec::new(),
            env_steps: 0,
            group: None,
            last_env_step: None,
            finished: false,
        }
    }
}

/// The learning modules of the evaluation: [`EpisodeLms`], the LM side of the
/// orchestrator's episode engine, so that a replayed episode steps and ends as the
/// recorded one did.
#[derive(Debug)]
struct Evaluator {
    lms: EpisodeLms,
    /// Per LM, the State it gets at an env step without a line (`pass_message = false`).
    absent: Vec<State>,
}

/// The State of an LM that received nothing at an env step (a motor-only step).
fn absent_state(sender: &str) -> State {
    State {
        location: None,
        morphological_features: MorphologicalFeatures {
            pose_vectors: None,
            pose_fully_defined: None,
            on_object: 0.0,
        },
        non_morphological_features: Features::default(),
        confidence: 1.0,
        pass_message: false,
        process_features_in_lm: false,
        sender_id: sender.to_owned(),
        sender_type: SenderType::SensorModule,
        displacement: None,
    }
}

impl Evaluator {
    /// One env-step group, as the engine processes an env step: every LM takes its
    /// State (LMs without a line get one with `pass_message = false`), then the
    /// end-of-step check ([`EpisodeLms::end_of_step`]). Before that, the checks of the
    /// env steps between the previous group and this one, at which no LM received a
    /// State ([`EpisodeLms::end_within_skipped`]). Does nothing once the episode is
    /// finished.
    fn step_group(
        &mut self,
        episode: &mut EvalEpisode,
        group: Group,
        path: &Path,
    ) -> Result<(), ReplayError> {
        if episode.finished {
            return Ok(());
        }
        let first_unseen = episode.last_env_step.map_or(0, |p| p + 1);
        episode.last_env_step = Some(group.env_step);
        if self.lms.end_within_skipped(first_unseen, group.env_step) {
            episode.finished = true;
            return Ok(());
        }
        let mut states = self.absent.clone();
        for (_, i, line) in &group.lines {
            states[*i] = line.to_state();
        }
        let timed = group.lines.iter().any(|(_, _, l)| l.use_state);
        let started = Instant::now();
        self.lms.step(&states).map_err(|source| {
            // Name the first line the LMs would reject.
            let line = group
                .lines
                .iter()
                .find(|(_, _, l)| {
                    let s = l.to_state();
                    s.location.is_none() || Observation::from_state(&s).is_err()
                })
                .map_or(group.lines[0].0, |(n, _, _)| *n);
            ReplayError::Lm {
                path: path.to_path_buf(),
                line,
                source,
            }
        })?;
        episode.finished = self.lms.end_of_step(group.env_step);
        if timed {
            episode.step_ms.push(started.elapsed().as_secs_f64() * 1e3);
        }
        episode.env_steps = group.env_step;
        Ok(())
    }
}

/// Trains on the stream's train episodes and evaluates its eval episodes with the
/// learning modules alone (STREAM.md "Replay").
///
/// LM `i` of the header learns from its own train lines into its own model store (with
/// several LMs all in the shared model frame of the episode ground truth). Evaluation
/// runs the LM side of the orchestrator's episode engine ([`EpisodeLms`]): one LM with
/// the single-LM terminal rule, or several voting ([`crate::voting::VotingLms`], config
/// from `lm.vote_displacement`, `terminal.match_count` and the header's
/// `vote_matrix`). Eval lines are processed one env-step group at a time with the
/// engine's end-of-step checks, so an episode ends at the env step where the recorded
/// one did; its `steps` are its matching steps (groups in which at least one LM
/// processed features), and its result is the outcome of ALGORITHM.md 8.9 (with
/// several LMs the combined label of 5.4).
///
/// Every `state` line must name an LM of the header.
pub fn run(path: &Path, options: &ReplayOptions) -> Result<ReplayReport, ReplayError> {
    let file = std::fs::File::open(path).map_err(|source| ReplayError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let stream_error = |source| ReplayError::Stream {
        path: path.to_path_buf(),
        source,
    };
    let invalid = |line, message| ReplayError::Invalid {
        path: path.to_path_buf(),
        line,
        message,
    };
    if path.extension().is_some_and(|e| e == "gz") {
        return Err(ReplayError::Unsupported {
            path: path.to_path_buf(),
            line: 0,
            message: "gzip-compressed streams are not read; decompress the file first".into(),
        });
    }
    let (header, mut reader) = StreamReader::new(BufReader::new(file)).map_err(stream_error)?;
    let ids: Vec<String> = header.lms.iter().map(|l| l.id.clone()).collect();
    if ids.is_empty() {
        return Err(invalid(1, "the header lists no LMs".into()));
    }
    if let Some(id) = ids
        .iter()
        .enumerate()
        .find_map(|(i, id)| ids[..i].contains(id).then_some(id))
    {
        return Err(invalid(1, format!("the header lists LM '{id}' twice")));
    }
    let n_lms = ids.len();
    let configs = configs(&header.config, options, path)?;
    let voting_config = if n_lms > 1 {
        voting_config(&configs, header.vote_matrix.clone(), n_lms, path)?
    } else {
        VotingConfig::default()
    };
    let lm_error = |line, source| ReplayError::Lm {
        path: path.to_path_buf(),
        line,
        source,
    };
    let lm_index = |id: &str, line| {
        ids.iter().position(|x| x == id).ok_or_else(|| {
            invalid(
                line,
                format!(
                    "state for LM '{id}', which the header's lms [{}] do not list",
                    ids.join(", ")
                ),
            )
        })
    };

    let mut learners = (0..n_lms)
        .map(|_| Learner::new(configs.learner.clone()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| lm_error(1, e))?;
    let mut stores: Vec<ModelStore> = (0..n_lms).map(|_| ModelStore::new()).collect();
    let mut train_secs = 0.0;
    let mut trained = BTreeSet::new();
    let mut train_start: Option<EpisodeStart> = None;
    let mut evaluator: Option<Evaluator> = None;
    let mut eval: Option<EvalEpisode> = None;
    let mut reports = Vec::new();
    let mut all_step_ms = Vec::new();

    while let Some(line) = reader.next_line().map_err(stream_error)? {
        let n = reader.line_number();
        match line {
            Line::Header(_) => unreachable!("the reader rejects a second header"),
            Line::EpisodeStart(start) => match start.mode {
                Mode::Train => train_start = Some(start),
                Mode::Eval => {
                    let evaluator = match &mut evaluator {
                        Some(e) => e,
                        None => {
                            let lms = std::mem::take(&mut stores)
                                .into_iter()
                                .map(|s| LearningModule::new(configs.lm.clone(), Arc::new(s)))
                                .collect::<Result<Vec<_>, _>>()
                                .map_err(|e| lm_error(n, e))?;
                            evaluator.insert(Evaluator {
                                lms: EpisodeLms::new(lms, &voting_config)
                                    .map_err(|e| lm_error(n, e.into()))?,
                                absent: header
                                    .lms
                                    .iter()
                                    .map(|l| absent_state(&l.sender))
                                    .collect(),
                            })
                        }
                    };
                    evaluator.lms.reset();
                    eval = Some(EvalEpisode::new(start));
                }
            },
            Line::State(s) => {
                let i = lm_index(&s.lm, n)?;
                match (&mut eval, &mut evaluator) {
                    (Some(episode), Some(v)) => {
                        if episode.finished {
                            continue; // remaining lines of a finished episode are skipped
                        }
                        match &mut episode.group {
                            Some(g) if g.env_step == s.env_step => {
                                if g.lines.iter().any(|(_, j, _)| *j == i) {
                                    return Err(invalid(
                                        n,
                                        format!(
                                            "a second state for LM '{}' at env step {}",
                                            s.lm, s.env_step
                                        ),
                                    ));
                                }
                                g.lines.push((n, i, s));
                            }
                            Some(g) if s.env_step < g.env_step => {
                                return Err(invalid(
                                    n,
                                    format!(
                                        "env_step {} after env step {} (state lines ascend by env_step, one group per env step)",
                                        s.env_step, g.env_step
                                    ),
                                ));
                            }
                            _ => {
                                if let Some(g) = episode.group.take() {
                                    v.step_group(episode, g, path)?;
                                }
                                episode.group = Some(Group {
                                    env_step: s.env_step,
                                    lines: vec![(n, i, s)],
                                });
                            }
                        }
                    }
                    (Some(_), None) => unreachable!("created at the eval episode start"),
                    (None, _) => {
                        if s.use_state {
                            let state = s.to_state();
                            let started = Instant::now();
                            learners[i].observe(&state).map_err(|e| lm_error(n, e))?;
                            train_secs += started.elapsed().as_secs_f64();
                        }
                    }
                }
            }
            Line::EpisodeEnd(end) => match end.mode {
                Mode::Train => {
                    let start = train_start.take().filter(|s| s.episode == end.episode);
                    let Some(start) = start else {
                        return Err(ReplayError::Unsupported {
                            path: path.to_path_buf(),
                            line: n,
                            message: format!("train episode {} has no episode_start", end.episode),
                        });
                    };
                    let Some(body_from_model) = start.body_from_model() else {
                        return Err(ReplayError::Unsupported {
                            path: path.to_path_buf(),
                            line: n,
                            message: format!("train episode {} has no rotation", end.episode),
                        });
                    };
                    let started = Instant::now();
                    for (learner, store) in learners.iter_mut().zip(&mut stores) {
                        learner.finish_episode(
                            store,
                            &start.object,
                            &body_from_model,
                            &Vec3::from(start.position),
                        );
                    }
                    train_secs += started.elapsed().as_secs_f64();
                    trained.insert(start.object);
                }
                Mode::Eval => {
                    let mut episode = eval.take().expect("the reader pairs episode lines");
                    let truth: Option<Rot3> = episode.start.body_from_model();
                    let v = evaluator
                        .as_mut()
                        .expect("created at the eval episode start");
                    if let Some(g) = episode.group.take() {
                        v.step_group(&mut episode, g, path)?;
                    }
                    // The producer's last env steps may have had no lines (a jump, or
                    // the surface agent's motor-only steps): when the episode_end says
                    // how many env steps the producer took, their checks run too.
                    if let (false, Some(o)) = (episode.finished, &end.outcome) {
                        let first_unseen = episode.last_env_step.map_or(0, |p| p + 1);
                        if v.lms.end_within_skipped(first_unseen, o.env_steps + 1) {
                            episode.finished = true;
                            episode.env_steps = o.env_steps;
                        }
                    }
                    let stream_exhausted = !episode.finished;
                    let outcome =
                        v.lms
                            .outcome(&episode.start.object, truth.as_ref(), episode.env_steps);
                    reports.push(EpisodeReport {
                        episode: episode.start.episode,
                        object: episode.start.object.clone(),
                        detected_object: outcome.detected_object.clone(),
                        correct: outcome.performance.is_correct(),
                        terminal_state: outcome.terminal_state,
                        performance: outcome.performance,
                        steps: outcome.lm_steps,
                        rotation_error_deg: outcome.rotation_error_deg,
                        lm_step_ms_median: median(&episode.step_ms),
                        lm_step_ms_mean: mean(&episode.step_ms),
                        stream_exhausted,
                        reference: end.outcome.map(|o| Reference {
                            detected_object: o.detected_object,
                            terminal_state: o.terminal_state,
                            steps: o.lm_steps,
                        }),
                    });
                    // Per-group timings go into the totals too.
                    all_step_ms.extend(episode.step_ms);
                }
            },
        }
    }
    Ok(summarise(
        path,
        reports,
        &all_step_ms,
        train_secs,
        trained.len(),
    ))
}

fn summarise(
    path: &Path,
    per_episode: Vec<EpisodeReport>,
    all_ms: &[f64],
    train_secs: f64,
    objects: usize,
) -> ReplayReport {
    let episodes = per_episode.len();
    let correct = per_episode.iter().filter(|e| e.correct).count();
    let steps: Vec<f64> = per_episode.iter().map(|e| e.steps as f64).collect();
    let with_ref: Vec<(&EpisodeReport, &Reference)> = per_episode
        .iter()
        .filter_map(|e| e.reference.as_ref().map(|r| (e, r)))
        .collect();
    let agree = |f: &dyn Fn(&EpisodeReport, &Reference) -> bool| {
        percent(
            with_ref.iter().filter(|(e, r)| f(e, r)).count(),
            with_ref.len(),
        )
    };
    ReplayReport {
        stream: path.display().to_string(),
        episodes,
        correct,
        accuracy_pct: percent(correct, episodes).unwrap_or(0.0),
        median_steps: median(&steps),
        mean_steps: mean(&steps),
        lm_step_ms_median: median(all_ms),
        lm_step_ms_mean: mean(all_ms),
        train_secs_per_object: (objects > 0).then(|| train_secs / objects as f64),
        agreement_pct: Agreement {
            detected_object: agree(&|e, r| e.detected_object == r.detected_object),
            terminal_state: agree(&|e, r| e.terminal_state == r.terminal_state),
            steps: agree(&|e, r| e.steps == r.steps),
        },
        per_episode,
    }
}
