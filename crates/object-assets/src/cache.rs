//! Cache plumbing: atomic file writes and source-file stamps.
//!
//! Every file in the cache is written to a uniquely named temporary file in its final
//! folder and then renamed over the target. A run killed mid-write leaves at most a stray
//! temporary file, never half a target; two processes writing the same target each rename
//! a complete file, and since the content is a pure function of the sources, either wins.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use serde::{Deserialize, Serialize};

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

/// Size and modification time of a file: enough to notice that a source changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct FileStamp {
    /// Size in bytes.
    pub size: u64,
    /// Modification time, whole seconds since the Unix epoch.
    pub modified_s: u64,
    /// Modification time, nanoseconds within the second.
    pub modified_ns: u32,
}

impl FileStamp {
    /// The stamp of `path`, or `None` when it does not exist or is not a file.
    pub fn of(path: &Path) -> Option<Self> {
        let meta = fs::metadata(path).ok().filter(fs::Metadata::is_file)?;
        let since_epoch = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .unwrap_or_default();
        Some(Self {
            size: meta.len(),
            modified_s: since_epoch.as_secs(),
            modified_ns: since_epoch.subsec_nanos(),
        })
    }
}

/// A source file as recorded in a manifest: its path and stamp (`None`: it did not exist).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SourceFile {
    /// Absolute path.
    pub path: PathBuf,
    /// The stamp when the import read it.
    pub stamp: Option<FileStamp>,
}

impl SourceFile {
    /// Records `path` as it is now.
    pub fn now(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
            stamp: FileStamp::of(path),
        }
    }

    /// Whether the file is still as recorded.
    pub fn unchanged(&self) -> bool {
        FileStamp::of(&self.path) == self.stamp
    }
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
        FileStamp::of(&dir.join(&self.file)).is_some_and(|s| s.size == self.size)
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
    fn stamps_notice_changes_and_absence() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f");
        let absent = SourceFile::now(&path);
        assert!(absent.stamp.is_none() && absent.unchanged());
        fs::write(&path, b"abc").unwrap();
        assert!(!absent.unchanged(), "a file appearing is a change");
        let present = SourceFile::now(&path);
        assert!(present.unchanged());
        fs::write(&path, b"abcd").unwrap();
        assert!(!present.unchanged(), "a size change is a change");
    }
}
