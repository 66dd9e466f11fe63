//! Issue 25: `quick` submitted to a real (one-machine) Slurm as three shards, with
//! `cargo xtask slurm submit`, gives the model file bytes and the episodes (all fields
//! but timings) of the unsharded run; so does a second submission in which one
//! evaluation task is cancelled midway (`scancel`) and requeued (`scontrol requeue`),
//! and resumes from its shard file. The cluster is started by `scripts/local-slurm`
//! (Debian's slurm-wlm and munge, as root; `.ci/run` installs them); without them the
//! test says that it was skipped and why. Renders with MuJoCo (EGL).

mod support;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use support::{episodes_without_timings, model_files};

/// Longest wait for a submission to finish.
const PATIENCE: Duration = Duration::from_secs(15 * 60);

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/local-slurm")
}

/// Why this machine cannot run a local Slurm, if it cannot.
fn missing() -> Option<String> {
    let on_path = |name: &str| {
        std::env::var_os("PATH")
            .is_some_and(|path| std::env::split_paths(&path).any(|d| d.join(name).is_file()))
    };
    let absent: Vec<&str> = ["sbatch", "slurmctld", "slurmd", "munged"]
        .into_iter()
        .filter(|n| !on_path(n))
        .collect();
    if !absent.is_empty() {
        return Some(format!(
            "{} not installed (Debian: apt-get install slurm-wlm munge)",
            absent.join(", ")
        ));
    }
    let uid = Command::new("id").arg("-u").output().ok()?;
    if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
        return Some("the local Slurm needs root".to_owned());
    }
    None
}

/// A running local cluster, stopped when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Self {
        let output = Command::new(script())
            .arg("start")
            .arg(dir)
            .output()
            .unwrap();
        assert!(
            output.status.success(),
            "local-slurm start: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        Self {
            dir: dir.to_owned(),
            conf: dir.join("slurm.conf"),
        }
    }

    fn command(&self, program: &str) -> Command {
        let mut command = Command::new(program);
        command.env("SLURM_CONF", &self.conf);
        command
    }

    fn xtask(&self, args: &[&str]) -> Output {
        let mut command = self.command(env!("CARGO_BIN_EXE_xtask"));
        command.args(args).output().unwrap()
    }

    /// A job's (or array task's) state, from `scontrol` (`None` once it is forgotten).
    fn state(&self, job: &str) -> Option<String> {
        let output = self
            .command("scontrol")
            .args(["show", "job", "-o", job])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&output.stdout);
        let state = text
            .split_whitespace()
            .find_map(|field| field.strip_prefix("JobState="))?;
        Some(state.to_owned())
    }

    fn restarts(&self, job: &str) -> String {
        let output = self
            .command("scontrol")
            .args(["show", "job", "-o", job])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&output.stdout).into_owned();
        text.split_whitespace()
            .find_map(|f| f.strip_prefix("Restarts="))
            .unwrap_or("?")
            .to_owned()
    }

    fn run(&self, program: &str, args: &[&str]) {
        let output = self.command(program).args(args).output().unwrap();
        assert!(
            output.status.success(),
            "{program} {args:?}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(script()).arg("stop").arg(&self.dir).output();
    }
}

/// A submission's job ids (train, evaluate, merge) from its `OUT/slurm/jobs.json`.
fn jobs(out: &Path) -> [String; 3] {
    let text = std::fs::read_to_string(out.join("slurm/jobs.json")).unwrap();
    let record: serde_json::Value = serde_json::from_str(&text).unwrap();
    ["train", "evaluate", "merge"].map(|k| record["jobs"][k].as_str().unwrap().to_owned())
}

