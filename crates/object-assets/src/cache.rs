//! Cache plumbing: atomic file writes and source-file contents.
//!
//! Every file in the cache is written to a uniquely named temporary file in its final
//! folder and then renamed over the target. A run killed mid-write leaves at most a stray
//! temporary file, never half a target; two processes writing the same target each rename
//! a complete file, and since the content is a pure function of the sources, either wins.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xxhash_rust::xxh3::xxh3_128;

use crate::AssetError;

/// Writes `bytes` to `path` atomically (temporary file in the same folder, then rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AssetError> {
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    fs::create_dir_all(dir).map_err(|e| AssetError::io("create directory", dir, e))?;
    safe_write::write_atomic(path, bytes).map_err(|e| AssetError::io("write", path, e))
}

/// Creates `dir` (and its parents) if needed.
pub(crate) fn create_dir(dir: &Path) -> Result<(), AssetError> {
    fs::create_dir_all(dir).map_err(|e| AssetError::io("create directory", dir, e))
}

/// Makes `path` absolute without touching the file system beyond the current directory.
pub(crate) fn absolute(path: &Path) -> Result<PathBuf, AssetError> {
    std::path::absolute(path).map_err(|e| AssetError::io("make absolute", path, e))
}

/// What a source file holds: its size and a fast 128-bit hash of its bytes (XXH3), so a
/// changed, missing or different file is noticed whatever its path or modification time.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Content {
    /// Size in bytes.
    pub size: u64,
    /// XXH3-128 of the bytes, 32 hex digits.
    pub xxh3_128: String,
}

impl Content {
    /// The content of `path`, or `None` when it does not exist, is not a file or cannot
    /// be read (an import then reads it again and reports why).
    pub fn of(path: &Path) -> Option<Self> {
        if !fs::metadata(path).ok()?.is_file() {
            return None;
        }
        let bytes = fs::read(path).ok()?;
        Some(Self::of_bytes(&bytes))
    }

    /// The content of `bytes`.
    pub fn of_bytes(bytes: &[u8]) -> Self {
        Self {
            size: bytes.len() as u64,
            xxh3_128: format!("{:032x}", xxh3_128(bytes)),
        }
    }
}

/// A source file as recorded in a manifest: where it is, relative to the source folder
/// when it lies under it (so a copy of the folder elsewhere is the same source), and its
/// content (`None`: it did not exist, which is recorded too: a file appearing is a change).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SourceFile {
    /// Path relative to the source folder, or absolute when outside it.
    pub path: PathBuf,
    /// What it held when the import read it.
    pub content: Option<Content>,
}

impl SourceFile {
    /// Records `path` (absolute) as it is now, relative to `root` when under it.
    pub fn now(root: &Path, path: &Path) -> Self {
        Self {
            path: path.strip_prefix(root).unwrap_or(path).to_path_buf(),
            content: Content::of(path),
        }
    }

    /// Whether the file at the recorded path under `root` holds what was recorded.
    pub fn unchanged(&self, root: &Path) -> bool {
        Content::of(&root.join(&self.path)) == self.content
    }
}

/// The size of the file at `path`, or `None` when it does not exist or is not a file.
pub(crate) fn file_size(path: &Path) -> Option<u64> {
    fs::metadata(path)
        .ok()
        .filter(fs::Metadata::is_file)
        .map(|m| m.len())
}

/// A digest of `parts`, 32 hex digits (XXH3-128 over each part's length and bytes).
pub(crate) fn digest<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut bytes = Vec::new();
    for part in parts {
        bytes.extend_from_slice(&(part.len() as u64).to_le_bytes());
        bytes.extend_from_slice(part);
    }
    format!("{:032x}", xxh3_128(&bytes))
}

/// An output file as recorded in a manifest: its name in the object's cache folder and size.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct OutputFile {
    /// File name inside the object's cache folder.
    pub file: String,
    /// Size in bytes when written.
    pub size: u64,
}

impl OutputFile {
    /// Whether `dir/file` exists with the recorded size.
    pub fn present_in(&self, dir: &Path) -> bool {
        file_size(&dir.join(&self.file)) == Some(self.size)
    }
}

/// Reads and decodes a JSON manifest; `None` if it is absent or unreadable (a cache miss).
pub(crate) fn read_manifest<T: for<'de> Deserialize<'de>>(path: &Path) -> Option<T> {
    let bytes = fs::read(path).ok()?;
    match serde_json::from_slice(&bytes) {
        Ok(manifest) => Some(manifest),
        Err(e) => {
            tracing::debug!("ignoring unreadable manifest {}: {e}", path.display());
            None
        }
    }
}

/// Encodes `manifest` as pretty JSON and writes it atomically.
pub(crate) fn write_manifest<T: Serialize>(path: &Path, manifest: &T) -> Result<(), AssetError> {
    let mut bytes =
        serde_json::to_vec_pretty(manifest).map_err(|source| AssetError::ManifestEncode {
            path: path.to_path_buf(),
            source,
        })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_and_leaves_no_temporary_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub").join("a.txt");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"second");
        let entries: Vec<_> = fs::read_dir(path.parent().unwrap()).unwrap().collect();
        assert_eq!(entries.len(), 1, "only the target remains");
    }

    #[test]
    fn sources_are_compared_by_content_under_the_current_root() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        let path = a.path().join("f");
        let absent = SourceFile::now(a.path(), &path);
        assert_eq!(absent.path, Path::new("f"), "recorded relative to its root");
        assert!(absent.content.is_none() && absent.unchanged(a.path()));
        fs::write(&path, b"abc").unwrap();
        assert!(!absent.unchanged(a.path()), "a file appearing is a change");
        let present = SourceFile::now(a.path(), &path);
        assert!(present.unchanged(a.path()));
        assert!(!present.unchanged(b.path()), "missing under another root");
        fs::write(b.path().join("f"), b"abc").unwrap();
        assert!(
            present.unchanged(b.path()),
            "a copy elsewhere is the same source"
        );
        fs::write(b.path().join("f"), b"abd").unwrap();
        assert!(
            !present.unchanged(b.path()),
            "same size, other bytes: a change"
        );
    }
}
