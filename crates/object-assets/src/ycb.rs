//! The YCB directory: listing objects, Monty names, and resolving an id to a directory.
//!
//! Monty names drop the leading number and the `_` or `-` after it (ALGORITHM.md 8.3):
//! `025_mug` is `mug`, `065-a_cups` is `a_cups`.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::AssetError;

/// One object of a YCB directory.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct YcbEntry {
    /// The directory name, e.g. `"025_mug"`, `"065-a_cups"`.
    pub dir_name: String,
    /// The Monty name, e.g. `"mug"`, `"a_cups"`.
    pub name: String,
}

impl YcbEntry {
    /// The entry for directory `dir_name`.
    pub fn from_dir_name(dir_name: &str) -> Self {
        Self {
            dir_name: dir_name.to_string(),
            name: monty_name(dir_name).to_string(),
        }
    }

    /// The scan mesh, `<ycb_dir>/<dir_name>/google_16k/textured.obj`.
    pub fn mesh_path(&self, ycb_dir: &Path) -> PathBuf {
        mesh_path(ycb_dir, &self.dir_name)
    }
}

fn mesh_path(ycb_dir: &Path, dir_name: &str) -> PathBuf {
    ycb_dir
        .join(dir_name)
        .join("google_16k")
        .join("textured.obj")
}

/// The Monty name of a YCB directory name: without the leading digits and the `_` or `-`
/// after them. A name without that prefix is returned unchanged.
pub fn monty_name(dir_name: &str) -> &str {
    let rest = dir_name.trim_start_matches(|c: char| c.is_ascii_digit());
    match rest.strip_prefix(['_', '-']) {
        Some(name) if rest.len() < dir_name.len() && !name.is_empty() => name,
        _ => dir_name,
    }
}

/// Names of all sub-directories of `ycb_dir`, sorted.
fn sub_directories(ycb_dir: &Path) -> Result<Vec<String>, AssetError> {
    let entries =
        fs::read_dir(ycb_dir).map_err(|e| AssetError::io("read the YCB directory", ycb_dir, e))?;
    let mut names: Vec<String> = entries
        .filter_map(Result::ok)
        .filter(|e| e.path().is_dir())
        .filter_map(|e| e.file_name().into_string().ok())
        .collect();
    names.sort();
    Ok(names)
}

/// The objects of `ycb_dir`: every `<x>` with a `<x>/google_16k/textured.obj`, sorted by
/// directory name. Fails with [`AssetError::NoYcbMeshes`] when there is none.
pub fn ycb_object_names(ycb_dir: &Path) -> Result<Vec<YcbEntry>, AssetError> {
    let entries: Vec<YcbEntry> = sub_directories(ycb_dir)?
        .iter()
        .filter(|d| mesh_path(ycb_dir, d).is_file())
        .map(|d| YcbEntry::from_dir_name(d))
        .collect();
    if entries.is_empty() {
        return Err(AssetError::NoYcbMeshes {
            ycb_dir: ycb_dir.to_path_buf(),
        });
    }
    Ok(entries)
}

/// Resolves `id`, a Monty name (`"mug"`) or a directory name (`"025_mug"`), to its entry.
/// The directory need not contain a mesh; the importer reports a missing one by path.
pub fn resolve_ycb_name(ycb_dir: &Path, id: &str) -> Result<YcbEntry, AssetError> {
    let plain = !id.is_empty() && id != "." && id != ".." && !id.contains(['/', '\\']);
    if plain && ycb_dir.join(id).is_dir() {
        return Ok(YcbEntry::from_dir_name(id));
    }
    let dirs = sub_directories(ycb_dir)?;
    if plain {
        if let Some(dir) = dirs.iter().find(|d| monty_name(d) == id) {
            return Ok(YcbEntry::from_dir_name(dir));
        }
    }
    let known = ycb_object_names(ycb_dir)?;
    Err(AssetError::UnknownObject {
        id: id.to_string(),
        ycb_dir: ycb_dir.to_path_buf(),
        hint: hint(id, &known),
    })
}

/// "known names include: ..." with the five names closest to `id`.
fn hint(id: &str, known: &[YcbEntry]) -> String {
    let mut ranked: Vec<(usize, &str)> = known
        .iter()
        .map(|e| (edit_distance(id, &e.name), e.name.as_str()))
        .collect();
    ranked.sort();
    let closest: Vec<&str> = ranked.iter().take(5).map(|&(_, n)| n).collect();
    format!(
        "the {} objects there include {}",
        known.len(),
        closest.join(", ")
    )
}

/// Levenshtein distance over chars.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let substitute = diagonal + usize::from(ca != cb);
            diagonal = row[j + 1];
            row[j + 1] = substitute.min(row[j] + 1).min(row[j + 1] + 1);
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monty_names() {
        let cases = [
            ("025_mug", "mug"),
            ("065-a_cups", "a_cups"),
            ("073-g_lego_duplo", "g_lego_duplo"),
            ("063-b_marbles", "b_marbles"),
            ("002_master_chef_can", "master_chef_can"),
            ("mug", "mug"),
            ("025", "025"),
            ("025_", "025_"),
            ("_x", "_x"),
        ];
        for (dir, name) in cases {
            assert_eq!(monty_name(dir), name, "{dir}");
        }
    }

    #[test]
    fn edit_distances() {
        assert_eq!(edit_distance("mugg", "mug"), 1);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }
}
