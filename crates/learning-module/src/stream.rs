//! The observation stream of STREAM.md, format version 1: JSON Lines with a `header`,
//! then episodes of `episode_start`, `state` and `episode_end` lines.
//!
//! Reading ignores unknown keys, rejects a different major version and reports every
//! problem with its line number. Writing emits the keys in the order STREAM.md lists;
//! floats are the shortest round-tripping decimal and absent values `null`.
//! Gzip-compressed streams (`.jsonl.gz`) are not read here: decompress them first.

use std::io::{BufRead, Write};

use cmp_messages::geometry::{from_euler_xyz_deg, quat_from_wxyz, quat_to_wxyz, to_euler_xyz_deg};
use cmp_messages::{
    Features, MorphologicalFeatures, PoseVectors, Quat, Rot3, SenderType, State, Vec3,
};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::lm::{Detection, TerminalState};
use crate::outcome::{
    episode_performance, episode_rotation_error, reported_object, reported_pose, rotation_error,
};

/// The `format` value of the header.
pub const FORMAT: &str = "tbs-observation-stream";
/// The version this crate writes.
pub const VERSION: &str = "1.0";

/// A problem reading or writing a stream.
#[derive(Debug, Error)]
pub enum StreamError {
    /// The underlying reader or writer failed.
    #[error("stream line {line}: {source}")]
    Io {
        /// 1-based line number (0 when writing).
        line: usize,
        /// The IO error.
        source: std::io::Error,
    },
    /// A line is not valid JSON or lacks a required key.
    #[error("stream line {line}: {message}")]
    Json {
        /// 1-based line number.
        line: usize,
        /// serde_json's message (names the key and column).
        message: String,
    },
    /// The first line is not a header.
    #[error("stream line {line}: expected a header line (\"t\":\"header\") first")]
    MissingHeader {
        /// 1-based line number.
        line: usize,
    },
    /// The header's format or major version is not ours.
    #[error(
        "stream line {line}: unsupported stream {what} (this reader reads {FORMAT} version 1.x)"
    )]
    Unsupported {
        /// 1-based line number.
        line: usize,
        /// What was found.
        what: String,
    },
    /// Lines out of the order STREAM.md prescribes.
    #[error("stream line {line}: {message}")]
    Order {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
    },
}

/// `producer` of the header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Producer {
    /// Program name.
    pub name: String,
    /// Program version.
    pub version: String,
    /// Source revision, if known.
    #[serde(default)]
    pub git: Option<String>,
}

/// One entry of the header's `lms` list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmEntry {
    /// LM id, e.g. `LM_0`.
    pub id: String,
    /// The SM feeding it, e.g. `patch`.
    pub sender: String,
}

/// The header line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Always [`FORMAT`].
    pub format: String,
    /// `"1.x"`.
    pub version: String,
    /// Who wrote the stream.
    pub producer: Producer,
    /// ISO-8601 creation time.
    #[serde(default)]
    pub created: Option<String>,
    /// The fixed units (informative).
    #[serde(default)]
    pub units: serde_json::Value,
    /// The producing environment's body frame.
    #[serde(default)]
    pub body_frame: Option<String>,
    /// The run's seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The learning modules, in order.
    pub lms: Vec<LmEntry>,
    /// Per LM (in `lms` order), the LM indices it receives votes from; `null`: every LM
    /// receives the votes of all others (a single LM has none to receive).
    #[serde(default)]
    pub vote_matrix: Option<Vec<Vec<usize>>>,
    /// Summary of the producing run (STREAM.md "header"); the replay reads `learning`,
    /// `lm` and `terminal` from it.
    #[serde(default)]
    pub config: serde_json::Value,
}

impl Header {
    /// A header for a stream written by this crate, without a vote matrix (set
    /// [`Self::vote_matrix`] for several LMs that do not vote all-to-all).
    pub fn new(producer: Producer, lms: Vec<LmEntry>, config: serde_json::Value) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION.into(),
            producer,
            created: None,
            units: serde_json::json!({
                "length": "m",
                "curvature_log": "sign(k)*ln(1+|k|), k in 1/m",
                "hsv": "[0,1]",
                "euler": "scipy xyz extrinsic, deg",
                "quaternion": "wxyz, body_from_model"
            }),
            body_frame: None,
            seed: None,
            lms,
            vote_matrix: None,
            config,
        }
    }
}

/// `train` or `eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Supervised training.
    Train,
    /// Evaluation.
    Eval,
}