/// Waits for job `job` to end and returns its final state; the logs in `out` on a
/// time-out.
fn wait_for(cluster: &Cluster, job: &str, out: &Path) -> String {
    let started = Instant::now();
    loop {
        match cluster.state(job).as_deref() {
            Some("PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "REQUEUED") | None => {}
            Some(done) => return done.to_owned(),
        }
        assert!(
            started.elapsed() < PATIENCE,
            "job {job} did not end: {}",
            logs(out)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn logs(out: &Path) -> String {
    let mut text = String::new();
    if let Ok(entries) = std::fs::read_dir(out.join("slurm/logs")) {
        for entry in entries.flatten() {
            let body = std::fs::read_to_string(entry.path()).unwrap_or_default();
            let tail: Vec<&str> = body.lines().rev().take(15).collect();
            text += &format!("\n== {}\n", entry.path().display());
            text += &tail.into_iter().rev().collect::<Vec<_>>().join("\n");
        }
    }
    text
}

fn submit(cluster: &Cluster, out: &Path, models: &Path) {
    let output = cluster.xtask(&[
        "slurm",
        "submit",
        "quick",
        "--shards",
        "3",
        "--cpus-per-task",
        "1",
        "--out",
        &out.to_string_lossy(),
        "--models-dir",
        &models.to_string_lossy(),
    ]);
    assert!(
        output.status.success(),
        "slurm submit: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| t.lines().filter(|l| !l.trim().is_empty()).count())
        .unwrap_or(0)
}

#[test]
fn quick_in_three_slurm_shards_equals_the_unsharded_run_even_with_a_task_cancelled() {
    if let Some(why) = missing() {
        // Straight to stderr, past the test harness's capture, so that it shows.
        let _ = writeln!(std::io::stderr(), "slurm test skipped: {why}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(&dir.path().join("slurm"));
    let (whole, whole_models) = (dir.path().join("whole"), dir.path().join("whole-models"));
    let reference = cluster.xtask(&[
        "run-benchmark",
        "quick",
        "--out",
        &whole.to_string_lossy(),
        "--models-dir",
        &whole_models.to_string_lossy(),
    ]);
    assert!(
        reference.status.success(),
        "{}",
        String::from_utf8_lossy(&reference.stderr)
    );
    let expected = episodes_without_timings(&whole.join("episodes.jsonl"));

    // Training array, evaluation array, merge.
    let (out, models) = (
        dir.path().join("sharded"),
        dir.path().join("sharded-models"),
    );
    submit(&cluster, &out, &models);
    let [_, _, merge] = jobs(&out);
    assert_eq!(
        wait_for(&cluster, &merge, &out),
        "COMPLETED",
        "{}",
        logs(&out)
    );
    assert_eq!(model_files(&models), model_files(&whole_models));
    assert_eq!(
        episodes_without_timings(&out.join("episodes.jsonl")),
        expected
    );
    let status = cluster.xtask(&["slurm", "status", &out.to_string_lossy()]);
    let status = String::from_utf8_lossy(&status.stdout).into_owned();
    assert!(
        status.contains("17/17") && status.contains("16/16"),
        "{status}"
    );

    // Again (on the models just merged), with evaluation task 0 cancelled after its
    // first episodes and requeued: it resumes from its shard file.
    let killed = dir.path().join("killed");
    submit(&cluster, &killed, &models);
    let [_, evaluate, merge] = jobs(&killed);
    let task = format!("{evaluate}_0");
    let shard_file = killed.join("episodes.shard-0-of-3.jsonl");
    let started = Instant::now();
    while lines(&shard_file) == 0 {
        assert!(
            started.elapsed() < PATIENCE,
            "task {task} never started: {}",
            logs(&killed)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    cluster.run("scancel", &[&task]);
    while cluster.state(&task).as_deref() != Some("CANCELLED") {
        assert!(started.elapsed() < PATIENCE, "task {task} not cancelled");
        std::thread::sleep(Duration::from_millis(50));
    }
    let at_kill = lines(&shard_file);
    assert!(
        at_kill < 17,
        "task {task} finished before it was cancelled ({at_kill} episodes)"
    );
    cluster.run("scontrol", &["requeue", &task]);
    assert_eq!(
        wait_for(&cluster, &merge, &killed),
        "COMPLETED",
        "{}",
        logs(&killed)
    );
    assert_eq!(cluster.restarts(&task), "1");
    assert_eq!(lines(&shard_file), 17);
    assert_eq!(
        episodes_without_timings(&killed.join("episodes.jsonl")),
        expected
    );
}
