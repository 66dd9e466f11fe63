//! `cargo xtask slurm submit|status`: a run as Slurm job arrays. `submit` writes three
//! job scripts to `OUT/slurm/` and submits them with the real `sbatch`: a training
//! array (one task per shard, `run-benchmark --shard "$SLURM_ARRAY_TASK_ID/N" --stage
//! train`, N fixed at submission), an evaluation array that starts when every training
//! task has succeeded (`afterok`), and a merge job when every evaluation task has ended
//! (`afterany`: it checks the shards itself). Tasks are requeueable and resume from their shard files, so
//! a preempted or requeued task redoes only what it had not finished. Slurm allocates,
//! queues and retries; the project only splits the work and merges it.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde_json::json;

use crate::run_benchmark::{config_path, default_paths, workspace_root};

#[derive(Debug, clap::Subcommand)]
pub enum SlurmCommand {
    /// Write the job scripts of a sharded run to OUT/slurm/ and submit them: a training
    /// array, an evaluation array after it, and a merge job after that.
    Submit(SubmitOptions),
    /// Per-shard progress of a submitted run, from its shard files (and the queue's
    /// state of each task when `squeue` is there).
    Status {
        /// The run's results folder (its `--out`).
        out: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
pub struct SubmitOptions {
    /// Config names (`quick`) or paths; default `quick`.
    pub configs: Vec<String>,
    /// Number of shards: array tasks per stage.
    #[arg(long)]
    pub shards: usize,
    /// Slurm partition (default: the cluster's default partition).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of each task, HH:MM:SS (default: the partition's).
    #[arg(long, value_name = "HH:MM:SS")]
    pub time: Option<String>,
    /// CPUs per task; each task runs that many worker threads.
    #[arg(long, default_value_t = 1)]
    pub cpus_per_task: usize,
    /// Another `sbatch` option for every job, e.g. `--sbatch-arg=--account=lab`
    /// (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
    /// Results folder (default out/benchmark); must be on a filesystem the compute
    /// nodes share.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// YCB directory (default ../shared/ycb if present); shared as well.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Converted-asset cache (default target/tbs-assets); shared as well.
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Trained-model cache (default models/); shared as well.
    #[arg(long)]
    pub models_dir: Option<PathBuf>,
    /// Skip the check that the folders are on a shared filesystem (for a shared
    /// filesystem the check does not recognise).
    #[arg(long)]
    pub assume_shared: bool,
}

pub fn run(command: SlurmCommand) -> Result<()> {
    match command {
        SlurmCommand::Submit(options) => submit(options),
        SlurmCommand::Status { out } => status(&out),
    }
}

/// The folders of a submitted run, absolute.
struct Folders {
    out: PathBuf,
    models: PathBuf,
    cache: PathBuf,
    ycb: Option<PathBuf>,
}

impl Folders {
    /// The folders of `options` (with the defaults), absolute, and checked to be shared
    /// with the compute nodes unless `--assume-shared`.
    fn of(options: &SubmitOptions, root: &Path) -> Result<Self> {
        let defaults = default_paths(options.ycb_dir.clone());
        let out = (options.out.clone()).unwrap_or_else(|| root.join("out").join("benchmark"));
        let folders = Folders {
            out: absolute(&out)?,
            models: absolute(&options.models_dir.clone().unwrap_or(defaults.models_dir))?,
            cache: absolute(&options.cache_dir.clone().unwrap_or(defaults.cache_dir))?,
            ycb: defaults.ycb_dir.map(|d| d.canonicalize()).transpose()?,
        };
        // `#SBATCH --output=` takes no quotes, and `%` is a file-name pattern there.
        let logs = folders.out.to_string_lossy();
        if logs
            .chars()
            .any(|c| c.is_whitespace() || "%'\"\\".contains(c))
        {
            bail!(
                "--out {logs}: Slurm's log-file paths cannot hold spaces, quotes, backslashes \
                 or %: use a results folder without them"
            );
        }
        if !options.assume_shared {
            let nodes = cluster_nodes();
            let mut dirs = vec![("--out", &folders.out), ("--models-dir", &folders.models)];
            dirs.push(("--cache-dir", &folders.cache));
            if let Some(ycb) = &folders.ycb {
                dirs.push(("--ycb-dir", ycb));
            }
            for (option, dir) in dirs {
                check_shared(option, dir, &nodes)?;
            }
        }
        Ok(folders)
    }
}

/// Copies the configs `names` (validated) into `dir` as `NAME.toml`: the jobs run the
/// configs as they were submitted.
fn copy_configs(names: &[String], dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for name in names {
        let source = config_path(name);
        let config = orchestrator::config::ExperimentConfig::load(&source)
            .with_context(|| format!("loading config '{name}'"))?;
        let text =
            std::fs::read(&source).with_context(|| format!("reading {}", source.display()))?;
        let copy = dir.join(format!("{}.toml", config.name));
        safe_write::write_atomic(&copy, &text)
            .with_context(|| format!("writing {}", copy.display()))?;
        files.push(copy);
    }
    Ok(files)
}

fn absolute(path: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(path).with_context(|| format!("creating {}", path.display()))?;
    path.canonicalize()
        .with_context(|| format!("resolving {}", path.display()))
}

fn submit(options: SubmitOptions) -> Result<()> {
    check_sbatch()?;
    orchestrator::shard::Shard::new(0, options.shards).map_err(|_| {
        anyhow::anyhow!("--shards {}: a run has at least one shard", options.shards)
    })?;
    if options.cpus_per_task == 0 {
        bail!("--cpus-per-task 0: a task needs at least one CPU");
    }
    if let Some(time) = &options.time {
        check_time(time)?;
    }
    let names = if options.configs.is_empty() {
        vec!["quick".to_owned()]
    } else {
        options.configs.clone()
    };
    let root = workspace_root();
    let folders = Folders::of(&options, &root)?;
    let slurm_dir = folders.out.join("slurm");
    for sub in ["configs", "logs"] {
        let dir = slurm_dir.join(sub);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // The configs and the binary as they are now: the jobs run what was submitted, even
    // if the tree is edited or rebuilt while they wait in the queue.
    let config_files = copy_configs(&names, &slurm_dir.join("configs"))?;
    import_assets(&config_files, &folders)?;
    let binary = slurm_dir.join("xtask");
    copy_binary(&binary)?;
    let commit = crate::report::commit_now();
    let jobs = JobScripts {
        options: &options,
        folders: &folders,
        binary: &binary,
        configs: &config_files,
        commit: &commit,
    };
    let train = jobs.write("train")?;
    let evaluate = jobs.write("evaluate")?;
    let merge = jobs.write("merge")?;
    let train_id = sbatch(&train, None)?;
    let evaluate_id =
        sbatch(&evaluate, Some(("afterok", &train_id))).inspect_err(|_| scancel(&[&train_id]))?;
    // `afterany`: Slurm never releases an `afterok` job once a task of the array failed
    // or was cancelled, even after that task was requeued and succeeded; the merge checks
    // that every episode is there itself, and says which shard to run again if not.
    let merge_id = sbatch(&merge, Some(("afterany", &evaluate_id)))
        .inspect_err(|_| scancel(&[&train_id, &evaluate_id]))?;
    let record = json!({
        "shards": options.shards,
        "configs": config_files,
        "out": folders.out,
        "models_dir": folders.models,
        "cache_dir": folders.cache,
        "ycb_dir": folders.ycb,
        "jobs": { "train": train_id, "evaluate": evaluate_id, "merge": merge_id },
    });
    let jobs_path = slurm_dir.join("jobs.json");
    safe_write::write_atomic(
        &jobs_path,
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )
    .with_context(|| format!("writing {}", jobs_path.display()))?;
    println!(
        "submitted {} shards: training array {train_id}, evaluation array {evaluate_id} \
         (after it), merge {merge_id} (after that)\nscripts and logs in {}\nprogress: cargo \
         xtask slurm status {}",
        options.shards,
        slurm_dir.display(),
        folders.out.display()
    );
    Ok(())
}

/// Cancels the jobs `ids` of a submission that failed half-way (best effort).
fn scancel(ids: &[&str]) {
    let _ = Command::new("scancel").args(ids).output();
}

/// Imports the objects of every config into the (shared) asset cache before the jobs
/// start: N shards would otherwise each convert every object, and a missing source file
/// is better reported now than by every task.
fn import_assets(configs: &[PathBuf], folders: &Folders) -> Result<()> {
    let paths = orchestrator::run::RunPaths {
        cache_dir: folders.cache.clone(),
        models_dir: folders.models.clone(),
        out_dir: folders.out.clone(),
        ycb_dir: folders.ycb.clone(),
        ..default_paths(None)
    };
    for path in configs {
        let config = orchestrator::config::ExperimentConfig::load(path)
            .with_context(|| format!("loading {}", path.display()))?;
        orchestrator::run::import_assets(&config, &paths)
            .with_context(|| format!("importing the objects of '{}'", config.name))?;
    }
    Ok(())
}

/// `sbatch` must be there before anything is written.
fn check_sbatch() -> Result<()> {
    match Command::new("sbatch").arg("--version").output() {
        Ok(output) if output.status.success() => Ok(()),
        Ok(output) => bail!(
            "`sbatch --version` failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
            "sbatch is not installed (not on PATH): `slurm submit` needs Slurm's client \
             commands (Debian: apt-get install slurm-client; scripts/local-slurm starts a \
             one-machine cluster to try it), or run the shards yourself with \
             `run-benchmark --shard I/N` and then `merge`"
        ),
        Err(e) => bail!("running sbatch: {e}"),
    }
}

/// `--time` as Slurm reads it here: `HH:MM:SS` (hours may exceed 24).
fn check_time(time: &str) -> Result<()> {
    let parts: Vec<&str> = time.split(':').collect();
    let ok = parts.len() == 3
        && parts
            .iter()
            .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()))
        && parts[1..]
            .iter()
            .all(|p| p.parse::<u32>().is_ok_and(|v| v < 60));
    if !ok {
        bail!("--time {time:?}: expected HH:MM:SS, e.g. 02:00:00");
    }
    Ok(())
}

/// Copies the running binary to `target` (atomically, executable).
fn copy_binary(target: &Path) -> Result<()> {
    let exe = std::env::current_exe().context("finding the running binary")?;
    let tmp = target.with_extension("tmp");
    std::fs::copy(&exe, &tmp)
        .with_context(|| format!("copying {} to {}", exe.display(), tmp.display()))?;
    std::fs::rename(&tmp, target).with_context(|| format!("writing {}", target.display()))?;
    Ok(())
}

/// Quotes `text` for a POSIX shell.
fn quote(text: &str) -> String {
    if !text.is_empty()
        && text
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,@".contains(&b))
    {
        return text.to_owned();
    }
    format!("'{}'", text.replace('\'', r"'\''"))
}

fn quote_path(path: &Path) -> String {
    quote(&path.to_string_lossy())
}

/// The three job scripts of one submission.
struct JobScripts<'a> {
    options: &'a SubmitOptions,
    folders: &'a Folders,
    binary: &'a Path,
    configs: &'a [PathBuf],
    /// The source commit, for the merge's report.
    commit: &'a str,
}