/// The `episode_start` line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStart {
    /// Episode number over the whole file.
    pub episode: usize,
    /// Train or eval.
    pub mode: Mode,
    /// Index within its mode.
    pub epoch: usize,
    /// The object shown.
    pub object: String,
    /// `body_from_model`, wxyz (authoritative when present).
    #[serde(default)]
    pub rotation_quat_wxyz: Option<[f64; 4]>,
    /// `body_from_model` as SciPy "xyz" Euler degrees.
    #[serde(default)]
    pub rotation_euler_xyz_deg: Option<[f64; 3]>,
    /// Object position in the body frame.
    pub position: [f64; 3],
    /// Object scale.
    #[serde(default)]
    pub scale: Option<f64>,
}

/// Rotation from a quaternion (authoritative) or Euler angles (STREAM.md "Units").
pub fn rotation_of(quat_wxyz: Option<[f64; 4]>, euler_xyz_deg: Option<[f64; 3]>) -> Option<Rot3> {
    quat_wxyz
        .map(|q| quat_from_wxyz(q).to_rotation_matrix())
        .or_else(|| euler_xyz_deg.map(from_euler_xyz_deg))
}

impl EpisodeStart {
    /// The episode's `body_from_model`, if given.
    pub fn body_from_model(&self) -> Option<Rot3> {
        rotation_of(self.rotation_quat_wxyz, self.rotation_euler_xyz_deg)
    }
}

/// Ground truth on train `state` lines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// The object.
    pub object: String,
    /// `body_from_model`, wxyz.
    pub rotation_quat_wxyz: [f64; 4],
    /// Object position in the body frame.
    pub position: [f64; 3],
}

/// A `state` line: what one LM received at one env step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateLine {
    /// Episode number.
    pub episode: usize,
    /// 0-based env step of the episode.
    pub env_step: usize,
    /// The receiving LM.
    pub lm: String,
    /// The sending SM.
    pub sender: String,
    /// Monty's `process_features_in_lm`; false: location-only.
    pub use_state: bool,
    /// Location in the body frame.
    pub location: Option<[f64; 3]>,
    /// Whether the sensed point is on the object.
    pub on_object: bool,
    /// Rows n, d1, d2 in the body frame.
    #[serde(default)]
    pub pose_vectors: Option<[[f64; 3]; 3]>,
    /// `|k1 - k2| >= 10`.
    #[serde(default)]
    pub pose_fully_defined: Option<bool>,
    /// Hue, saturation, value.
    #[serde(default)]
    pub hsv: Option<[f64; 3]>,
    /// Log principal curvatures.
    #[serde(default)]
    pub principal_curvatures_log: Option<[f64; 2]>,
    /// Ground truth, on train lines only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt: Option<GroundTruth>,
}

impl StateLine {
    /// The line for `state` as received by `lm` (features only when processed).
    pub fn from_state(
        episode: usize,
        env_step: usize,
        lm: &str,
        state: &State,
        gt: Option<GroundTruth>,
    ) -> Self {
        let m = &state.morphological_features;
        let f = &state.non_morphological_features;
        let use_state = state.process_features_in_lm;
        Self {
            episode,
            env_step,
            lm: lm.to_owned(),
            sender: state.sender_id.clone(),
            use_state,
            location: state.location.map(Into::into),
            on_object: state.on_object(),
            pose_vectors: m.pose_vectors.filter(|_| use_state).map(Into::into),
            pose_fully_defined: m.pose_fully_defined.filter(|_| use_state),
            hsv: f.hsv.filter(|_| use_state),
            principal_curvatures_log: f.principal_curvatures_log.filter(|_| use_state),
            gt,
        }
    }

    /// The CMP State the LM receives (STREAM.md "Feeding Monty": confidence 1, delivered,
    /// sender type SM). Feature keys of a location-only line are ignored.
    pub fn to_state(&self) -> State {
        let features = |v| if self.use_state { v } else { None };
        State {
            location: self.location.map(Vec3::from),
            morphological_features: MorphologicalFeatures {
                pose_vectors: features(self.pose_vectors.map(PoseVectors::from)),
                pose_fully_defined: if self.use_state {
                    self.pose_fully_defined
                } else {
                    None
                },
                on_object: if self.on_object { 1.0 } else { 0.0 },
            },
            non_morphological_features: Features {
                hsv: if self.use_state { self.hsv } else { None },
                principal_curvatures_log: if self.use_state {
                    self.principal_curvatures_log
                } else {
                    None
                },
                ..Features::default()
            },
            confidence: 1.0,
            pass_message: true,
            process_features_in_lm: self.use_state,
            sender_id: self.sender.clone(),
            sender_type: SenderType::SensorModule,
            displacement: None,
        }
    }
}

