//! Replay of an observation stream through the learning modules alone (STREAM.md
//! "Replay"): train on the train episodes, evaluate the eval episodes, report. Streams
//! of one LM and of several LMs that vote (ALGORITHM.md section 5) are replayed; with
//! several LMs the evaluation reproduces the multi-LM episode of the orchestrator
//! (`evaluate_multi_episode`) step for step.
//!
//! Timings cover only learning-module work: reading and parsing lines is outside the
//! timed sections.

use std::collections::BTreeSet;
use std::io::{BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cmp_messages::{Features, MorphologicalFeatures, Rot3, SenderType, State, Vec3};
use serde::Serialize;
use thiserror::Error;

use crate::config::{LearnerConfig, LmConfig, TerminalConfig};
use crate::learner::Learner;
use crate::lm::{LearningModule, TerminalState};
use crate::observation::Observation;
use crate::store::ModelStore;
use crate::stream::{
    EpisodeStart, Line, Mode, Outcome, Performance, StateLine, StreamError, StreamReader,
};
use crate::voting::{VoteDisplacement, VotingConfig, VotingLms};
use crate::LmError;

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

/// Replay options: config overrides applied over the header's `config`.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// `(key, value)` pairs like `("lm.max_nneighbors", "5")`,
    /// `("learning.graph_delta_thresholds.distance", "0.01")` or
    /// `("terminal.max_eval_steps", "100")`; a value is parsed as JSON, else taken as a
    /// string (so `lm.evidence_threshold_config=all` works).
    pub overrides: Vec<(String, String)>,
}

impl ReplayOptions {
    /// Adds an override from `key=value` text.
    pub fn set(&mut self, assignment: &str) -> Result<(), String> {
        let (key, value) = assignment
            .split_once('=')
            .ok_or_else(|| format!("override '{assignment}' is not key=value"))?;
        self.overrides
            .push((key.trim().to_owned(), value.trim().to_owned()));
        Ok(())
    }
}

/// The producing run's outcome, for comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reference {
    /// Its detected object.
    pub detected_object: Option<String>,
    /// Its terminal state.
    pub terminal_state: TerminalState,
    /// Its LM steps.
    pub steps: usize,
}

/// One evaluated episode of the replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeReport {
    /// Episode number in the stream.
    pub episode: usize,
    /// The object shown.
    pub object: String,
    /// The replay's detected object.
    pub detected_object: Option<String>,
    /// Detected object equals the episode object (match or time-out MLH).
    pub correct: bool,
    /// The replay's terminal state.
    pub terminal_state: TerminalState,
    /// The replay's performance label.
    pub performance: Performance,
    /// LM processed steps at termination.
    pub steps: usize,
    /// Rotation error for correct episodes, degrees.
    pub rotation_error_deg: Option<f64>,
    /// Median LM wall time per processed env-step group, ms.
    pub lm_step_ms_median: Option<f64>,
    /// Mean LM wall time per processed env-step group, ms.
    pub lm_step_ms_mean: Option<f64>,
    /// The stream's lines ran out before the replay's terminal condition.
    pub stream_exhausted: bool,
    /// The producing run's outcome, if recorded.
    #[serde(rename = "ref")]
    pub reference: Option<Reference>,
}

/// Agreement with the producing run, percent of episodes with a reference.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Agreement {
    /// Same detected object.
    pub detected_object: Option<f64>,
    /// Same terminal state.
    pub terminal_state: Option<f64>,
    /// Same step count.
    pub steps: Option<f64>,
}

/// The replay report of STREAM.md; serialises to the `--json` shape.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// The stream file.
    pub stream: String,
    /// Eval episodes.
    pub episodes: usize,
    /// Correct episodes.
    pub correct: usize,
    /// `100 * correct / episodes`.
    pub accuracy_pct: f64,
    /// Median LM steps (the paper's figure).
    pub median_steps: Option<f64>,
    /// Mean LM steps (Monty's "Match Steps" column).
    pub mean_steps: Option<f64>,
    /// Median LM wall time per processed env-step group over all episodes, ms.
    pub lm_step_ms_median: Option<f64>,
    /// Mean of the same, ms.
    pub lm_step_ms_mean: Option<f64>,
    /// Training wall time divided by the number of distinct trained objects, s.
    pub train_secs_per_object: Option<f64>,
    /// Agreement with the producer.
    pub agreement_pct: Agreement,
    /// Per eval episode.
    pub per_episode: Vec<EpisodeReport>,
}

