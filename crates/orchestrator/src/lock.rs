//! Advisory locks that keep two runs out of each other's way (issue 22 item 3): a run
//! holds its results folder, and a training holds the model file it is writing, for as
//! long as it works on them. A second run is refused at once with the holder's process id
//! and what to do. The locks are the operating system's (`File::try_lock`, `flock` on
//! Linux): they go with the process, so a killed run leaves nothing to clean up.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// A held lock; dropping it releases the lock.
#[derive(Debug)]
pub struct Lock {
    _file: File,
    /// The lock file.
    pub path: PathBuf,
}

/// Why a lock was not taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error(
        "{what} {target} is in use by another run (process {holder}); wait for it to \
         finish, or use another {option}"
    )]
    Held {
        /// What is locked ("results folder", "model file").
        what: &'static str,
        /// The folder or file.
        target: PathBuf,
        /// The holder's process id, as it wrote it ("unknown" if unreadable).
        holder: String,
        /// The command-line option that picks another one.
        option: &'static str,
    },
    /// The lock file cannot be opened or written.
    #[error("lock file {path}: {source}")]
    Io {
        /// The lock file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Takes the lock of `target` through the lock file `lock_path`, writing this process's
/// id into it.
pub fn try_lock(
    lock_path: &Path,
    target: &Path,
    what: &'static str,
    option: &'static str,
) -> Result<Lock, LockError> {
    take(lock_path, target, (what, option), false)
}

/// Takes a shared hold of the lock of `target`: any number of shared holders, and no
/// exclusive one, at a time (the shards of one run share their results folder and the
/// checkpoints of their training).
pub fn try_lock_shared(
    lock_path: &Path,
    target: &Path,
    what: &'static str,
    option: &'static str,
) -> Result<Lock, LockError> {
    take(lock_path, target, (what, option), true)
}

fn take(
    lock_path: &Path,
    target: &Path,
    (what, option): (&'static str, &'static str),
    shared: bool,
) -> Result<Lock, LockError> {
    let io = |source| LockError::Io {
        path: lock_path.to_owned(),
        source,
    };
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(lock_path)
        .map_err(io)?;
    let taken = if shared {
        file.try_lock_shared()
    } else {
        file.try_lock()
    };
    match taken {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = match holder.trim() {
                "" => "unknown".to_owned(),
                pid => pid.to_owned(),
            };
            return Err(LockError::Held {
                what,
                target: target.to_owned(),
                holder,
                option,
            });
        }
        Err(TryLockError::Error(e)) => return Err(io(e)),
    }
    file.set_len(0).map_err(io)?;
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    // The host too: on a shared filesystem the holder may run on another node.
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    match host.trim() {
        "" => write!(file, "{}", std::process::id()),
        host => write!(file, "{} on {host}", std::process::id()),
    }
    .map_err(io)?;
    file.flush().map_err(io)?;
    Ok(Lock {
        _file: file,
        path: lock_path.to_owned(),
    })
}

/// A short exclusive hold of `DIR/.claim.lock`, waited for: the checks and records with
/// which a run claims a results folder are made by one run at a time.
pub fn claim_results_folder(dir: &Path) -> Result<Lock, LockError> {
    let path = dir.join(".claim.lock");
    let io = |source| LockError::Io {
        path: path.clone(),
        source,
    };
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
    file.lock().map_err(io)?;
    Ok(Lock { _file: file, path })
}

/// The lock of a results folder (`DIR/.lock`).
pub fn lock_results_folder(dir: &Path) -> Result<Lock, LockError> {
    try_lock(&dir.join(".lock"), dir, "results folder", "--out")
}

/// A shard's shared hold of a results folder (`DIR/.lock`): the shards of a run write
/// files of their own there, side by side, and an unsharded run or a merge is refused
/// while any of them runs.
pub fn lock_results_folder_shared(dir: &Path) -> Result<Lock, LockError> {
    try_lock_shared(&dir.join(".lock"), dir, "results folder", "--out")
}

/// The folder of the per-object checkpoints of the training that writes `model_file`.
pub fn checkpoint_dir(model_file: &Path) -> PathBuf {
    let stem = model_file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    model_file.with_file_name(format!("{stem}.partial"))
}

/// The lock of a model file being trained: `.lock` in its checkpoint folder
/// (`NAME.partial/`, created here), which goes when the model file is written, so the
/// models folder holds only model files.
pub fn lock_model(model: &Path) -> Result<Lock, LockError> {
    let dir = checkpoint_dir(model);
    std::fs::create_dir_all(&dir).map_err(|source| LockError::Io {
        path: dir.clone(),
        source,
    })?;
    try_lock(&dir.join(".lock"), model, "model file", "--models-dir")
}

/// A shard's shared hold of the model lock (see [`lock_model`]): shards train other
/// objects of the same model side by side, or read its checkpoints; an unsharded
/// training or the assembly of the model file is refused while any of them does.
pub fn lock_model_shared(model: &Path) -> Result<Lock, LockError> {
    let dir = checkpoint_dir(model);
    std::fs::create_dir_all(&dir).map_err(|source| LockError::Io {
        path: dir.clone(),
        source,
    })?;
    try_lock_shared(&dir.join(".lock"), model, "model file", "--models-dir")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_first_ones_pid() {
        let dir = tempfile::tempdir().unwrap();
        let first = lock_results_folder(dir.path()).unwrap();
        let err = lock_results_folder(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains(&format!("process {}", std::process::id())) && err.contains("--out"),
            "{err}"
        );
        drop(first);
        lock_results_folder(dir.path()).expect("free again once released");
    }

    #[test]
    fn shared_holders_coexist_and_keep_an_exclusive_one_out() {
        let dir = tempfile::tempdir().unwrap();
        let a = lock_results_folder_shared(dir.path()).unwrap();
        let b = lock_results_folder_shared(dir.path()).expect("a second shard");
        assert!(lock_results_folder(dir.path()).is_err());
        drop((a, b));
        let whole = lock_results_folder(dir.path()).unwrap();
        assert!(lock_results_folder_shared(dir.path()).is_err());
        drop(whole);
    }
}