/// The performance class of `outcome.performance` (ALGORITHM.md 8.9): the one type of
/// [`crate::outcome`]. Besides STREAM.md's five values, an eval episode whose LMs never
/// saw the object is written as `patch_off_object`.
pub use crate::outcome::Performance;

/// The `outcome` of an eval `episode_end`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// How the episode ended.
    pub terminal_state: TerminalState,
    /// The detected object.
    pub detected_object: Option<String>,
    /// The label.
    pub performance: Performance,
    /// Detected `body_from_model`, wxyz.
    #[serde(default)]
    pub rotation_quat_wxyz: Option<[f64; 4]>,
    /// Detected `body_from_model`, SciPy "xyz" Euler degrees.
    #[serde(default)]
    pub rotation_euler_xyz_deg: Option<[f64; 3]>,
    /// The symmetric pose set, wxyz.
    #[serde(default)]
    pub symmetric_rotations_quat_wxyz: Option<Vec<[f64; 4]>>,
    /// Rotation error in degrees (correct and correct_mlh only).
    #[serde(default)]
    pub rotation_error_deg: Option<f64>,
    /// LM processed steps.
    pub lm_steps: usize,
    /// Env steps.
    pub env_steps: usize,
}

fn wxyz(r: &Rot3) -> [f64; 4] {
    quat_to_wxyz(&Quat::from_rotation_matrix(r))
}

/// ALGORITHM.md 4.4: Euler degrees rounded to 3 decimals, mod 360.
fn rounded_euler_xyz_deg(r: &Rot3) -> [f64; 3] {
    to_euler_xyz_deg(r).map(|a| ((a.rem_euclid(360.0)) * 1000.0).round() / 1000.0)
}

impl Outcome {
    /// The outcome of `detection` for an episode showing `object` at `true_rotation`,
    /// scored by [`Performance::of`]: the reported object and pose are the match's, or on
    /// a time-out the MLH's.
    pub fn from_detection(
        detection: &Detection,
        object: &str,
        true_rotation: Option<&Rot3>,
        env_steps: usize,
    ) -> Self {
        let performance = Performance::of(detection, object);
        let pose = reported_pose(detection, performance);
        Self {
            terminal_state: detection.terminal_state,
            detected_object: reported_object(detection, performance).map(str::to_owned),
            performance,
            rotation_quat_wxyz: pose.as_ref().map(wxyz),
            rotation_euler_xyz_deg: pose.as_ref().map(rounded_euler_xyz_deg),
            symmetric_rotations_quat_wxyz: (performance == Performance::Correct
                || performance == Performance::Confused)
                .then_some(&detection.symmetric_rotations)
                .filter(|s| !s.is_empty())
                .map(|s| s.iter().map(wxyz).collect()),
            rotation_error_deg: true_rotation
                .and_then(|t| rotation_error(detection, performance, t))
                .map(f64::to_degrees),
            lm_steps: detection.lm_steps,
            env_steps,
        }
    }

    /// The combined outcome of several LMs' detections (ALGORITHM.md 5.4, 8.9), as the
    /// multi-LM evaluation episode reports it: the strongest LM class
    /// ([`episode_performance`], first LM on ties) with that LM's terminal state, object
    /// and pose (`time_out` and `confused_mlh` without detections); the rotation error is
    /// the mean over the LMs that have one ([`episode_rotation_error`]). `lm_steps` is
    /// the episode's matching steps: the env steps at which at least one LM processed
    /// features.
    pub fn from_detections(
        detections: &[&Detection],
        object: &str,
        true_rotation: Option<&Rot3>,
        lm_steps: usize,
        env_steps: usize,
    ) -> Self {
        let Some((index, performance)) = episode_performance(detections, object) else {
            return Self {
                terminal_state: TerminalState::TimeOut,
                detected_object: None,
                performance: Performance::ConfusedMlh,
                rotation_quat_wxyz: None,
                rotation_euler_xyz_deg: None,
                symmetric_rotations_quat_wxyz: None,
                rotation_error_deg: None,
                lm_steps,
                env_steps,
            };
        };
        let chosen = detections[index];
        let one = Self::from_detection(chosen, object, None, env_steps);
        Self {
            rotation_error_deg: if performance.is_correct() {
                true_rotation
                    .and_then(|t| episode_rotation_error(detections, object, t))
                    .map(f64::to_degrees)
            } else {
                None
            },
            lm_steps,
            ..one
        }
    }
}

