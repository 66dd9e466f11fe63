//! The replay's configs: the header's `config` with the `--set` overrides over our
//! defaults, and the inverse, the header `config` a run writes.

use std::path::Path;

use serde::Serialize;

use learning_module::voting::{VoteDisplacement, VotingConfig};
use learning_module::{ConfigError, LearnerConfig, LmConfig};

use super::ReplayError;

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
pub(super) struct Configs {
    pub(super) learner: LearnerConfig,
    pub(super) lm: LmConfig,
    /// `lm.vote_displacement` as given (`null` when absent); read for several LMs only.
    pub(super) vote_displacement: serde_json::Value,
    /// `terminal.match_count` as given (`null` when absent); read for several LMs only.
    pub(super) match_count: serde_json::Value,
}

/// The learner and LM configs of a replay: header values, then overrides.
pub(super) fn configs(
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
    let invalid = |e: ConfigError| ReplayError::Config {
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
pub(super) fn voting_config(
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
/// [`super::run`] reads): `learning`, `lm` (without `terminal`) and `terminal`.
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
/// `config`: it goes into the header's [`stream::Header::vote_matrix`].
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
