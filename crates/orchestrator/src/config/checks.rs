//! The checks every config passes at load, before any work: each section's values and
//! their cross-field rules, with errors naming the file, line and key; and the note on
//! keys that were renamed to the specification's terms.

use std::path::Path;

use super::*;

/// Keys renamed to the specification's terms, as (table, old name, new name). A config
/// with an old name still loads (with a warning naming the file, line and new name);
/// one with both names is refused as a duplicate key.
pub const RENAMED_KEYS: [(&str, &str, &str); 2] = [
    ("lm", "updater", "hypotheses_updater"),
    ("training.learning", "max_nodes", "max_nodes_per_graph"),
];

/// The old key names in `text` (see [`RENAMED_KEYS`]): (line, old path, new path).
pub fn renamed_keys(text: &str) -> Vec<(usize, String, String)> {
    let Ok(table) = text.parse::<toml::Table>() else {
        return Vec::new();
    };
    RENAMED_KEYS
        .iter()
        .filter(|(path, old, _)| {
            path.split('.')
                .try_fold(&table, |t, key| t.get(key).and_then(toml::Value::as_table))
                .is_some_and(|t| t.contains_key(*old))
        })
        .map(|(path, old, new)| {
            (
                locate(text, path, 0, old),
                format!("{path}.{old}"),
                format!("{path}.{new}"),
            )
        })
        .collect()
}

/// Builds a config error for `key` of `table` (`index`: which `[[table]]`), with its line.
type Invalid<'a> = &'a dyn Fn(&str, usize, &str, String) -> ConfigError;

fn locate(text: &str, table: &str, index: usize, key: &str) -> usize {
    let mut current = String::new();
    let mut seen = 0usize;
    let mut found_table = table.is_empty();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if let Some(header) = t.strip_prefix("[[").and_then(|h| h.strip_suffix("]]")) {
            current = header.trim().to_owned();
            if current == table {
                found_table = seen == index;
                seen += 1;
            } else {
                found_table = false;
            }
            continue;
        }
        if let Some(header) = t.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
            current = header.trim().to_owned();
            found_table = current == table;
            continue;
        }
        let in_scope = found_table || (table.is_empty() && current.is_empty());
        if in_scope && t.split('=').next().map(str::trim) == Some(key) {
            return i + 1;
        }
    }
    0
}

impl ExperimentConfig {
    pub(super) fn validate(&self, text: &str, path: &Path) -> Result<(), ConfigError> {
        // `key` is relative to `table` (a leading "table." is dropped, as the modules'
        // own errors name their keys in full); its line is that of its first segment in
        // the table, or of the second in a `[table.first]` sub-table.
        let invalid = |table: &str, index: usize, key: &str, message: String| {
            let key = key
                .strip_prefix(table)
                .and_then(|k| k.strip_prefix('.'))
                .filter(|_| !table.is_empty())
                .unwrap_or(key);
            let segment = |s: &str| s.split('[').next().unwrap_or(s).to_owned();
            let segments: Vec<String> = key.split('.').map(segment).collect();
            let sub_table = match table {
                "" => segments[0].clone(),
                _ => format!("{table}.{}", segments[0]),
            };
            let line = segments
                .get(1)
                .map(|second| locate(text, &sub_table, 0, second))
                .filter(|line| *line > 0)
                .unwrap_or_else(|| locate(text, table, index, &segments[0]));
            ConfigError::Invalid {
                path: path.to_owned(),
                line,
                key: if table.is_empty() {
                    key.to_owned()
                } else {
                    format!("{table}.{key}")
                },
                message,
            }
        };
        self.check_objects(&invalid)?;
        self.check_rotations_are_finite(&invalid)?;
        self.check_object_list(&invalid)?;
        self.check_training(&invalid)?;
        self.check_conditions(&invalid)?;
        self.check_patches(&invalid)?;
        self.check_modules(&invalid)
    }