/// The `episode_end` line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEnd {
    /// Episode number.
    pub episode: usize,
    /// Train or eval.
    pub mode: Mode,
    /// The object shown.
    pub object: String,
    /// The producing run's outcome; `null` for train episodes.
    #[serde(default)]
    pub outcome: Option<Outcome>,
    /// Per-LM outcomes for several LMs.
    #[serde(default)]
    pub per_lm: Option<Vec<Outcome>>,
    /// Timings of the producing run.
    #[serde(default)]
    pub timing: serde_json::Value,
}

/// One line of a stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "t", rename_all = "snake_case")]
pub enum Line {
    /// The header (line 1).
    Header(Header),
    /// An episode begins.
    EpisodeStart(EpisodeStart),
    /// A State received by an LM.
    State(StateLine),
    /// An episode ends.
    EpisodeEnd(EpisodeEnd),
}

/// Reads a stream line by line, checking the header and the line order of STREAM.md.
#[derive(Debug)]
pub struct StreamReader<R> {
    reader: R,
    line: usize,
    buffer: String,
    seen_eval: bool,
    open_episode: Option<(usize, Mode)>,
    /// Every episode number so far: `episode` counts over the whole file, so a repeated
    /// number is a duplicated episode, which would be counted twice.
    seen_episodes: std::collections::HashSet<usize>,
}

impl<R: BufRead> StreamReader<R> {
    /// Reads and checks the header; the reader then yields the following lines.
    pub fn new(reader: R) -> Result<(Header, Self), StreamError> {
        let mut this = Self {
            reader,
            line: 0,
            buffer: String::new(),
            seen_eval: false,
            open_episode: None,
            seen_episodes: std::collections::HashSet::new(),
        };
        let header = this.read_header()?;
        if header.format != FORMAT {
            return Err(StreamError::Unsupported {
                line: 1,
                what: format!("format '{}'", header.format),
            });
        }
        if header.version.split('.').next() != Some("1") {
            return Err(StreamError::Unsupported {
                line: 1,
                what: format!("version '{}'", header.version),
            });
        }
        Ok((header, this))
    }

    /// The 1-based number of the last line read.
    pub fn line_number(&self) -> usize {
        self.line
    }

    fn read_header(&mut self) -> Result<Header, StreamError> {
        let n = self
            .reader
            .read_line(&mut self.buffer)
            .map_err(|source| StreamError::Io { line: 1, source })?;
        self.line = 1;
        let value: serde_json::Value =
            match serde_json::from_str(self.buffer.trim_end_matches(['\n', '\r'])) {
                Ok(v) if n > 0 => v,
                _ => return Err(StreamError::MissingHeader { line: 1 }),
            };
        if value.get("t").and_then(|t| t.as_str()) != Some("header") {
            return Err(StreamError::MissingHeader { line: 1 });
        }
        serde_json::from_value(value).map_err(|e| StreamError::Json {
            line: 1,
            message: e.to_string(),
        })
    }

    fn next_raw(&mut self) -> Result<Option<Line>, StreamError> {
        self.buffer.clear();
        let n = self
            .reader
            .read_line(&mut self.buffer)
            .map_err(|source| StreamError::Io {
                line: self.line + 1,
                source,
            })?;
        if n == 0 {
            return Ok(None);
        }
        self.line += 1;
        let text = self.buffer.trim_end_matches(['\n', '\r']);
        serde_json::from_str(text)
            .map(Some)
            .map_err(|e| StreamError::Json {
                line: self.line,
                message: e.to_string(),
            })
    }

