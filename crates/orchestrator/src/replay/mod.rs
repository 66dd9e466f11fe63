//! Replay of an observation stream through the learning modules alone (STREAM.md
//! "Replay"): train on the train episodes, evaluate the eval episodes, report. Streams
//! of one LM and of several LMs that vote (ALGORITHM.md section 5) are replayed; the
//! evaluation runs the same LM stepping and end-of-step checks as the episode engine
//! ([`crate::engine`]): both drive the LM side of an episode, [`EpisodeLms`], so a
//! replay reproduces the recorded episodes step for step.
//!
//! Timings cover only learning-module work: reading and parsing lines is outside the
//! timed sections.

use std::collections::BTreeSet;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cmp_messages::{Features, MorphologicalFeatures, Rot3, SenderType, State, Vec3};
use learning_module::episode::EpisodeLms;
use learning_module::stats::{mean, median};
use learning_module::voting::VotingConfig;
use learning_module::{FeatureObservation, Learner, LearningModule, LmError, ModelStore};
use stream::{EpisodeEnd, EpisodeStart, Header, Line, Mode, StateLine, StreamError, StreamReader};
use thiserror::Error;

mod config;
mod report;

use config::{configs, voting_config, Configs};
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
    /// The first env step after the last group processed (0 before any).
    fn first_unseen_env_step(&self) -> usize {
        self.last_env_step.map_or(0, |p| p + 1)
    }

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
        let first_unseen = episode.first_unseen_env_step();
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
                    s.location.is_none() || FeatureObservation::from_state(&s).is_err()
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
/// the single-LM terminal rule, or several voting ([`learning_module::voting::VotingLms`], config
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
    if path.extension().is_some_and(|e| e == "gz") {
        return Err(ReplayError::Unsupported {
            path: path.to_path_buf(),
            line: 0,
            message: "gzip-compressed streams are not read; decompress the file first".into(),
        });
    }
    let stream_error = |source| ReplayError::Stream {
        path: path.to_path_buf(),
        source,
    };
    let (header, mut reader) = StreamReader::new(BufReader::new(file)).map_err(stream_error)?;
    let mut replay = Replay::new(path, &header, options)?;
    while let Some(line) = reader.next_line().map_err(stream_error)? {
        let n = reader.line_number();
        match line {
            Line::Header(_) => unreachable!("the reader rejects a second header"),
            Line::EpisodeStart(start) => replay.start_episode(start, n)?,
            Line::State(s) => replay.state(s, n)?,
            Line::EpisodeEnd(end) => match end.mode {
                Mode::Train => replay.end_train_episode(&end, n)?,
                Mode::Eval => replay.end_eval_episode(end)?,
            },
        }
    }
    Ok(replay.summary())
}

/// A replay in progress: the learners and stores while training, the evaluator once
/// the first eval episode starts, and the reports so far.
struct Replay<'a> {
    path: &'a Path,
    ids: Vec<String>,
    /// The sender of each LM's States (for the States of env steps without a line).
    senders: Vec<String>,
    configs: Configs,
    voting: VotingConfig,
    learners: Vec<Learner>,
    stores: Vec<ModelStore>,
    train_secs: f64,
    trained: BTreeSet<String>,
    train_start: Option<EpisodeStart>,
    evaluator: Option<Evaluator>,
    eval: Option<EvalEpisode>,
    reports: Vec<EpisodeReport>,
    all_step_ms: Vec<f64>,
}

impl<'a> Replay<'a> {
    /// The replay of a stream with `header`, checked: at least one LM, no LM twice,
    /// valid configs.
    fn new(path: &'a Path, header: &Header, options: &ReplayOptions) -> Result<Self, ReplayError> {
        let invalid = |message| ReplayError::Invalid {
            path: path.to_path_buf(),
            line: 1,
            message,
        };
        let ids: Vec<String> = header.lms.iter().map(|l| l.id.clone()).collect();
        if ids.is_empty() {
            return Err(invalid("the header lists no LMs".into()));
        }
        if let Some(id) = ids
            .iter()
            .enumerate()
            .find_map(|(i, id)| ids[..i].contains(id).then_some(id))
        {
            return Err(invalid(format!("the header lists LM '{id}' twice")));
        }
        let n_lms = ids.len();
        let configs = configs(&header.config, options, path)?;
        let voting = if n_lms > 1 {
            voting_config(&configs, header.vote_matrix.clone(), n_lms, path)?
        } else {
            VotingConfig::default()
        };
        let learners = (0..n_lms)
            .map(|_| Learner::new(configs.learner.clone()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| ReplayError::Lm {
                path: path.to_path_buf(),
                line: 1,
                source,
            })?;
        Ok(Self {
            path,
            ids,
            senders: header.lms.iter().map(|l| l.sender.clone()).collect(),
            configs,
            voting,
            learners,
            stores: (0..n_lms).map(|_| ModelStore::new()).collect(),
            train_secs: 0.0,
            trained: BTreeSet::new(),
            train_start: None,
            evaluator: None,
            eval: None,
            reports: Vec::new(),
            all_step_ms: Vec::new(),
        })
    }

    fn invalid(&self, line: usize, message: String) -> ReplayError {
        ReplayError::Invalid {
            path: self.path.to_path_buf(),
            line,
            message,
        }
    }

    fn unsupported(&self, line: usize, message: String) -> ReplayError {
        ReplayError::Unsupported {
            path: self.path.to_path_buf(),
            line,
            message,
        }
    }

    fn lm_error(&self, line: usize, source: LmError) -> ReplayError {
        ReplayError::Lm {
            path: self.path.to_path_buf(),
            line,
            source,
        }
    }

    /// An `episode_start` at line `n`. The first eval episode ends training: the
    /// stores become the evaluating LMs' models.
    fn start_episode(&mut self, start: EpisodeStart, n: usize) -> Result<(), ReplayError> {
        if start.mode == Mode::Train {
            self.train_start = Some(start);
            return Ok(());
        }
        if self.evaluator.is_none() {
            let lms = std::mem::take(&mut self.stores)
                .into_iter()
                .map(|s| LearningModule::new(self.configs.lm.clone(), Arc::new(s)))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| self.lm_error(n, e))?;
            let lms = EpisodeLms::new(lms, &self.voting).map_err(|e| self.lm_error(n, e.into()))?;
            self.evaluator = Some(Evaluator {
                lms,
                absent: self.senders.iter().map(|s| absent_state(s)).collect(),
            });
        }
        if let Some(evaluator) = &mut self.evaluator {
            evaluator.lms.reset();
        }
        self.eval = Some(EvalEpisode::new(start));
        Ok(())
    }

