//! The line types of STREAM.md "Lines": the header, `episode_start`, `state` and
//! `episode_end` (whose `outcome` is [`crate::Outcome`]), and [`Line`], one of them.

use cmp_messages::geometry::{from_euler_xyz_deg, quat_from_wxyz};
use cmp_messages::{Features, MorphologicalFeatures, PoseVectors, Rot3, SenderType, State, Vec3};
use serde::{Deserialize, Serialize};

use crate::{Outcome, FORMAT, VERSION};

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
