//! Experiment configs (`configs/*.toml`), validated on load: an unknown key, a wrong type
//! or an out-of-range value is an error naming the file, the line and the key.

use std::path::{Path, PathBuf};

use cmp_messages::geometry::{
    EVALUATION_ROTATIONS_5_EULER_XYZ_DEG, TRAINING_ROTATIONS_32_EULER_XYZ_DEG,
    TRAINING_ROTATIONS_EULER_XYZ_DEG,
};
use environment::AgentKind;
use goal_state_generator::GsgConfig;
use learning_module::{LearnerConfig, LmConfig, TerminalConfig};
use motor_system::{DistantPolicy, MotorConfig};
use serde::{Deserialize, Serialize};
use thiserror::Error;

mod checks;
mod objects;
mod patches;
pub use checks::{renamed_keys, RENAMED_KEYS};
pub use objects::{
    evaluated_tasks, named_object_list, task_order, DISTINCT_10, SIMILAR_10, YCB_77,
};
pub use patches::{PatchLayout, PatchesConfig, PATCH, VIEW_FINDER};

/// A config that cannot be used, with where the problem is.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A syntax error, unknown key or wrong type.
    #[error("{path}:{line}: key '{key}': {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when unknown).
        line: usize,
        /// Dotted key path.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value outside its range.
    #[error("{path}:{line}: key '{key}': {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line of the key (0 when it is a default).
        line: usize,
        /// Dotted key path.
        key: String,
        /// What was expected.
        message: String,
    },
}

/// Where objects come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectSourceKind {
    /// The project's generated shapes.
    Builtin,
    /// YCB scans from `--ycb-dir`.
    Ycb,
}

/// Which objects an experiment uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectsConfig {
    /// `builtin` or `ycb`.
    pub source: ObjectSourceKind,
    /// A named list (`all`, `distinct_10`, `similar_10`, `ycb_77`) or `custom` with `names`.
    #[serde(default = "default_list")]
    pub list: String,
    /// The objects when `list = "custom"`.
    #[serde(default)]
    pub names: Vec<String>,
}

fn default_list() -> String {
    "all".into()
}

/// Training settings (ALGORITHM.md 8.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingConfig {
    /// `distant` (spiral scan) or `surface`.
    pub agent: AgentKind,
    /// `training_14`, `training_first_3`, `training_32` (the few-shot list), or
    /// `custom` with `rotations_euler_xyz_deg`; epoch `e` shows every object at rotation
    /// `e` of the list.
    #[serde(default = "default_training_rotations")]
    pub rotations: String,
    /// Explicit rotations for `rotations = "custom"`.
    #[serde(default)]
    pub rotations_euler_xyz_deg: Vec<[f64; 3]>,
    /// Train on the first `epochs` rotations of the list only (default: all of them).
    /// A condition's `checkpoint` sets it; part of the model key when set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    /// Also write the models after each of these epoch counts (ascending, each below
    /// the number of rotations): model files like any other, those of this setup with
    /// `epochs` set, so a later run of that setup loads them. Not part of the model
    /// key: they change no model of the full training.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub checkpoints: Vec<usize>,
    /// Stop after this many processed steps (`num_exploratory_steps`).
    #[serde(default = "default_exploratory_steps")]
    pub num_exploratory_steps: usize,
    /// Stop after this many environment steps.
    #[serde(default = "default_training_total_steps")]
    pub max_total_steps: usize,
    /// The learner (de-duplication thresholds, point cap).
    #[serde(default)]
    pub learning: LearnerConfig,
}

fn default_training_rotations() -> String {
    "training_14".into()
}
fn default_exploratory_steps() -> usize {
    500
}
fn default_training_total_steps() -> usize {
    6000
}

/// Sensor noise of an evaluation (ALGORITHM.md 8.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    /// No noise.
    None,
    /// Location noise only (paper Figs. 5 and 6).
    Location,
    /// The full noise set of 2.7.
    Full,
}