impl JobScripts<'_> {
    /// Writes `OUT/slurm/{kind}.sbatch` (`train`, `evaluate` or `merge`).
    fn write(&self, kind: &str) -> Result<PathBuf> {
        let path = self
            .folders
            .out
            .join("slurm")
            .join(format!("{kind}.sbatch"));
        let text = self.script(kind);
        safe_write::write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    }

    fn script(&self, kind: &str) -> String {
        let (o, f) = (self.options, self.folders);
        let logs = f.out.join("slurm").join("logs");
        let mut lines = vec![
            "#!/bin/bash".to_owned(),
            format!("#SBATCH --job-name=tbs-{kind}"),
        ];
        let array = kind != "merge";
        if array {
            lines.push(format!("#SBATCH --array=0-{}", o.shards - 1));
            lines.push(format!("#SBATCH --cpus-per-task={}", o.cpus_per_task));
            lines.push(format!(
                "#SBATCH --output={}/{kind}-%A_%a.log",
                logs.display()
            ));
        } else {
            lines.push("#SBATCH --cpus-per-task=1".to_owned());
            lines.push(format!("#SBATCH --output={}/{kind}-%j.log", logs.display()));
        }
        if kind == "evaluate" {
            // A failed training task would otherwise leave it pending for ever.
            lines.push("#SBATCH --kill-on-invalid-dep=yes".to_owned());
        }
        // A requeued task appends to its log and resumes from its shard files.
        lines.push("#SBATCH --requeue".to_owned());
        lines.push("#SBATCH --open-mode=append".to_owned());
        if let Some(p) = &o.partition {
            lines.push(format!("#SBATCH --partition={p}"));
        }
        if let Some(t) = &o.time {
            lines.push(format!("#SBATCH --time={t}"));
        }
        lines.extend(o.sbatch_args.iter().map(|a| format!("#SBATCH {a}")));
        lines.push(format!(
            "# Written by `cargo xtask slurm submit` ({kind} stage of {} shards).",
            o.shards
        ));
        lines.push("set -euo pipefail".to_owned());
        // Every path below is absolute; the checkout need not be on the compute nodes.
        lines.push(format!("cd {}", quote_path(&f.out)));
        lines.push(format!(
            "export {}={}",
            crate::report::SOURCE_COMMIT_VAR,
            quote(self.commit)
        ));
        let mut command = vec![quote_path(self.binary)];
        if array {
            command.push("run-benchmark".to_owned());
            command.extend(self.configs.iter().map(|c| quote_path(c)));
            // The shard from the task id, the count as submitted: one task can also be
            // submitted again alone (`sbatch --array=2 ...`).
            command.push(format!("--shard \"${{SLURM_ARRAY_TASK_ID}}/{}\"", o.shards));
            command.extend(["--stage", kind].map(str::to_owned));
            command.push("--threads \"${SLURM_CPUS_PER_TASK:-1}\"".to_owned());
        } else {
            command.push("merge".to_owned());
            command.push(quote_path(&f.out));
        }
        if array {
            command.push(format!("--out {}", quote_path(&f.out)));
        }
        command.push(format!("--models-dir {}", quote_path(&f.models)));
        command.push(format!("--cache-dir {}", quote_path(&f.cache)));
        if let Some(ycb) = &f.ycb {
            command.push(format!("--ycb-dir {}", quote_path(ycb)));
        }
        lines.push(format!("exec {}", command.join(" ")));
        lines.join("\n") + "\n"
    }
}

