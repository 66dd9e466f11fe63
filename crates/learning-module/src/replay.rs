//! Replay of an observation stream through the learning module alone (STREAM.md
//! "Replay"): train on the train episodes, evaluate the eval episodes, report.
//!
//! Timings cover only learning-module work: reading and parsing lines is outside the
//! timed sections.

use std::collections::BTreeSet;
use std::io::{BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cmp_messages::{Rot3, Vec3};
use serde::Serialize;
use thiserror::Error;

use crate::config::{LearnerConfig, LmConfig};
use crate::learner::Learner;
use crate::lm::{LearningModule, TerminalState};
use crate::store::ModelStore;
use crate::stream::{EpisodeStart, Line, Mode, Outcome, Performance, StreamError, StreamReader};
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
    /// Median LM steps.
    pub median_steps: Option<f64>,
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

fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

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
            "median steps          {}",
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

/// Overlays the known keys of `from` onto the JSON of a default config, applies the
/// overrides under `prefix`, and deserialises the result.
fn merge_config<T: Serialize + serde::de::DeserializeOwned>(
    defaults: &T,
    from: Option<&serde_json::Value>,
    ignored: &[&str],
    overrides: &[(String, serde_json::Value)],
    prefix: &str,
    path: &Path,
) -> Result<T, ReplayError> {
    let mut value = serde_json::to_value(defaults).expect("configs serialise");
    let config_error = |key: String, message: String| ReplayError::Config {
        path: path.to_path_buf(),
        key,
        message,
    };
    if let (Some(serde_json::Value::Object(src)), serde_json::Value::Object(dst)) =
        (from, &mut value)
    {
        for (k, v) in src {
            if dst.contains_key(k) {
                dst.insert(k.clone(), v.clone());
            } else if !ignored.contains(&k.as_str()) {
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
            slot = slot
                .get_mut(part)
                .ok_or_else(|| config_error(key.clone(), "no such key".into()))?;
        }
        *slot = v.clone();
    }
    serde_json::from_value(value)
        .map_err(|e| config_error(format!("config.{prefix}"), e.to_string()))
}

/// The learner and LM configs of a replay: header values, then overrides.
fn configs(
    header_config: &serde_json::Value,
    options: &ReplayOptions,
    path: &Path,
) -> Result<(LearnerConfig, LmConfig), ReplayError> {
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
    let learner = merge_config(
        &LearnerConfig::default(),
        header_config.get("learning"),
        &[],
        &overrides,
        "learning",
        path,
    )?;
    let mut lm = merge_config(
        &LmConfig::default(),
        header_config.get("lm"),
        &["vote_displacement"],
        &overrides,
        "lm",
        path,
    )?;
    lm.terminal = merge_config(
        &lm.terminal,
        header_config.get("terminal"),
        &["match_count"],
        &overrides,
        "terminal",
        path,
    )?;
    let invalid = |e: crate::ConfigError| ReplayError::Config {
        path: path.to_path_buf(),
        key: e.key.clone(),
        message: e.to_string(),
    };
    learner.validate().map_err(invalid)?;
    lm.validate().map_err(invalid)?;
    Ok((learner, lm))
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

/// An eval episode in progress.
#[derive(Debug)]
struct EvalEpisode {
    start: EpisodeStart,
    step_ms: Vec<f64>,
    env_steps: usize,
}

/// Trains on the stream's train episodes and evaluates its eval episodes with the LM
/// alone (STREAM.md "Replay"). Single-LM streams only (voting is a later issue).
pub fn run(path: &Path, options: &ReplayOptions) -> Result<ReplayReport, ReplayError> {
    let file = std::fs::File::open(path).map_err(|source| ReplayError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let stream_error = |source| ReplayError::Stream {
        path: path.to_path_buf(),
        source,
    };
    if path.extension().is_some_and(|e| e == "gz") {
        return Err(ReplayError::Unsupported {
            path: path.to_path_buf(),
            line: 0,
            message: "gzip-compressed streams are not read; decompress the file first".into(),
        });
    }
    let (header, mut reader) = StreamReader::new(BufReader::new(file)).map_err(stream_error)?;
    if header.lms.len() != 1 {
        return Err(ReplayError::Unsupported {
            path: path.to_path_buf(),
            line: 1,
            message: format!("the header lists {} LMs; replay supports single-LM streams (voting is not implemented)", header.lms.len()),
        });
    }
    let (learner_config, lm_config) = configs(&header.config, options, path)?;
    let lm_error = |line, source| ReplayError::Lm {
        path: path.to_path_buf(),
        line,
        source,
    };

    let mut learner = Learner::new(learner_config).map_err(|e| lm_error(1, e))?;
    let mut store = ModelStore::new();
    let mut train_secs = 0.0;
    let mut trained = BTreeSet::new();
    let mut train_start: Option<EpisodeStart> = None;
    let mut lm: Option<LearningModule> = None;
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
                    let lm = match &mut lm {
                        Some(lm) => lm,
                        None => lm.insert(
                            LearningModule::new(
                                lm_config.clone(),
                                Arc::new(std::mem::take(&mut store)),
                            )
                            .map_err(|e| lm_error(n, e))?,
                        ),
                    };
                    lm.reset();
                    eval = Some(EvalEpisode {
                        start,
                        step_ms: Vec::new(),
                        env_steps: 0,
                    });
                }
            },
            Line::State(s) => {
                if let Some(episode) = &mut eval {
                    let lm = lm.as_mut().expect("created at the eval episode start");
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
                } else if s.use_state {
                    let state = s.to_state();
                    let started = Instant::now();
                    learner.observe(&state).map_err(|e| lm_error(n, e))?;
                    train_secs += started.elapsed().as_secs_f64();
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
                    learner.finish_episode(
                        &mut store,
                        &start.object,
                        &body_from_model,
                        &Vec3::from(start.position),
                    );
                    train_secs += started.elapsed().as_secs_f64();
                    trained.insert(start.object);
                }
                Mode::Eval => {
                    let episode = eval.take().expect("the reader pairs episode lines");
                    let lm = lm.as_mut().expect("created at the eval episode start");
                    let stream_exhausted = !lm.is_done();
                    let detection = lm.time_out().clone();
                    let truth: Option<Rot3> = episode.start.body_from_model();
                    let outcome = Outcome::from_detection(
                        &detection,
                        &episode.start.object,
                        truth.as_ref(),
                        episode.env_steps,
                    );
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