/// One evaluation condition: one row of the summary table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// Condition name (the summary row is `experiment/name` when there are several).
    #[serde(default = "default_condition")]
    pub name: String,
    /// `distant` or `surface`.
    pub agent: AgentKind,
    /// `evaluation_5`, `training_14`, `training_first_3`, `random_N` or `custom`.
    pub rotations: String,
    /// Explicit rotations for `rotations = "custom"`.
    #[serde(default)]
    pub rotations_euler_xyz_deg: Vec<[f64; 3]>,
    /// Use the goal-state generator's jumps (section 6).
    #[serde(default = "default_true")]
    pub hypothesis_testing: bool,
    /// Sensor noise.
    #[serde(default = "default_noise")]
    pub noise: NoiseKind,
    /// The paper's "new colour" condition.
    #[serde(default)]
    pub new_colour: bool,
    /// Step limits (ALGORITHM.md 8.6).
    #[serde(default)]
    pub terminal: TerminalConfig,
    /// Number of patches (voting LMs) for this condition, overriding `[patches] count`
    /// (the paper's Fig. 6 sweeps it).
    #[serde(default)]
    pub patches: Option<usize>,
    /// The distant agent's policy between jumps: `random_walk` (the paper, 7.4a) or
    /// `salience_saccades` (Monty HEAD's benchmarks, 7.4b).
    #[serde(default, skip_serializing_if = "DistantPolicy::is_default")]
    pub distant_policy: DistantPolicy,
    /// Evaluate the models after this many training epochs (the first `checkpoint`
    /// rotations of `[training] rotations`, one of `[training] checkpoints`) instead of
    /// the fully trained ones (the paper's Fig. 7a).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<usize>,
    /// Continual learning (the paper's Fig. 7b): the objects are learned one per task,
    /// in alphabetical order, into one memory, and after each evaluated task the memory
    /// is evaluated on the objects learned so far, at this condition's rotations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continual: Option<ContinualConfig>,
    /// This condition's models: trained as this table says instead of `[training]`
    /// (the paper's Fig. 5 evaluates distant-agent and surface-agent models side by
    /// side). Conditions with the same training share it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<TrainingConfig>,
    /// Evaluate on these of the experiment's objects only (`distinct_10`, `similar_10`),
    /// on the models of all of them (the paper's Fig. 4: the 10 similar objects with
    /// the 77-object model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub objects: Option<String>,
}

/// `[[evaluation]] continual = { every = K }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContinualConfig {
    /// Evaluate after every `every`-th task (tasks K, 2K, ... counted from 1) and after
    /// the last; 1 (the default) evaluates after every task.
    #[serde(default = "default_every")]
    pub every: usize,
}

fn default_every() -> usize {
    1
}

fn default_condition() -> String {
    "default".into()
}
fn default_true() -> bool {
    true
}
fn default_noise() -> NoiseKind {
    NoiseKind::Full
}

/// A training setup of a condition ([`ExperimentConfig::training_setup`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSetup {
    /// The patches whose LMs learn.
    pub patch_ids: Vec<String>,
    /// The condition's training (the experiment's, with its epochs).
    pub training: TrainingConfig,
}

impl TrainingSetup {
    /// Its name in records (the shard times) of `config`'s run: the patch ids; then
    /// the epochs when they leave rotations out, and the agent and a digest of the
    /// training table when it is a condition's own.
    pub fn key(&self, config: &ExperimentConfig) -> String {
        let mut key = self.patch_ids.join(",");
        if let Some(e) = self.training.epochs {
            key.push_str(&format!("@{e}"));
        }
        let own = TrainingConfig {
            epochs: config.training.epochs,
            ..self.training.clone()
        };
        if own != config.training {
            use sha2::Digest;
            let json = serde_json::to_vec(&own).expect("training tables serialise");
            let digest = sha2::Sha256::digest(&json);
            let hex: String = digest[..4].iter().map(|b| format!("{b:02x}")).collect();
            key.push_str(&format!("+{:?}-{hex}", own.agent).to_lowercase());
        }
        key
    }
}