use crate::stats::{mean, median};

fn percent(count: usize, total: usize) -> Option<f64> {
    (total > 0).then(|| 100.0 * count as f64 / total as f64)
}

impl ReplayReport {
    /// The per-episode table and the totals of STREAM.md "Report".
    pub fn print_table(&self, w: &mut impl Write) -> std::io::Result<()> {
        let opt = |v: &Option<String>| v.clone().unwrap_or_else(|| "-".into());
        let ms = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
        writeln!(
            w,
            "{:>4}  {:<16} {:<16} {:<3} {:<9} {:>5} | {:<16} {:<12} {:>9} {:<5} | {:>9} {:>10}",
            "ep",
            "object",
            "detected",
            "ok",
            "terminal",
            "steps",
            "ref_detected",
            "ref_terminal",
            "ref_steps",
            "agree",
            "lm_ms_med",
            "lm_ms_mean"
        )?;
        for e in &self.per_episode {
            let (rd, rt, rs, agree) = match &e.reference {
                Some(r) => {
                    let same = r.detected_object == e.detected_object
                        && r.terminal_state == e.terminal_state
                        && r.steps == e.steps;
                    (
                        opt(&r.detected_object),
                        r.terminal_state.as_str().to_owned(),
                        r.steps.to_string(),
                        if same { "yes" } else { "no" },
                    )
                }
                None => ("-".into(), "-".into(), "-".into(), "-"),
            };
            writeln!(
                w,
                "{:>4}  {:<16} {:<16} {:<3} {:<9} {:>5} | {:<16} {:<12} {:>9} {:<5} | {:>9} {:>10}{}",
                e.episode,
                e.object,
                opt(&e.detected_object),
                if e.correct { "yes" } else { "no" },
                e.terminal_state.as_str(),
                e.steps,
                rd,
                rt,
                rs,
                agree,
                ms(e.lm_step_ms_median),
                ms(e.lm_step_ms_mean),
                if e.stream_exhausted { "  (stream exhausted)" } else { "" },
            )?;
        }
        let pct = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1} %"));
        writeln!(w)?;
        writeln!(w, "episodes              {}", self.episodes)?;
        writeln!(w, "correct               {}", self.correct)?;
        writeln!(w, "accuracy              {:.2} %", self.accuracy_pct)?;
        writeln!(
            w,
            "steps                 mean {}  median {}",
            self.mean_steps.map_or("-".into(), |v| format!("{v:.2}")),
            self.median_steps.map_or("-".into(), |v| format!("{v}"))
        )?;
        writeln!(
            w,
            "LM ms per step        median {}  mean {}",
            ms(self.lm_step_ms_median),
            ms(self.lm_step_ms_mean)
        )?;
        writeln!(
            w,
            "training s per object {}",
            self.train_secs_per_object
                .map_or("-".into(), |v| format!("{v:.3}"))
        )?;
        let a = &self.agreement_pct;
        writeln!(
            w,
            "agreement             detected object {}  terminal state {}  steps {}",
            pct(a.detected_object),
            pct(a.terminal_state),
            pct(a.steps)
        )
    }
}

/// Overlays the keys of `from` that `value` (a default config as JSON) knows, applies
/// the overrides under `prefix`, and returns the merged JSON.
fn merge_value(
    mut value: serde_json::Value,
    from: Option<&serde_json::Value>,
    overrides: &[(String, serde_json::Value)],
    prefix: &str,
    path: &Path,
) -> Result<serde_json::Value, ReplayError> {
    if let (Some(serde_json::Value::Object(src)), serde_json::Value::Object(dst)) =
        (from, &mut value)
    {
        for (k, v) in src {
            if dst.contains_key(k) {
                dst.insert(k.clone(), v.clone());
            } else {
                tracing::warn!(key = %format!("config.{prefix}.{k}"), "stream config key not used by this replay");
            }
        }
    }
    for (key, v) in overrides {
        let Some(rest) = key.strip_prefix(prefix).and_then(|r| r.strip_prefix('.')) else {
            continue;
        };
        let mut slot = &mut value;
        for part in rest.split('.') {
            slot = slot.get_mut(part).ok_or_else(|| ReplayError::Config {
                path: path.to_path_buf(),
                key: key.clone(),
                message: "no such key".into(),
            })?;
        }
        *slot = v.clone();
    }
    Ok(value)
}