/// Submits `script`, after the job `after.1` by the dependency type `after.0`
/// (`afterok`: every task succeeded; `afterany`: every task ended), returning the job id.
fn sbatch(script: &Path, after: Option<(&str, &str)>) -> Result<String> {
    let mut command = Command::new("sbatch");
    command.arg("--parsable");
    if let Some((kind, job)) = after {
        command.arg(format!("--dependency={kind}:{job}"));
    }
    let output = command
        .arg(script)
        .output()
        .with_context(|| format!("running sbatch {}", script.display()))?;
    if !output.status.success() {
        bail!(
            "sbatch {} failed ({}): {}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
    let text = String::from_utf8_lossy(&output.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_owned();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        bail!("sbatch {} printed no job id: {text:?}", script.display());
    }
    Ok(id)
}

/// The cluster's node names (`sinfo`), empty when they cannot be read.
fn cluster_nodes() -> Vec<String> {
    Command::new("sinfo")
        .args(["-h", "-N", "-o", "%N"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| {
            let mut nodes: Vec<String> = String::from_utf8_lossy(&o.stdout)
                .split_whitespace()
                .map(str::to_owned)
                .collect();
            nodes.sort();
            nodes.dedup();
            nodes
        })
        .unwrap_or_default()
}

/// This machine's short host name.
fn short_hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().split('.').next().unwrap_or("").to_owned())
        .unwrap_or_default()
}

/// Filesystem types that compute nodes can share.
const SHARED_FILESYSTEMS: &[&str] = &[
    "nfs",
    "nfs4",
    "lustre",
    "gpfs",
    "beegfs",
    "cephfs",
    "ceph",
    "cifs",
    "smb3",
    "glusterfs",
    "fuse.glusterfs",
    "fuse.sshfs",
    "fuse.cephfs",
    "fuse.s3fs",
    "panfs",
    "wekafs",
    "orangefs",
    "pvfs2",
    "afs",
    "virtiofs",
    "9p",
    "fuse.juicefs",
];

/// The filesystem type and mount point of `path` from `/proc/self/mountinfo` text: the
/// mount with the longest mount point that holds the path.
fn filesystem_of(mountinfo: &str, path: &Path) -> Option<(String, PathBuf)> {
    mountinfo
        .lines()
        .filter_map(|line| {
            let (left, right) = line.split_once(" - ")?;
            let mount_point = PathBuf::from(left.split(' ').nth(4)?.replace("\\040", " "));
            let fs_type = right.split(' ').next()?.to_owned();
            path.starts_with(&mount_point)
                .then_some((fs_type, mount_point))
        })
        .max_by_key(|(_, m)| m.components().count())
}

/// `dir` (given as `option`) must be visible to every compute node: a one-node cluster
/// on this machine sees everything; otherwise it must be on a network filesystem.
fn check_shared(option: &str, dir: &Path, nodes: &[String]) -> Result<()> {
    let here = short_hostname();
    if !nodes.is_empty() && nodes.iter().all(|n| *n == here || n == "localhost") {
        return Ok(());
    }
    let mountinfo = std::fs::read_to_string("/proc/self/mountinfo").unwrap_or_default();
    let verdict = shared_verdict(option, dir, &mountinfo, nodes);
    verdict.map_err(anyhow::Error::msg)
}

/// The decision of [`check_shared`] for a cluster of other nodes, from the mount table.
fn shared_verdict(
    option: &str,
    dir: &Path,
    mountinfo: &str,
    nodes: &[String],
) -> Result<(), String> {
    let Some((fs_type, mount)) = filesystem_of(mountinfo, dir) else {
        return Err(format!(
            "{option} {}: its filesystem cannot be found in /proc/self/mountinfo, so it is not \
             known to be shared with the compute nodes; pass --assume-shared if it is",
            dir.display()
        ));
    };
    if SHARED_FILESYSTEMS.contains(&fs_type.as_str()) {
        return Ok(());
    }
    let nodes = match nodes.len() {
        0 => "the compute nodes (sinfo did not list them)".to_owned(),
        _ => format!("the compute nodes ({})", nodes.join(", ")),
    };
    Err(format!(
        "{option} {}: it is on a local filesystem ({fs_type}, mounted at {}), which {nodes} \
         cannot see; every task reads and writes it, so put it on the cluster's shared \
         filesystem (NFS, Lustre, GPFS, BeeGFS, CephFS, ...), or pass --assume-shared if it \
         is shared in a way this check does not recognise",
        dir.display(),
        mount.display()
    ))
}

/// `slurm status OUT`.
fn status(out: &Path) -> Result<()> {
    let jobs_path = out.join("slurm").join("jobs.json");
    let text = std::fs::read_to_string(&jobs_path).with_context(|| {
        format!(
            "reading {} (written by `slurm submit`; is {} a submitted run's --out?)",
            jobs_path.display(),
            out.display()
        )
    })?;
    let record: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a submission record", jobs_path.display()))?;
    let field = |key: &str| -> Result<&serde_json::Value> {
        record
            .get(key)
            .with_context(|| format!("{}: no `{key}`", jobs_path.display()))
    };
    let shards = field("shards")?
        .as_u64()
        .with_context(|| format!("{}: `shards` is not a number", jobs_path.display()))?
        as usize;
    let dir =
        |key: &str| -> Result<Option<PathBuf>> { Ok(field(key)?.as_str().map(PathBuf::from)) };
    let defaults = default_paths(dir("ycb_dir")?);
    let paths = orchestrator::run::RunPaths {
        out_dir: out.to_owned(),
        models_dir: dir("models_dir")?.unwrap_or(defaults.models_dir.clone()),
        cache_dir: dir("cache_dir")?.unwrap_or(defaults.cache_dir.clone()),
        ..defaults
    };
    let queue = queue_states(field("jobs")?);
    let configs = field("configs")?
        .as_array()
        .with_context(|| format!("{}: `configs` is not a list", jobs_path.display()))?;
    println!(
        "{:<32} {:>6} {:>16} {:>16}  queue (train / evaluate)",
        "experiment", "shard", "trained objects", "episodes"
    );
    for config in configs {
        let path = PathBuf::from(config.as_str().unwrap_or_default());
        let config = orchestrator::config::ExperimentConfig::load(&path)
            .with_context(|| format!("loading {}", path.display()))?;
        let all = orchestrator::merge::shard_progress(&config, &paths, shards)?;
        for (index, progress) in all.iter().enumerate() {
            let shard = orchestrator::shard::Shard::new(index, shards)?;
            let state = |job: &str| {
                queue
                    .get(&format!("{job}_{index}"))
                    .cloned()
                    .unwrap_or_else(|| "-".to_owned())
            };
            println!(
                "{:<32} {:>6} {:>16} {:>16}  {} / {}",
                config.name,
                shard.to_string(),
                format!("{}/{}", progress.objects_trained, progress.objects),
                format!("{}/{}", progress.episodes_done, progress.episodes),
                state("train"),
                state("evaluate"),
            );
        }
    }
    let merged = out.join("summary.json").is_file();
    println!(
        "merge: {}",
        match (merged, queue.get("merge")) {
            (_, Some(state)) => state.clone(),
            (true, None) => "done (summary.json written)".to_owned(),
            (false, None) => "not run".to_owned(),
        }
    );
    Ok(())
}

/// The queue's state of each task of the submission (`train_I`, `evaluate_I`, `merge`),
/// from `squeue` (tasks no longer queued or running are not listed); empty without it.
fn queue_states(jobs: &serde_json::Value) -> std::collections::BTreeMap<String, String> {
    let mut states = std::collections::BTreeMap::new();
    let ids: Vec<(&str, &str)> = ["train", "evaluate", "merge"]
        .into_iter()
        .filter_map(|k| Some((k, jobs.get(k)?.as_str()?)))
        .collect();
    if ids.is_empty() {
        return states;
    }
    let list = ids.iter().map(|(_, id)| *id).collect::<Vec<_>>().join(",");
    let Ok(output) = Command::new("squeue")
        .args(["-h", "--array", "-j", &list, "-o", "%i %T %r"])
        .output()
    else {
        return states;
    };
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        let Some((job, state)) = line.split_once(' ') else {
            continue;
        };
        let (id, task) = job.split_once('_').unwrap_or((job, ""));
        if let Some((kind, _)) = ids.iter().find(|(_, i)| *i == id) {
            let key = match task {
                "" => kind.to_string(),
                t => format!("{kind}_{t}"),
            };
            states.insert(key, state.trim().to_owned());
        }
    }
    states
}