/// A whole experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Experiment name (defaults to the file stem).
    #[serde(default)]
    pub name: String,
    /// What the experiment reproduces.
    #[serde(default)]
    pub description: String,
    /// Seed of every random choice.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The objects.
    pub objects: ObjectsConfig,
    /// Training.
    pub training: TrainingConfig,
    /// The evaluation conditions.
    pub evaluation: Vec<EvaluationConfig>,
    /// Learning-module parameters (section 4).
    #[serde(default)]
    pub lm: LmConfig,
    /// Motor-system parameters (section 7).
    #[serde(default)]
    pub motor: MotorConfig,
    /// Goal-state-generator parameters (section 6).
    #[serde(default)]
    pub gsg: GsgConfig,
    /// The patches (several patches = several voting LMs; ALGORITHM.md 5, 7.1).
    #[serde(default)]
    pub patches: PatchesConfig,
    /// Voting between the LMs (ALGORITHM.md 5).
    #[serde(default)]
    pub voting: learning_module::voting::VotingConfig,
    /// Evidence traces are kept for this many episodes per condition.
    #[serde(default = "default_traced")]
    pub traced_episodes: usize,
    /// The environment backend. Left out of records at its default, so that results
    /// folders and model keys of MuJoCo runs are as they were.
    #[serde(default, skip_serializing_if = "EnvironmentConfig::is_default")]
    pub environment: EnvironmentConfig,
    /// Floating-point operation counting (ALGORITHM.md 8.10). Left out of records when
    /// off (the default), so that results folders are as they were.
    #[serde(default, skip_serializing_if = "FlopsConfig::is_default")]
    pub flops: FlopsConfig,
}

/// `[flops]`: whether the run counts floating-point operations (ALGORITHM.md 8.10).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlopsConfig {
    /// Count every module's arithmetic: each evaluation episode's counts go into its
    /// result (`flops`), the training's into `OUT/NAME.training-flops.json`. Off by
    /// default; off, nothing is counted.
    #[serde(default)]
    pub count: bool,
}

impl FlopsConfig {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// `[environment]`: which backend renders the scenes.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentConfig {
    /// `mujoco` (default) or `raycast`.
    #[serde(default)]
    pub backend: BackendKind,
    /// The backend the models are trained on, when it is not `backend`: models trained
    /// on one backend's images and evaluated on the other's (sim-to-sim transfer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_backend: Option<BackendKind>,
}

impl EnvironmentConfig {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The backend that renders the training episodes.
    pub fn training(&self) -> BackendKind {
        self.train_backend.unwrap_or(self.backend)
    }
}

/// An environment backend.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// MuJoCo 2.2 rendering through EGL (`env-mujoco`).
    #[default]
    Mujoco,
    /// Pure-Rust ray casting (`env-raycast`).
    Raycast,
}

impl BackendKind {
    /// Every backend, by config name.
    pub const ALL: [(&'static str, BackendKind); 2] = [
        ("mujoco", BackendKind::Mujoco),
        ("raycast", BackendKind::Raycast),
    ];

    /// The config name.
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Mujoco => "mujoco",
            BackendKind::Raycast => "raycast",
        }
    }

    /// The backend of config name `name`, or an error naming the allowed ones.
    pub fn parse(name: &str) -> Result<Self, String> {
        (Self::ALL.iter().find(|(n, _)| *n == name).map(|(_, b)| *b))
            .ok_or_else(|| format!("unknown backend '{name}': expected mujoco or raycast"))
    }
}

fn default_seed() -> u64 {
    42
}
fn default_traced() -> usize {
    3
}

/// Experiment and condition names become file names under `--out` (episodes,
/// summaries, plots), so they are kept to a safe set: letters, digits, `_`, `-` and `.`,
/// 1 to 100 of them, not starting with `.` (no `..`, no path separators).
pub fn check_name(name: &str) -> Result<(), String> {
    let safe = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if name.is_empty() || name.len() > 100 || name.starts_with('.') || !name.chars().all(safe) {
        return Err(format!(
            "'{name}' is not a usable name: expected 1 to 100 letters, digits, '_', '-' or '.', \
             not starting with '.'"
        ));
    }
    Ok(())
}