    /// The next line after the header, checked for order; `None` at the end.
    pub fn next_line(&mut self) -> Result<Option<Line>, StreamError> {
        let Some(line) = self.next_raw()? else {
            if let Some((episode, _)) = self.open_episode {
                return Err(self.order(format!(
                    "the stream ends inside episode {episode} (no episode_end)"
                )));
            }
            return Ok(None);
        };
        match &line {
            Line::Header(_) => return Err(self.order("a second header".into())),
            Line::EpisodeStart(s) => {
                if let Some((episode, _)) = self.open_episode {
                    return Err(self.order(format!(
                        "episode_start {} inside episode {episode}",
                        s.episode
                    )));
                }
                if s.mode == Mode::Train && self.seen_eval {
                    return Err(
                        self.order(format!("train episode {} after an eval episode", s.episode))
                    );
                }
                if !self.seen_episodes.insert(s.episode) {
                    return Err(self.order(format!(
                        "episode {} appears a second time (episode numbers count over the whole file)",
                        s.episode
                    )));
                }
                self.seen_eval |= s.mode == Mode::Eval;
                self.open_episode = Some((s.episode, s.mode));
            }
            Line::State(s) => match self.open_episode {
                Some((episode, _)) if episode == s.episode => {}
                _ => {
                    return Err(self.order(format!(
                        "state of episode {} outside that episode",
                        s.episode
                    )))
                }
            },
            Line::EpisodeEnd(e) => match self.open_episode.take() {
                Some((episode, _)) if episode == e.episode => {}
                _ => {
                    return Err(self.order(format!(
                        "episode_end {} without its episode_start",
                        e.episode
                    )))
                }
            },
        }
        Ok(Some(line))
    }

    fn order(&self, message: String) -> StreamError {
        StreamError::Order {
            line: self.line,
            message,
        }
    }
}

/// Writes stream lines.
#[derive(Debug)]
pub struct StreamWriter<W: Write> {
    writer: W,
}

impl<W: Write> StreamWriter<W> {
    /// A writer; call [`Self::write`] with the header first.
    pub fn new(writer: W) -> Self {
        Self { writer }
    }

    /// Writes one line.
    pub fn write(&mut self, line: &Line) -> Result<(), StreamError> {
        let io = |source| StreamError::Io { line: 0, source };
        serde_json::to_writer(&mut self.writer, line).map_err(|e| io(e.into()))?;
        self.writer.write_all(b"\n").map_err(io)
    }