    /// A `state` line at line `n`: learned from in a train episode, added to the
    /// current env-step group in an eval episode.
    fn state(&mut self, s: StateLine, n: usize) -> Result<(), ReplayError> {
        let Some(i) = self.ids.iter().position(|x| *x == s.lm) else {
            let message = format!(
                "state for LM '{}', which the header's lms [{}] do not list",
                s.lm,
                self.ids.join(", ")
            );
            return Err(self.invalid(n, message));
        };
        if self.eval.is_some() {
            return self.eval_state(i, s, n);
        }
        if s.use_state {
            let state = s.to_state();
            let started = Instant::now();
            let observed = self.learners[i].observe(&state);
            observed.map_err(|e| self.lm_error(n, e))?;
            self.train_secs += started.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// A `state` line of LM `i` in an eval episode: a line of the env step being
    /// collected, or the first of the next one (the collected group is stepped then).
    /// The lines of a finished episode are skipped.
    fn eval_state(&mut self, i: usize, s: StateLine, n: usize) -> Result<(), ReplayError> {
        let (Some(episode), Some(evaluator)) = (&mut self.eval, &mut self.evaluator) else {
            unreachable!("created at the eval episode start");
        };
        if episode.finished {
            return Ok(());
        }
        match &mut episode.group {
            Some(g) if g.env_step == s.env_step => {
                if g.lines.iter().any(|(_, j, _)| *j == i) {
                    let message = format!(
                        "a second state for LM '{}' at env step {}",
                        s.lm, s.env_step
                    );
                    return Err(self.invalid(n, message));
                }
                g.lines.push((n, i, s));
            }
            Some(g) if s.env_step < g.env_step => {
                let message = format!(
                    "env_step {} after env step {} (state lines ascend by env_step, one group per env step)",
                    s.env_step, g.env_step
                );
                return Err(self.invalid(n, message));
            }
            _ => {
                if let Some(g) = episode.group.take() {
                    evaluator.step_group(episode, g, self.path)?;
                }
                episode.group = Some(Group {
                    env_step: s.env_step,
                    lines: vec![(n, i, s)],
                });
            }
        }
        Ok(())
    }

    /// A train `episode_end` at line `n`: every LM's learner builds or extends the
    /// object's model from the episode's States and ground truth.
    fn end_train_episode(&mut self, end: &EpisodeEnd, n: usize) -> Result<(), ReplayError> {
        let start = self.train_start.take().filter(|s| s.episode == end.episode);
        let Some(start) = start else {
            let message = format!("train episode {} has no episode_start", end.episode);
            return Err(self.unsupported(n, message));
        };
        let Some(body_from_model) = start.body_from_model() else {
            let message = format!("train episode {} has no rotation", end.episode);
            return Err(self.unsupported(n, message));
        };
        let started = Instant::now();
        for (learner, store) in self.learners.iter_mut().zip(&mut self.stores) {
            learner.finish_episode(
                store,
                &start.object,
                &body_from_model,
                &Vec3::from(start.position),
            );
        }
        self.train_secs += started.elapsed().as_secs_f64();
        self.trained.insert(start.object);
        Ok(())
    }

    /// An eval `episode_end`: the last group is stepped, the episode ends, and its
    /// report (beside the producer's outcome) is kept.
    fn end_eval_episode(&mut self, end: EpisodeEnd) -> Result<(), ReplayError> {
        let mut episode = self.eval.take().expect("the reader pairs episode lines");
        let truth: Option<Rot3> = episode.start.body_from_model();
        let v = self
            .evaluator
            .as_mut()
            .expect("created at the eval episode start");
        if let Some(g) = episode.group.take() {
            v.step_group(&mut episode, g, self.path)?;
        }
        // The producer's last env steps may have had no lines (a jump, or the surface
        // agent's motor-only steps): when the episode_end says how many env steps the
        // producer took, their checks run too.
        if let (false, Some(o)) = (episode.finished, &end.outcome) {
            let first_unseen = episode.first_unseen_env_step();
            if v.lms.end_within_skipped(first_unseen, o.env_steps + 1) {
                episode.finished = true;
                episode.env_steps = o.env_steps;
            }
        }
        let outcome = v
            .lms
            .outcome(&episode.start.object, truth.as_ref(), episode.env_steps);
        self.reports.push(EpisodeReport {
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
            stream_exhausted: !episode.finished,
            reference: end.outcome.map(|o| Reference {
                detected_object: o.detected_object,
                terminal_state: o.terminal_state,
                steps: o.lm_steps,
            }),
        });
        // Per-group timings go into the totals too.
        self.all_step_ms.extend(episode.step_ms);
        Ok(())
    }

    fn summary(self) -> ReplayReport {
        summarise(
            self.path,
            self.reports,
            &self.all_step_ms,
            self.train_secs,
            self.trained.len(),
        )
    }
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