/// The candidate nearest to `name` by edit distance (ties to the first), for "did you
/// mean" hints; `None` when nothing is within half of `name`'s length.
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let distance = |a: &str, b: &str| {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut diagonal = row[0];
            row[0] = i + 1;
            for (j, cb) in b.iter().enumerate() {
                let next = (diagonal + usize::from(ca != *cb))
                    .min(row[j] + 1)
                    .min(row[j + 1] + 1);
                diagonal = row[j + 1];
                row[j + 1] = next;
            }
        }
        row[b.len()]
    };
    candidates
        .into_iter()
        .map(|c| (distance(name, c), c))
        .filter(|(d, _)| *d <= name.chars().count().div_ceil(2))
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

/// The most rotations a `random_N` list may ask for.
pub const MAX_RANDOM_ROTATIONS: usize = 100_000;

/// Resolves a rotation-list name.
pub fn resolve_rotations(
    name: &str,
    custom: &[[f64; 3]],
    seed: u64,
) -> Result<Vec<[f64; 3]>, String> {
    match name {
        "training_14" => Ok(TRAINING_ROTATIONS_EULER_XYZ_DEG.to_vec()),
        "training_first_3" => Ok(TRAINING_ROTATIONS_EULER_XYZ_DEG[..3].to_vec()),
        "training_32" => Ok(TRAINING_ROTATIONS_32_EULER_XYZ_DEG.to_vec()),
        "evaluation_5" => Ok(EVALUATION_ROTATIONS_5_EULER_XYZ_DEG.to_vec()),
        "custom" if !custom.is_empty() => Ok(custom.to_vec()),
        "custom" => Err("`custom` needs a non-empty rotations_euler_xyz_deg".into()),
        other => {
            let count = other
                .strip_prefix("random_")
                .and_then(|n| n.parse::<usize>().ok())
                .filter(|n| *n > 0)
                .ok_or_else(|| {
                    format!("unknown rotation list '{other}': expected training_14, training_first_3, training_32, evaluation_5, random_N or custom")
                })?;
            if count > MAX_RANDOM_ROTATIONS {
                return Err(format!(
                    "'{other}' asks for {count} rotations: expected random_N with N at most {MAX_RANDOM_ROTATIONS}"
                ));
            }
            Ok(crate::seeds::random_rotations(seed, count))
        }
    }
}