    /// Flushes what is buffered to the inner writer.
    pub fn flush(&mut self) -> Result<(), StreamError> {
        self.writer
            .flush()
            .map_err(|source| StreamError::Io { line: 0, source })
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> Result<W, StreamError> {
        self.writer
            .flush()
            .map_err(|source| StreamError::Io { line: 0, source })?;
        Ok(self.writer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = r#"{"t":"header","format":"tbs-observation-stream","version":"1.3","producer":{"name":"tbs","version":"0.3.0","git":"abc"},"created":"2026-08-21T10:00:00Z","units":{},"body_frame":"mujoco: z up","seed":42,"lms":[{"id":"LM_0","sender":"patch"}],"vote_matrix":null,"config":{},"future_key":1}"#;

    fn read_all(text: &str) -> Result<Vec<Line>, StreamError> {
        let (_, mut r) = StreamReader::new(text.as_bytes())?;
        let mut out = Vec::new();
        while let Some(l) = r.next_line()? {
            out.push(l);
        }
        Ok(out)
    }

    #[test]
    fn reads_the_documented_lines_and_ignores_unknown_keys() {
        let text = [
            HEADER,
            r#"{"t":"episode_start","episode":0,"mode":"train","epoch":0,"object":"mug","rotation_quat_wxyz":[1.0,0.0,0.0,0.0],"rotation_euler_xyz_deg":[0.0,0.0,0.0],"position":[0.0,1.5,0.0],"scale":1.0}"#,
            r#"{"t":"state","episode":0,"env_step":12,"lm":"LM_0","sender":"patch","use_state":true,"location":[0.012,1.503,0.031],"on_object":true,"pose_vectors":[[0.0,0.0,1.0],[1.0,0.0,0.0],[0.0,1.0,0.0]],"pose_fully_defined":true,"hsv":[0.61,0.83,0.44],"principal_curvatures_log":[3.2,0.4],"gt":{"object":"mug","rotation_quat_wxyz":[1.0,0.0,0.0,0.0],"position":[0.0,1.5,0.0]},"extra":[1,2]}"#,
            r#"{"t":"state","episode":0,"env_step":13,"lm":"LM_0","sender":"patch","use_state":false,"location":[0.0,1.5,0.0],"on_object":false,"pose_vectors":null,"pose_fully_defined":null,"hsv":null,"principal_curvatures_log":null}"#,
            r#"{"t":"episode_end","episode":0,"mode":"train","object":"mug","outcome":null,"per_lm":null,"timing":{"train_secs":0.1}}"#,
        ]
        .join("\n");
        let lines = read_all(&text).unwrap();
        assert_eq!(lines.len(), 4);
        let Line::State(s) = &lines[1] else {
            panic!("{:?}", lines[1])
        };
        let state = s.to_state();
        assert!(state.process_features_in_lm);
        assert_eq!(
            state.non_morphological_features.hsv,
            Some([0.61, 0.83, 0.44])
        );
        let Line::State(s) = &lines[2] else { panic!() };
        assert!(!s.to_state().process_features_in_lm);
    }

    #[test]
    fn errors_name_the_line() {
        let v2 = HEADER.replace("\"1.3\"", "\"2.0\"");
        let err = read_all(&v2).unwrap_err();
        assert!(
            err.to_string().contains("line 1") && err.to_string().contains("version '2.0'"),
            "{err}"
        );
        let bad = format!("{HEADER}\n{{\"t\":\"episode_start\",\"episode\":0}}");
        let err = read_all(&bad).unwrap_err();
        assert!(err.to_string().starts_with("stream line 2:"), "{err}");
        let orphan = format!(
            "{HEADER}\n{}",
            r#"{"t":"state","episode":5,"env_step":0,"lm":"LM_0","sender":"patch","use_state":false,"location":null,"on_object":false}"#
        );
        assert!(matches!(
            read_all(&orphan),
            Err(StreamError::Order { line: 2, .. })
        ));
        assert!(matches!(
            read_all("{\"t\":\"state\"}"),
            Err(StreamError::MissingHeader { line: 1 })
        ));
        let unterminated = format!(
            "{HEADER}\n{}",
            r#"{"t":"episode_start","episode":0,"mode":"eval","epoch":0,"object":"mug","position":[0.0,1.5,0.0]}"#
        );
        assert!(matches!(
            read_all(&unterminated),
            Err(StreamError::Order { line: 2, .. })
        ));
        // Issue 22 item 4: a duplicated episode is an error, not counted twice.
        let episode = concat!(
            r#"{"t":"episode_start","episode":0,"mode":"eval","epoch":0,"object":"mug","position":[0.0,1.5,0.0]}"#,
            "\n",
            r#"{"t":"episode_end","episode":0,"mode":"eval","object":"mug"}"#
        );
        let twice = format!("{HEADER}\n{episode}\n{episode}");
        let err = read_all(&twice).unwrap_err();
        assert!(
            matches!(err, StreamError::Order { line: 4, .. })
                && err.to_string().contains("episode 0 appears a second time"),
            "{err}"
        );
        assert!(read_all(&format!("{HEADER}\n{episode}")).is_ok());
    }

    #[test]
    fn written_lines_read_back_identically() {
        let header = Header::new(
            Producer {
                name: "t".into(),
                version: "0".into(),
                git: None,
            },
            vec![LmEntry {
                id: "LM_0".into(),
                sender: "patch".into(),
            }],
            serde_json::json!({}),
        );
        let start = EpisodeStart {
            episode: 0,
            mode: Mode::Eval,
            epoch: 0,
            object: "mug".into(),
            rotation_quat_wxyz: Some([0.5, 0.5, 0.5, -0.5]),
            rotation_euler_xyz_deg: None,
            position: [0.0, 1.5, 0.0],
            scale: None,
        };
        let state = StateLine {
            episode: 0,
            env_step: 0,
            lm: "LM_0".into(),
            sender: "patch".into(),
            use_state: true,
            location: Some([0.1, 1.0 / 3.0, -3.0e-5]),
            on_object: true,
            pose_vectors: Some([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
            pose_fully_defined: Some(false),
            hsv: Some([0.1, 0.2, 0.3]),
            principal_curvatures_log: None,
            gt: None,
        };
        let end = EpisodeEnd {
            episode: 0,
            mode: Mode::Eval,
            object: "mug".into(),
            outcome: None,
            per_lm: None,
            timing: serde_json::Value::Null,
        };
        let lines = vec![
            Line::Header(header),
            Line::EpisodeStart(start),
            Line::State(state),
            Line::EpisodeEnd(end),
        ];
        let mut w = StreamWriter::new(Vec::new());
        for l in &lines {
            w.write(l).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        assert!(text.starts_with("{\"t\":\"header\",\"format\""), "{text}");
        assert!(
            text.contains("\"principal_curvatures_log\":null"),
            "absent values are null"
        );
        let back = read_all(&text).unwrap();
        assert_eq!(back, lines[1..].to_vec());
    }
}