/// [`merge_value`] over the JSON of `defaults` with extra keys `extra` (each `null` by
/// default) that are not part of `T`; returns the config and the extra keys' values.
fn merge_config<T: Serialize + serde::de::DeserializeOwned>(
    defaults: &T,
    extra: &[&str],
    from: Option<&serde_json::Value>,
    overrides: &[(String, serde_json::Value)],
    prefix: &str,
    path: &Path,
) -> Result<(T, Vec<serde_json::Value>), ReplayError> {
    let mut value = serde_json::to_value(defaults).expect("configs serialise");
    if let Some(map) = value.as_object_mut() {
        for k in extra {
            map.insert((*k).to_owned(), serde_json::Value::Null);
        }
    }
    let mut value = merge_value(value, from, overrides, prefix, path)?;
    let extras = extra
        .iter()
        .map(|k| {
            value
                .as_object_mut()
                .and_then(|m| m.remove(*k))
                .unwrap_or_default()
        })
        .collect();
    let config = serde_json::from_value(value).map_err(|e| ReplayError::Config {
        path: path.to_path_buf(),
        key: format!("config.{prefix}"),
        message: e.to_string(),
    })?;
    Ok((config, extras))
}

/// What a replay takes from the header's `config` and the overrides.
#[derive(Debug)]
struct Configs {
    learner: LearnerConfig,
    lm: LmConfig,
    /// `lm.vote_displacement` as given (`null` when absent); read for several LMs only.
    vote_displacement: serde_json::Value,
    /// `terminal.match_count` as given (`null` when absent); read for several LMs only.
    match_count: serde_json::Value,
}

/// The learner and LM configs of a replay: header values, then overrides.
fn configs(
    header_config: &serde_json::Value,
    options: &ReplayOptions,
    path: &Path,
) -> Result<Configs, ReplayError> {
    let overrides: Vec<(String, serde_json::Value)> = options
        .overrides
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.clone())),
            )
        })
        .collect();
    for (k, _) in &overrides {
        if !["learning.", "lm.", "terminal."]
            .iter()
            .any(|p| k.starts_with(p))
        {
            return Err(ReplayError::Config {
                path: path.to_path_buf(),
                key: k.clone(),
                message: "overrides start with learning., lm. or terminal.".into(),
            });
        }
    }
    let (learner, _) = merge_config(
        &LearnerConfig::default(),
        &[],
        header_config.get("learning"),
        &overrides,
        "learning",
        path,
    )?;
    let (mut lm, mut lm_extra) = merge_config(
        &LmConfig::default(),
        &["vote_displacement"],
        header_config.get("lm"),
        &overrides,
        "lm",
        path,
    )?;
    let (terminal, mut terminal_extra) = merge_config(
        &lm.terminal,
        &["match_count"],
        header_config.get("terminal"),
        &overrides,
        "terminal",
        path,
    )?;
    lm.terminal = terminal;
    let invalid = |e: crate::ConfigError| ReplayError::Config {
        path: path.to_path_buf(),
        key: e.key.clone(),
        message: e.to_string(),
    };
    learner.validate().map_err(invalid)?;
    lm.validate().map_err(invalid)?;
    Ok(Configs {
        learner,
        lm,
        vote_displacement: lm_extra.pop().unwrap_or_default(),
        match_count: terminal_extra.pop().unwrap_or_default(),
    })
}

/// The voting config of a replay with `n_lms > 1` LMs: `lm.vote_displacement` and
/// `terminal.match_count` (`min_lms_match`) from the header or the overrides, the
/// header's `vote_matrix` (`null`: all-to-all). Absent (`null`) values take the
/// [`VotingConfig`] defaults.
fn voting_config(
    configs: &Configs,
    vote_matrix: Option<Vec<Vec<usize>>>,
    n_lms: usize,
    path: &Path,
) -> Result<VotingConfig, ReplayError> {
    let config_error = |key: &str, message: String| ReplayError::Config {
        path: path.to_path_buf(),
        key: key.to_owned(),
        message,
    };
    let defaults = VotingConfig::default();
    let vote_displacement = match &configs.vote_displacement {
        serde_json::Value::Null => defaults.vote_displacement,
        v => serde_json::from_value::<VoteDisplacement>(v.clone())
            .map_err(|e| config_error("lm.vote_displacement", e.to_string()))?,
    };
    let min_lms_match = match &configs.match_count {
        serde_json::Value::Null => defaults.min_lms_match,
        v => serde_json::from_value::<usize>(v.clone())
            .map_err(|e| config_error("terminal.match_count", e.to_string()))?,
    };
    let voting = VotingConfig {
        vote_displacement,
        lm_to_lm_vote_matrix: vote_matrix,
        min_lms_match,
    };
    voting.validate_for(n_lms).map_err(|e| {
        // Name the stream's keys, not VotingConfig's.
        let key = e
            .key
            .replace("voting.lm_to_lm_vote_matrix", "vote_matrix")
            .replace("voting.min_lms_match", "terminal.match_count");
        config_error(
            &key,
            format!("{} is invalid: expected {}", e.value, e.expected),
        )
    })?;
    Ok(voting)
}