    /// The experiment name and the object names: safe, unique, and known built-ins.
    fn check_objects(&self, invalid: Invalid) -> Result<(), ConfigError> {
        if !self.name.is_empty() {
            check_name(&self.name).map_err(|m| invalid("", 0, "name", m))?;
        }
        if let Some(dup) = self
            .objects
            .names
            .iter()
            .enumerate()
            .find_map(|(i, n)| self.objects.names[..i].contains(n).then_some(n))
        {
            return Err(invalid(
                "objects",
                0,
                "names",
                format!("object '{dup}' is listed twice"),
            ));
        }
        if self.objects.source == ObjectSourceKind::Builtin && self.objects.list == "custom" {
            let known = object_assets::builtin_object_names();
            if let Some(unknown) = self
                .objects
                .names
                .iter()
                .find(|n| !known.contains(&n.as_str()))
            {
                let hint = closest(unknown, known.iter().copied())
                    .map(|c| format!(" (did you mean '{c}'?)"))
                    .unwrap_or_default();
                return Err(invalid(
                    "objects",
                    0,
                    "names",
                    format!(
                        "there is no built-in object '{unknown}'{hint}; the built-in objects are {}",
                        known.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Every rotation angle is a finite number; condition names are safe.
    fn check_rotations_are_finite(&self, invalid: Invalid) -> Result<(), ConfigError> {
        let finite = |rotations: &[[f64; 3]]| {
            rotations.iter().enumerate().find_map(|(i, r)| {
                (!r.iter().all(|a| a.is_finite())).then(|| {
                    format!(
                        "rotation {i} ({r:?}) has an angle that is not a finite number of degrees"
                    )
                })
            })
        };
        if let Some(m) = finite(&self.training.rotations_euler_xyz_deg) {
            return Err(invalid("training", 0, "rotations_euler_xyz_deg", m));
        }
        for (i, eval) in self.evaluation.iter().enumerate() {
            if let Some(m) = finite(&eval.rotations_euler_xyz_deg) {
                return Err(invalid("evaluation", i, "rotations_euler_xyz_deg", m));
            }
            check_name(&eval.name).map_err(|m| invalid("evaluation", i, "name", m))?;
        }
        Ok(())
    }

    /// The object list is known and fits the object source.
    fn check_object_list(&self, invalid: Invalid) -> Result<(), ConfigError> {
        match self.objects.list.as_str() {
            "all" | "distinct_10" | "similar_10" | "ycb_77" => {}
            "custom" if !self.objects.names.is_empty() => {}
            "custom" => return Err(invalid("objects", 0, "names", "`custom` needs a non-empty names list".into())),
            other => {
                return Err(invalid(
                    "objects",
                    0,
                    "list",
                    format!("unknown list '{other}': expected all, distinct_10, similar_10, ycb_77 or custom"),
                ))
            }
        }
        if self.objects.source == ObjectSourceKind::Builtin
            && matches!(
                self.objects.list.as_str(),
                "distinct_10" | "similar_10" | "ycb_77"
            )
        {
            return Err(invalid(
                "objects",
                0,
                "list",
                format!(
                    "'{}' names YCB objects; use source = \"ycb\"",
                    self.objects.list
                ),
            ));
        }
        Ok(())
    }

    /// `[training]` and each condition's own `training` table, and every condition's
    /// `checkpoint` one of its training's checkpoints.
    fn check_training(&self, invalid: Invalid) -> Result<(), ConfigError> {
        self.check_training_table(&self.training, ("training", 0, ""), invalid)?;
        for (i, eval) in self.evaluation.iter().enumerate() {
            if let Some(own) = &eval.training {
                self.check_training_table(own, ("evaluation", i, "training."), invalid)?;
            }
            let training = eval.training.as_ref().unwrap_or(&self.training);
            let Some(e) = eval.checkpoint else { continue };
            let n = resolve_rotations(
                &training.rotations,
                &training.rotations_euler_xyz_deg,
                self.seed,
            )
            .map_or(0, |r| r.len());
            let c = &training.checkpoints;
            if e != n && !c.contains(&e) {
                let m = format!(
                    "no checkpoint after {e} epochs: expected {n} (all rotations) or one of the training's checkpoints {c:?}"
                );
                return Err(invalid("evaluation", i, "checkpoint", m));
            }
        }
        Ok(())
    }

    /// One training table, at `(table, index, key prefix)` for the errors.
    fn check_training_table(
        &self,
        training: &TrainingConfig,
        (table, index, prefix): (&str, usize, &str),
        invalid: Invalid,
    ) -> Result<(), ConfigError> {
        let key = |k: &str| format!("{prefix}{k}");
        let rotations = resolve_rotations(
            &training.rotations,
            &training.rotations_euler_xyz_deg,
            self.seed,
        )
        .map_err(|m| invalid(table, index, &key("rotations"), m))?;
        let n = rotations.len();
        for (name, value) in [
            ("num_exploratory_steps", training.num_exploratory_steps),
            ("max_total_steps", training.max_total_steps),
        ] {
            if value == 0 {
                return Err(invalid(
                    table,
                    index,
                    &key(name),
                    "expected at least 1".into(),
                ));
            }
        }
        if let Some(e) = training.epochs.filter(|&e| !(1..=n).contains(&e)) {
            let m = format!("{e} epochs of {n} rotations: expected 1 to {n}");
            return Err(invalid(table, index, &key("epochs"), m));
        }
        let c = &training.checkpoints;
        if !c.is_empty() && training.epochs.is_some() {
            let m = "checkpoints are written by a training of every rotation: leave out `epochs`";
            return Err(invalid(table, index, &key("checkpoints"), m.into()));
        }
        if c.iter().any(|&e| !(1..n).contains(&e)) || c.windows(2).any(|w| w[0] >= w[1]) {
            let m = format!(
                "{c:?}: expected ascending epoch counts from 1 to {} (the {n} rotations' full training is always written)",
                n.saturating_sub(1)
            );
            return Err(invalid(table, index, &key("checkpoints"), m));
        }
        let learning_table = format!("{table}.{prefix}learning");
        training
            .learning
            .validate()
            .map_err(|e| invalid(&learning_table, index, &e.key, e.to_string()))?;
        Ok(())
    }

    /// A condition's `objects` (a named subset of the experiment's) and `continual`
    /// (one LM, all epochs, no checkpoints).
    fn check_subsets(
        &self,
        i: usize,
        eval: &EvaluationConfig,
        invalid: Invalid,
    ) -> Result<(), ConfigError> {
        if let Some(list) = &eval.objects {
            let named = named_object_list(list).ok_or_else(|| {
                let m =
                    format!("unknown list '{list}': expected distinct_10, similar_10 or ycb_77");
                invalid("evaluation", i, "objects", m)
            })?;
            if !matches!(
                self.objects.list.as_str(),
                "custom" | "distinct_10" | "similar_10" | "ycb_77"
            ) {
                let m = format!(
                    "a condition's objects are a subset of the experiment's: name those explicitly ([objects] list = \"ycb_77\" or \"custom\"; it is \"{}\")",
                    self.objects.list
                );
                return Err(invalid("evaluation", i, "objects", m));
            }
            let trained = self.object_names(&[]);
            if let Some(o) = named.iter().find(|o| !trained.contains(o)) {
                let m = format!(
                    "'{o}' of '{list}' is not among the experiment's objects ([objects] list = \"{}\"; a condition's objects must be named there)",
                    self.objects.list
                );
                return Err(invalid("evaluation", i, "objects", m));
            }
        }
        if let Some(continual) = eval.continual {
            if continual.every == 0 {
                let m = "expected at least 1 (evaluate after every `every`-th task)";
                return Err(invalid("evaluation", i, "continual.every", m.into()));
            }
            let training = eval.training.as_ref().unwrap_or(&self.training);
            if !training.checkpoints.is_empty() {
                let m = "a continual condition's training writes no checkpoints: leave out `checkpoints` of its training (or give the condition a `training` table of its own)";
                return Err(invalid("evaluation", i, "continual", m.into()));
            }
            if eval.checkpoint.is_some()
                || self.patches.count > 1
                || eval.patches.is_some_and(|p| p > 1)
            {
                let m = "continual learning is implemented for one LM trained on all epochs: leave out `checkpoint` and `patches`";
                return Err(invalid("evaluation", i, "continual", m.into()));
            }
        }
        Ok(())
    }

    /// At least one condition; each one's rotations, step limits, policy and name.
    fn check_conditions(&self, invalid: Invalid) -> Result<(), ConfigError> {
        if self.evaluation.is_empty() {
            return Err(invalid(
                "",
                0,
                "evaluation",
                "at least one [[evaluation]] table is needed".into(),
            ));
        }
        for (i, eval) in self.evaluation.iter().enumerate() {
            resolve_rotations(&eval.rotations, &eval.rotations_euler_xyz_deg, self.seed)
                .map_err(|m| invalid("evaluation", i, "rotations", m))?;
            self.check_subsets(i, eval, invalid)?;
            if eval.terminal.max_eval_steps == 0 || eval.terminal.max_total_steps == 0 {
                return Err(invalid(
                    "evaluation",
                    i,
                    "terminal",
                    "step limits must be at least 1".into(),
                ));
            }
            if eval.distant_policy != DistantPolicy::RandomWalk && eval.agent != AgentKind::Distant
            {
                return Err(invalid(
                    "evaluation",
                    i,
                    "distant_policy",
                    "salience saccades need the distant agent".into(),
                ));
            }
            if self
                .evaluation
                .iter()
                .filter(|e| e.name == eval.name)
                .count()
                > 1
            {
                return Err(invalid(
                    "evaluation",
                    i,
                    "name",
                    format!("condition name '{}' is used twice", eval.name),
                ));
            }
        }
        Ok(())
    }

    /// The patch layout and voting config, for the experiment and every condition's patch
    /// count.
    fn check_patches(&self, invalid: Invalid) -> Result<(), ConfigError> {
        self.patches
            .offsets_m()
            .map_err(|m| invalid("patches", 0, "count", m))?;
        self.voting
            .validate_for(self.patches.count)
            .map_err(|e| invalid("voting", 0, &e.key, e.to_string()))?;
        // Every condition with its own patch count: a valid layout, the distant agent
        // (evaluation, and training when every LM learns from its own patch), and a
        // voting config that fits its number of LMs.
        for (i, eval) in self.evaluation.iter().enumerate() {
            let count = eval.patches.unwrap_or(self.patches.count);
            let (section, index, key) = match eval.patches {
                Some(_) => ("evaluation", i, "patches"),
                None => ("patches", 0, "count"),
            };
            let patches = PatchesConfig {
                count,
                ..self.patches.clone()
            };
            patches
                .offsets_m()
                .map_err(|m| invalid(section, index, key, m))?;
            if count > 1 && eval.agent != AgentKind::Distant {
                return Err(invalid(
                    section,
                    index,
                    key,
                    "several patches need the distant agent".into(),
                ));
            }
            if count > 1 && self.patches.per_lm_models && self.training.agent != AgentKind::Distant
            {
                return Err(invalid(
                    section,
                    index,
                    key,
                    "training one model per patch needs the distant agent \
                     (or set patches.per_lm_models = false)"
                        .into(),
                ));
            }
            self.voting
                .validate_for(count)
                .map_err(|e| invalid("voting", 0, &e.key, e.to_string()))?;
        }
        Ok(())
    }

    /// The learning-module config (with each condition's step limits) and the motor config.
    fn check_modules(&self, invalid: Invalid) -> Result<(), ConfigError> {
        self.lm
            .validate()
            .map_err(|e| invalid("lm", 0, &e.key, e.to_string()))?;
        // Each condition's step limits go into its LMs' config at evaluation time;
        // checked here, before any training.
        for (i, eval) in self.evaluation.iter().enumerate() {
            let lm = LmConfig {
                terminal: eval.terminal.clone(),
                ..self.lm.clone()
            };
            lm.validate().map_err(|e| {
                let key = e.key.strip_prefix("lm.").unwrap_or(&e.key).to_owned();
                invalid("evaluation", i, &key, e.to_string())
            })?;
        }
        self.motor.validate().map_err(|e| {
            let key = match &e {
                motor_system::MotorError::Config { key, .. } => *key,
                motor_system::MotorError::Positioning(_) | motor_system::MotorError::LookAt(_) => {
                    ""
                }
            };
            invalid("motor", 0, key, e.to_string())
        })?;
        Ok(())
    }
}