#[cfg(test)]
mod tests {
    use super::*;

    const MOUNTINFO: &str = "\
22 1 8:1 / / rw,relatime shared:1 - ext4 /dev/sda1 rw
30 22 0:27 / /tmp rw,nosuid shared:5 - tmpfs tmpfs rw
41 22 0:40 / /shared rw,relatime shared:20 - nfs4 server:/export rw,vers=4.2
42 41 0:41 / /shared/scratch\\040space rw - lustre 10.0.0.1@tcp:/fs rw
";

    #[test]
    fn the_filesystem_of_a_folder_is_its_longest_mount() {
        let fs = |p: &str| filesystem_of(MOUNTINFO, Path::new(p)).unwrap();
        assert_eq!(fs("/home/me/out"), ("ext4".to_owned(), PathBuf::from("/")));
        assert_eq!(fs("/tmp/x").0, "tmpfs");
        assert_eq!(fs("/shared/runs/out").0, "nfs4");
        assert_eq!(fs("/shared/scratch space/out").0, "lustre");
        assert_eq!(fs("/shared/scratchy").0, "nfs4");
    }

    #[test]
    fn local_folders_are_refused_for_a_cluster_of_other_nodes() {
        let nodes = vec!["node01".to_owned(), "node02".to_owned()];
        let verdict = |p: &str| shared_verdict("--out", Path::new(p), MOUNTINFO, &nodes);
        assert!(verdict("/shared/runs").is_ok());
        assert!(verdict("/shared/scratch space/runs").is_ok());
        let local = verdict("/home/me/out").unwrap_err();
        assert!(
            local.contains("--out /home/me/out")
                && local.contains("ext4")
                && local.contains("node01, node02"),
            "{local}"
        );
        assert!(verdict("/tmp/out").unwrap_err().contains("tmpfs"));
    }

