//! Atomic writes for every file that matters (models, checkpoints, results, reports,
//! streams, converted assets): the bytes go to a temporary file with a unique name in
//! the target's folder (`.NAME.XXXXXX.tmp`, so two writers never share one), are synced,
//! and the temporary file is renamed over the target. The target must be absent or a
//! regular file: a directory, a device, a FIFO or a symbolic link is never replaced.
//! A failed write leaves the target as it was and no temporary file.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Checks, before any work, that `path` can be written atomically: its folder exists and
/// is a folder, and `path` is absent or a regular file. The error says which and why.
pub fn check_target(path: &Path) -> io::Result<()> {
    let invalid = |message: String| io::Error::new(io::ErrorKind::InvalidInput, message);
    if path.file_name().is_none() {
        return Err(invalid(format!("{} names no file", path.display())));
    }
    let dir = folder(path);
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => return Err(invalid(format!("{} is not a folder", dir.display()))),
        Err(e) => {
            return Err(io::Error::new(
                e.kind(),
                format!("the folder {} cannot be used: {e}", dir.display()),
            ))
        }
    }
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_file() => Ok(()),
        Ok(m) => Err(invalid(format!(
            "{} exists and is not a regular file ({}); it is never replaced",
            path.display(),
            kind(&m.file_type())
        ))),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

/// Writes `bytes` to `path` atomically (see the crate docs). The file gets the usual
/// permissions of a new file (rw-r--r-- less the umask), not a temporary file's.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |file| file.write_all(bytes))
}

/// [`write_atomic`] with the content written by `write` (e.g. a streaming writer); an
/// error from `write` leaves the target untouched.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut File) -> io::Result<()>,
) -> io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    write(file.as_file_mut())?;
    file.commit()
}

/// A file written over time and put in place at the end, atomically: the content goes
/// to a temporary file with a unique name in the target's folder, and [`commit`]
/// renames it over the target (checked, like [`check_target`], at creation and again
/// just before the rename). Dropped without a commit, the temporary file is removed and
/// the target is left as it was.
///
/// [`commit`]: AtomicFile::commit
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    tmp: tempfile::NamedTempFile,
}

impl AtomicFile {
    /// Checks `path` and opens a temporary file beside it.
    pub fn create(path: &Path) -> io::Result<Self> {
        check_target(path)?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut builder = tempfile::Builder::new();
        let prefix = format!(".{name}.");
        builder.prefix(&prefix).suffix(".tmp");
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
        Ok(Self {
            target: path.to_path_buf(),
            tmp: builder.tempfile_in(folder(path))?,
        })
    }

    /// The temporary file.
    pub fn as_file_mut(&mut self) -> &mut File {
        self.tmp.as_file_mut()
    }

    /// The path the file is committed to.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes and syncs the content and renames it over the target.
    pub fn commit(mut self) -> io::Result<()> {
        self.tmp.as_file_mut().flush()?;
        self.tmp.as_file().sync_all()?;
        // Checked again just before the rename: the target may have appeared meanwhile.
        check_target(&self.target)?;
        self.tmp.persist(&self.target).map_err(|e| e.error)?;
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.tmp.as_file_mut().write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.tmp.as_file_mut().flush()
    }
}

fn folder(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

fn kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "not a regular file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    }

    #[test]
    fn writes_and_replaces_regular_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert!(leftovers(dir.path()).is_empty());
    }

    /// Issue 22 item 2: a device, a folder or a link is never replaced, and a missing
    /// folder is reported before anything is written.
    #[test]
    fn never_replaces_what_is_not_a_regular_file() {
        let dir = tempfile::tempdir().unwrap();
        let err = check_target(Path::new("/dev/null")).unwrap_err();
        assert!(err.to_string().contains("a device"), "{err}");
        let err = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert!(err.to_string().contains("never replaced"), "{err}");
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let err = write_atomic(&sub, b"x").unwrap_err();
        assert!(err.to_string().contains("a folder"), "{err}");
        #[cfg(unix)]
        {
            let link = dir.path().join("link");
            std::os::unix::fs::symlink("/dev/null", &link).unwrap();
            let err = write_atomic(&link, b"x").unwrap_err();
            assert!(err.to_string().contains("symbolic link"), "{err}");
        }
        let missing = dir.path().join("no/such/folder/out.jsonl");
        let err = check_target(&missing).unwrap_err();
        assert!(err.to_string().contains("cannot be used"), "{err}");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_failed_write_leaves_the_target_and_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.bin");
        write_atomic(&path, b"kept").unwrap();
        let err = write_atomic_with(&path, |_| Err(io::Error::other("disk full"))).unwrap_err();
        assert!(err.to_string().contains("disk full"));
        assert_eq!(std::fs::read(&path).unwrap(), b"kept");
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn a_file_written_over_time_appears_only_when_committed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.jsonl");
        write_atomic(&path, b"old").unwrap();
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"line 1\n").unwrap();
        file.flush().unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            b"old",
            "not before the commit"
        );
        assert_eq!(leftovers(dir.path()).len(), 1);
        file.write_all(b"line 2\n").unwrap();
        file.commit().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"line 1\nline 2\n");
        assert!(leftovers(dir.path()).is_empty());
        // Dropped uncommitted (a failed run): the target stays, the temporary file goes.
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"partial").unwrap();
        drop(file);
        assert_eq!(std::fs::read(&path).unwrap(), b"line 1\nline 2\n");
        assert!(leftovers(dir.path()).is_empty());
        assert!(AtomicFile::create(Path::new("/dev/null")).is_err());
    }
}