/// The byte offset of `key` under `[table]` (or `[[table]]` number `index`) in `text`.
impl ExperimentConfig {
    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut config = Self::parse(&text, path)?;
        if config.name.is_empty() {
            config.name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            check_name(&config.name).map_err(|message| ConfigError::Invalid {
                path: path.to_owned(),
                line: 0,
                key: "name".into(),
                message: format!("{message} (the default name is the file's stem; set `name`)"),
            })?;
        }
        Ok(config)
    }

    /// Parses and validates TOML `text`; `path` is only used in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let deserializer = toml::Deserializer::new(text);
        let config: Self = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            let line = inner
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                .unwrap_or(0);
            ConfigError::Parse {
                path: path.to_owned(),
                line,
                key,
                message: inner.message().to_owned(),
            }
        })?;
        config.validate(text, path)?;
        for (line, old, new) in renamed_keys(text) {
            tracing::warn!(
                "{}:{line}: `{old}` is an old name, read as `{new}`; please rename it",
                path.display()
            );
        }
        Ok(config)
    }

    /// The patch ids training learns from: one per LM with several patches and
    /// `patches.per_lm_models`, else the single central patch.
    pub fn training_patch_ids(&self) -> Vec<String> {
        if self.patches.count > 1 && self.patches.per_lm_models {
            self.patches.ids()
        } else {
            vec![PATCH.to_owned()]
        }
    }

    /// The config as condition `index` runs it: its `patches` override applied.
    pub fn for_condition(&self, index: usize) -> Self {
        let mut config = self.clone();
        if let Some(count) = self.evaluation[index].patches {
            config.patches.count = count;
        }
        if let Some(training) = &self.evaluation[index].training {
            config.training = training.clone();
        }
        if let Some(epochs) = self.evaluation[index].checkpoint {
            config.training.epochs = Some(epochs);
        }
        config.training.epochs = config.training_epochs_below_all();
        config
    }

    /// The training rotations, in epoch order: the first `epochs` of the list.
    pub fn training_rotations(&self) -> Result<Vec<[f64; 3]>, String> {
        let training = &self.training;
        let mut rotations = resolve_rotations(
            &training.rotations,
            &training.rotations_euler_xyz_deg,
            self.seed,
        )?;
        if let Some(epochs) = training.epochs {
            rotations.truncate(epochs);
        }
        Ok(rotations)
    }

    /// `[training] epochs` when it leaves rotations out; `None` when it asks for all of
    /// them (so that such a training shares the full training's key and files).
    pub(crate) fn training_epochs_below_all(&self) -> Option<usize> {
        let epochs = self.training.epochs?;
        let all = resolve_rotations(
            &self.training.rotations,
            &self.training.rotations_euler_xyz_deg,
            self.seed,
        )
        .map_or(usize::MAX, |r| r.len());
        (epochs < all).then_some(epochs)
    }

    /// What tells the training setups of conditions apart: the LMs' patches and the
    /// epoch count. Conditions with equal setups share one training.
    pub fn training_setup(&self) -> TrainingSetup {
        TrainingSetup {
            patch_ids: self.training_patch_ids(),
            training: self.training.clone(),
        }
    }

    /// The object names this experiment uses, given the source's available objects.
    pub fn object_names(&self, available: &[String]) -> Vec<String> {
        match self.objects.list.as_str() {
            "custom" => self.objects.names.clone(),
            list => named_object_list(list).unwrap_or_else(|| available.to_vec()),
        }
    }

    /// The objects condition `index` is evaluated on, of the experiment's `objects`:
    /// all of them, or those of the condition's `objects` list, in that list's order.
    pub fn condition_objects(&self, index: usize, objects: &[String]) -> Vec<String> {
        match self.evaluation[index]
            .objects
            .as_deref()
            .and_then(named_object_list)
        {
            Some(list) => list.into_iter().filter(|o| objects.contains(o)).collect(),
            None => objects.to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
[objects]
source = "builtin"
[training]
agent = "distant"
[[evaluation]]
agent = "distant"
rotations = "evaluation_5"
"#;

    fn parse(text: &str) -> Result<ExperimentConfig, ConfigError> {
        ExperimentConfig::parse(text, Path::new("configs/t.toml"))
    }

    #[test]
    fn a_minimal_config_gets_the_specification_defaults() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.seed, 42);
        assert_eq!(c.training.num_exploratory_steps, 500);
        assert_eq!(c.evaluation[0].terminal.max_eval_steps, 500);
        assert_eq!(c.evaluation[0].noise, NoiseKind::Full);
        assert!(c.evaluation[0].hypothesis_testing);
    }

    #[test]
    fn an_unknown_key_names_file_line_and_key() {
        let text = MINIMAL.replace(
            "rotations = \"evaluation_5\"",
            "rotations = \"evaluation_5\"\nnoize = \"full\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.starts_with("configs/t.toml:10:"), "{err}");
        assert!(err.contains("noize"), "{err}");
    }

    #[test]
    fn a_wrong_type_names_the_key() {
        let text = MINIMAL.replace(
            "[[evaluation]]",
            "[lm]\nmax_nneighbors = \"ten\"\n[[evaluation]]",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("lm.max_nneighbors"), "{err}");
        assert!(err.contains(":8:"), "{err}");
    }

    /// Issue 22 items 4 and 6: names that would leave `--out`, angles that are not
    /// numbers, an object listed twice and a rotation count that cannot be allocated
    /// are config errors naming the line and key.
    #[test]
    fn unsafe_names_nan_angles_duplicate_objects_and_huge_lists_are_errors() {
        for name in ["../../x", "a/b", ".hidden", "a b", "x\\y"] {
            let text = MINIMAL.replace("name = \"t\"", &format!("name = {name:?}"));
            let err = parse(&text).unwrap_err().to_string();
            assert!(
                err.contains("configs/t.toml:2: key 'name'") && err.contains("not a usable name"),
                "{name}: {err}"
            );
        }
        let text = MINIMAL.replace(
            "rotations = \"evaluation_5\"",
            "rotations = \"evaluation_5\"\nname = \"../up\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains(":10: key 'evaluation.name'"), "{err}");
        for angle in ["nan", "inf", "-inf"] {
            let text = MINIMAL.replace(
                "rotations = \"evaluation_5\"",
                &format!("rotations = \"custom\"\nrotations_euler_xyz_deg = [[0.0, {angle}, 0.0]]"),
            );
            let err = parse(&text).unwrap_err().to_string();
            assert!(
                err.contains(":10: key 'evaluation.rotations_euler_xyz_deg'"),
                "{angle}: {err}"
            );
        }
        let text = MINIMAL.replace(
            "source = \"builtin\"",
            "source = \"builtin\"\nlist = \"custom\"\nnames = [\"mug\", \"cube\", \"mug\"]",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(":6: key 'objects.names'") && err.contains("'mug' is listed twice"),
            "{err}"
        );
        let text = MINIMAL.replace(
            "rotations = \"evaluation_5\"",
            "rotations = \"random_18446744073709551615\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains("key 'evaluation.rotations'") && err.contains("at most 100000"),
            "{err}"
        );
        // An unknown built-in object, with the nearest name.
        let text = MINIMAL.replace(
            "source = \"builtin\"",
            "source = \"builtin\"\nlist = \"custom\"\nnames = [\"mug\", \"bananna\"]",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(":6: key 'objects.names'") && err.contains("did you mean 'banana'?"),
            "{err}"
        );
        assert_eq!(
            closest("tomato_soup", ["mug", "tomato_soup_can"]),
            Some("tomato_soup_can")
        );
        assert_eq!(closest("xyz", ["mug", "banana"]), None);
        // The default name is the file's stem, checked too.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("my config.toml");
        std::fs::write(&path, MINIMAL.replace("name = \"t\"\n", "")).unwrap();
        let err = ExperimentConfig::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("key 'name'") && err.contains("file's stem"),
            "{err}"
        );
    }

    /// Issue 22 item 5: a condition's `min_eval_steps` above its `max_eval_steps` is an
    /// error at load (it was found only by the first evaluation episode, after
    /// training), and the modules' own key errors name the line and the key once.
    #[test]
    fn cross_field_and_module_errors_name_line_and_key_at_load() {
        let text = MINIMAL.replace(
            "rotations = \"evaluation_5\"",
            "rotations = \"evaluation_5\"\nterminal = { min_eval_steps = 50, max_eval_steps = 40, max_total_steps = 100 }",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(":10: key 'evaluation.terminal.max_eval_steps'"),
            "{err}"
        );
        let text = format!("{MINIMAL}[lm]\nmax_match_distance = nan\n");
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains(":11: key 'lm.max_match_distance'"), "{err}");
        let text = format!(
            "{MINIMAL}[lm]\nfeature_weights = {{ hsv = [1.0, -1.0, 0.5], pose_vectors = [1.0, 1.0, 1.0], principal_curvatures_log = [1.0, 1.0] }}\n"
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(":11: key 'lm.feature_weights.hsv[1]'"),
            "{err}"
        );
        let text = format!(
            "{MINIMAL}[lm]\nupdater = \"burst_sampling\"\nevidence_threshold_config = \"all\"\n[lm.burst]\nwindow_size = 1\n"
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains(":14: key 'lm.burst.window_size'"), "{err}");
    }

    #[test]
    fn an_out_of_range_value_names_the_line() {
        let text = MINIMAL.replace("rotations = \"evaluation_5\"", "rotations = \"sideways\"");
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains("configs/t.toml:9: key 'evaluation.rotations'"),
            "{err}"
        );
        let text = MINIMAL.replace(
            "agent = \"distant\"\n[[",
            "agent = \"distant\"\nnum_exploratory_steps = 0\n[[",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(
            err.contains(":7: key 'training.num_exploratory_steps'"),
            "{err}"
        );
    }

    #[test]
    fn several_patches_need_a_distant_agent_and_a_fitting_vote_matrix() {
        // A condition's own patch count is checked against its agent.
        let text = MINIMAL.replace(
            "[[evaluation]]\nagent = \"distant\"",
            "[[evaluation]]\nagent = \"surface\"\npatches = 2",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("key 'evaluation.patches'"), "{err}");
        assert!(err.contains("distant agent"), "{err}");
        // Per-LM training needs the distant agent; shared central models do not.
        let text = MINIMAL
            .replace(
                "[training]\nagent = \"distant\"",
                "[training]\nagent = \"surface\"",
            )
            .replace("[[evaluation]]", "[patches]\ncount = 2\n[[evaluation]]");
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("key 'patches.count'"), "{err}");
        assert!(err.contains("per_lm_models"), "{err}");
        let shared = text.replace("count = 2", "count = 2\nper_lm_models = false");
        assert!(parse(&shared).is_ok());
        // A vote matrix for 2 LMs does not fit a condition with 4.
        let text = MINIMAL.replace(
            "[[evaluation]]\nagent = \"distant\"",
            "[patches]\ncount = 2\n[voting]\nlm_to_lm_vote_matrix = [[1], [0]]\n\
             [[evaluation]]\nagent = \"distant\"\npatches = 4",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("voting"), "{err}");
    }

    #[test]
    fn salience_saccades_need_a_distant_agent_and_valid_parameters() {
        let text = MINIMAL.replace(
            "[[evaluation]]\nagent = \"distant\"",
            "[[evaluation]]\nagent = \"surface\"\ndistant_policy = \"salience_saccades\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("key 'evaluation.distant_policy'"), "{err}");
        let text = MINIMAL.replace(
            "[[evaluation]]\nagent = \"distant\"",
            "[motor.salience]\ntau_s = -1.0\n[[evaluation]]\nagent = \"distant\"\n\
             distant_policy = \"salience_saccades\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("salience.tau_s"), "{err}");
        let text = MINIMAL.replace(
            "[[evaluation]]\nagent = \"distant\"",
            "[[evaluation]]\nagent = \"distant\"\ndistant_policy = \"saccades\"",
        );
        let err = parse(&text).unwrap_err().to_string();
        assert!(err.contains("distant_policy"), "{err}");
        // The default leaves the serialised config (and so the model keys) as before.
        let config = parse(MINIMAL).unwrap();
        let json = serde_json::to_string(&config).unwrap();
        assert!(
            !json.contains("distant_policy") && !json.contains("salience"),
            "{json}"
        );
    }

    #[test]
    fn every_shipped_config_loads() {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"));
        let mut count = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                ExperimentConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                count += 1;
            }
        }
        assert!(count >= 1);
    }

    /// Issue 20: keys renamed to the specification's terms still load under their old
    /// names, reported with line and new name; both names at once are refused.
    #[test]
    fn old_key_names_load_with_a_note_and_both_names_are_refused() {
        let text = "name = \"t\"\n[objects]\nsource = \"builtin\"\n[training]\n\
                    agent = \"distant\"\n[training.learning]\nmax_nodes = 50\n\
                    [[evaluation]]\nagent = \"distant\"\nrotations = \"evaluation_5\"\n\
                    [lm]\nupdater = \"burst_sampling\"\nevidence_threshold_config = \"all\"\n";
        let path = Path::new("configs/t.toml");
        let config = ExperimentConfig::parse(text, path).unwrap();
        assert_eq!(
            config.lm.hypotheses_updater,
            learning_module::HypothesesUpdater::BurstSampling
        );
        assert_eq!(config.training.learning.max_nodes_per_graph, Some(50));
        assert_eq!(
            renamed_keys(text),
            vec![
                (
                    12,
                    "lm.updater".to_owned(),
                    "lm.hypotheses_updater".to_owned()
                ),
                (
                    7,
                    "training.learning.max_nodes".to_owned(),
                    "training.learning.max_nodes_per_graph".to_owned()
                ),
            ]
        );
        let new = text
            .replace("updater =", "hypotheses_updater =")
            .replace("max_nodes =", "max_nodes_per_graph =");
        assert!(renamed_keys(&new).is_empty());
        assert_eq!(ExperimentConfig::parse(&new, path).unwrap(), config);
        let both = text.replace(
            "updater = \"burst_sampling\"",
            "updater = \"burst_sampling\"\nhypotheses_updater = \"default\"",
        );
        let err = ExperimentConfig::parse(&both, path)
            .unwrap_err()
            .to_string();
        assert!(err.contains("duplicate") && err.contains("t.toml"), "{err}");
    }
}