    #[test]
    fn job_scripts_quote_paths_and_carry_the_options() {
        assert_eq!(quote("/a/b-c_1.toml"), "/a/b-c_1.toml");
        assert_eq!(quote("/a b/it's"), r"'/a b/it'\''s'");
        assert!(check_time("02:00:00").is_ok() && check_time("100:30:00").is_ok());
        for bad in ["2h", "02:00", "02:60:00", "a:b:c"] {
            assert!(check_time(bad).is_err(), "{bad}");
        }
        let options = SubmitOptions {
            configs: vec![],
            shards: 3,
            partition: Some("debug".to_owned()),
            time: Some("01:00:00".to_owned()),
            cpus_per_task: 2,
            sbatch_args: vec!["--account=lab".to_owned()],
            out: None,
            ycb_dir: None,
            cache_dir: None,
            models_dir: None,
            assume_shared: false,
        };
        let folders = Folders {
            out: PathBuf::from("/shared/out dir"),
            models: PathBuf::from("/shared/models"),
            cache: PathBuf::from("/shared/cache"),
            ycb: Some(PathBuf::from("/shared/ycb")),
        };
        let configs = vec![PathBuf::from("/shared/out dir/slurm/configs/quick.toml")];
        let jobs = JobScripts {
            options: &options,
            folders: &folders,
            binary: Path::new("/shared/out dir/slurm/xtask"),
            configs: &configs,
            commit: "abc123",
        };
        let train = jobs.script("train");
        for expected in [
            "#SBATCH --array=0-2",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --requeue",
            "#SBATCH --partition=debug",
            "#SBATCH --time=01:00:00",
            "#SBATCH --account=lab",
            "'/shared/out dir/slurm/configs/quick.toml' --shard \"${SLURM_ARRAY_TASK_ID}/3\" --stage train",
            "export TBS_SOURCE_COMMIT=abc123",
            "--threads \"${SLURM_CPUS_PER_TASK:-1}\"",
            "--ycb-dir /shared/ycb",
        ] {
            assert!(train.contains(expected), "{expected} not in\n{train}");
        }
        let merge = jobs.script("merge");
        assert!(
            merge.contains("merge '/shared/out dir' --models-dir"),
            "{merge}"
        );
        assert!(!merge.contains("--array"), "{merge}");
    }
}