/// The stream's header `config` for a run with these configs (the inverse of what
/// [`run`] reads): `learning`, `lm` (without `terminal`) and `terminal`.
pub fn header_config(
    learner: &LearnerConfig,
    lm: &LmConfig,
    objects: &[String],
) -> serde_json::Value {
    let mut lm_value = serde_json::to_value(lm).expect("configs serialise");
    let terminal = lm_value
        .as_object_mut()
        .and_then(|m| m.remove("terminal"))
        .unwrap_or_default();
    let mut terminal = terminal;
    if let Some(t) = terminal.as_object_mut() {
        t.insert("match_count".into(), 1.into());
    }
    serde_json::json!({
        "objects": objects,
        "learning": learner,
        "lm": lm_value,
        "terminal": terminal,
    })
}

/// [`header_config`] for several LMs that vote: adds `lm.vote_displacement` and sets
/// `terminal.match_count` to `voting.min_lms_match`. The vote matrix is not part of
/// `config`: it goes into the header's [`crate::stream::Header::vote_matrix`].
pub fn voting_header_config(
    learner: &LearnerConfig,
    lm: &LmConfig,
    voting: &VotingConfig,
    objects: &[String],
) -> serde_json::Value {
    let mut config = header_config(learner, lm, objects);
    if let Some(lm) = config.get_mut("lm").and_then(|v| v.as_object_mut()) {
        lm.insert(
            "vote_displacement".into(),
            serde_json::to_value(voting.vote_displacement).expect("enums serialise"),
        );
    }
    if let Some(t) = config.get_mut("terminal").and_then(|v| v.as_object_mut()) {
        t.insert("match_count".into(), voting.min_lms_match.into());
    }
    config
}

/// The lines of one env step of a multi-LM eval episode: `(line number, LM index,
/// line)`, never empty.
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
    env_steps: usize,
    /// Several LMs: the env-step group being collected.
    group: Option<Group>,
    /// Several LMs: the env step of the last group processed.
    last_env_step: Option<usize>,
    /// Several LMs: the replay's terminal condition was reached.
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

/// The learning modules of the evaluation.
#[derive(Debug)]
enum Evaluator {
    /// One LM: each line is one LM step (STREAM.md "Replay", single LM).
    Single(Box<LearningModule>),
    /// Several LMs that vote.
    Voting(VotingEval),
}

