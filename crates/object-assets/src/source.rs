//! Where an experiment's objects come from: the built-in set or a YCB folder, and the
//! object assets made from them (the one place that turns a name into an asset, for
//! every environment backend and for the model-cache keys).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{AssetError, ImportOptions, ObjectAsset};

/// Where objects come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ObjectSource {
    /// The project's own generated object set (no download needed).
    Builtin,
    /// YCB objects in the official `<id>_<name>/google_16k` layout.
    Ycb {
        /// The YCB directory.
        dir: PathBuf,
    },
}

impl ObjectSource {
    /// The names of the objects this source offers.
    pub fn object_names(&self) -> Result<Vec<String>, AssetError> {
        Ok(match self {
            Self::Builtin => crate::builtin_object_names()
                .iter()
                .map(|s| s.to_string())
                .collect(),
            Self::Ycb { dir } => crate::ycb_object_names(dir)?
                .into_iter()
                .map(|e| e.name)
                .collect(),
        })
    }

    /// Object `name`, imported into (or found in) `cache_dir`; its `source_digest`
    /// identifies what it was made from.
    pub fn asset(
        &self,
        name: &str,
        cache_dir: &Path,
        options: &ImportOptions,
    ) -> Result<ObjectAsset, AssetError> {
        match self {
            Self::Builtin => crate::builtin_object(cache_dir, name),
            Self::Ycb { dir } => crate::import_ycb(dir, name, cache_dir, options),
        }
    }
}