/// Several LMs evaluated as `orchestrator::multi::evaluate_multi_episode` does.
#[derive(Debug)]
struct VotingEval {
    voting: VotingLms,
    /// Per LM, the State it gets at an env step without a line (`pass_message = false`).
    absent: Vec<State>,
    terminal: TerminalConfig,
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

impl VotingEval {
    /// One env-step group, in the order of `evaluate_multi_episode`: every LM takes its
    /// State (LMs without a line get one with `pass_message = false`), votes, terminal
    /// checks; then the matching-step count and the episode's step limits. Before
    /// that, the producer's terminal check at env steps between the previous group and
    /// this one (no LM received a State there, so only `max_total_steps` can end the
    /// episode at them). Does nothing once the episode is finished.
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
        if first_unseen.max(self.terminal.max_total_steps) < group.env_step {
            self.voting.time_out();
            episode.finished = true;
            return Ok(());
        }
        let mut states = self.absent.clone();
        for (_, i, line) in &group.lines {
            states[*i] = line.to_state();
        }
        let timed = group.lines.iter().any(|(_, _, l)| l.use_state);
        let started = Instant::now();
        self.voting.step(&states).map_err(|source| {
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
        if self.voting.is_done() {
            episode.finished = true;
        } else if group.env_step >= self.terminal.max_total_steps
            || self.voting.matching_steps() >= self.terminal.max_eval_steps
        {
            self.voting.time_out();
            episode.finished = true;
        }
        if timed {
            episode.step_ms.push(started.elapsed().as_secs_f64() * 1e3);
        }
        episode.env_steps = group.env_step + 1;
        Ok(())
    }
}

/// Trains on the stream's train episodes and evaluates its eval episodes with the
/// learning modules alone (STREAM.md "Replay").
///
/// - **One LM** (header `lms` of length 1): each eval line is one LM step; the episode
///   times out at a line whose `env_step` reaches `max_total_steps`.
/// - **Several LMs**: LM `i` learns from its own train lines into its own model store
///   (all in the shared model frame of the episode ground truth) and evaluates with
///   the LMs voting ([`VotingLms`], config from `lm.vote_displacement`,
///   `terminal.match_count` and the header's `vote_matrix`). Eval lines are processed
///   one env-step group at a time with the step counting and terminal order of the
///   multi-LM evaluation episode; an episode's `steps` are its matching steps (groups
///   in which at least one LM processed features), and its result is the combined
///   label of ALGORITHM.md 5.4 ([`Outcome::from_detections`]).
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
        Some(voting_config(
            &configs,
            header.vote_matrix.clone(),
            n_lms,
            path,
        )?)
    } else {
        None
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
                            let mut lms = std::mem::take(&mut stores)
                                .into_iter()
                                .map(|s| LearningModule::new(configs.lm.clone(), Arc::new(s)))
                                .collect::<Result<Vec<_>, _>>()
                                .map_err(|e| lm_error(n, e))?;
                            evaluator.insert(match &voting_config {
                                None => Evaluator::Single(Box::new(lms.remove(0))),
                                Some(voting) => Evaluator::Voting(VotingEval {
                                    voting: VotingLms::new(lms, voting.clone())
                                        .map_err(|e| lm_error(n, e.into()))?,
                                    absent: header
                                        .lms
                                        .iter()
                                        .map(|l| absent_state(&l.sender))
                                        .collect(),
                                    terminal: configs.lm.terminal.clone(),
                                }),
                            })
                        }
                    };
                    match evaluator {
                        Evaluator::Single(lm) => lm.reset(),
                        Evaluator::Voting(v) => v.voting.reset(),
                    }
                    eval = Some(EvalEpisode::new(start));
                }
            },
            Line::State(s) => {
                let i = lm_index(&s.lm, n)?;
                match (&mut eval, &mut evaluator) {
                    (Some(episode), Some(Evaluator::Single(lm))) => {
                        if lm.is_done() {
                            continue; // remaining lines of a finished episode are skipped
                        }
                        episode.env_steps = s.env_step + 1;
                        let state = s.to_state();
                        let started = Instant::now();
                        if s.env_step >= lm.config().terminal.max_total_steps {
                            lm.time_out();
                        } else {
                            lm.step(&state).map_err(|e| lm_error(n, e))?;
                        }
                        if s.use_state {
                            episode.step_ms.push(started.elapsed().as_secs_f64() * 1e3);
                        }
                    }
                    (Some(episode), Some(Evaluator::Voting(v))) => {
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
                    let (outcome, stream_exhausted) = match evaluator
                        .as_mut()
                        .expect("created at the eval episode start")
                    {
                        Evaluator::Single(lm) => {
                            let stream_exhausted = !lm.is_done();
                            let detection = lm.time_out().clone();
                            let outcome = Outcome::from_detection(
                                &detection,
                                &episode.start.object,
                                truth.as_ref(),
                                episode.env_steps,
                            );
                            (outcome, stream_exhausted)
                        }
                        Evaluator::Voting(v) => {
                            if let Some(g) = episode.group.take() {
                                v.step_group(&mut episode, g, path)?;
                            }
                            let stream_exhausted = !episode.finished;
                            if stream_exhausted {
                                v.voting.time_out();
                            }
                            let outcome = Outcome::from_detections(
                                &v.voting.detections(),
                                &episode.start.object,
                                truth.as_ref(),
                                v.voting.matching_steps(),
                                episode.env_steps,
                            );
                            (outcome, stream_exhausted)
                        }
                    };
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
