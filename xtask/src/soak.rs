//! `cargo xtask kill-soak`: runs an experiment once uninterrupted, then again killed by
//! SIGKILL at seeded points of its training and evaluation and resumed each time, and
//! checks that the resumed run's episodes and model files equal the uninterrupted
//! run's (issue 22).
//!
//! Kill points are progress points, so that they fall in both phases whatever the
//! machine's speed: "training begun and k object checkpoints written" and "k results
//! written", each followed by a seeded fraction of the uninterrupted run's time per
//! object (training) or per episode (evaluation), so that a kill lands anywhere in the
//! next object's training or the next episodes, writes included.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

#[derive(Debug, clap::Args)]
pub struct Options {
    /// Config name or path (default `quick`).
    #[arg(long, default_value = "quick")]
    pub config: String,
    /// Kills (half in training, half in evaluation).
    #[arg(long, default_value_t = 10)]
    pub kills: usize,
    /// Seed of the kill points.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Scratch folder, cleared first (default target/kill-soak/CONFIG-seedN).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Worker threads of each run (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// YCB directory; default ../shared/ycb if present.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Converted-asset cache (default target/tbs-assets).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
}

/// Where a kill is aimed: after this many checkpoints (training) or results
/// (evaluation), plus a delay.
#[derive(Debug, Clone, Copy)]
struct KillPoint {
    training: bool,
    after: usize,
    /// The delay after the progress point, as a fraction of the time per object or
    /// episode.
    fraction: f64,
}

/// What happened to one killed run.
#[derive(Debug)]
struct Kill {
    point: KillPoint,
    /// `training` or `evaluation`: the phase the process was in when killed.
    phase: &'static str,
    checkpoints: usize,
    results: usize,
    /// The run finished before its kill point.
    finished: bool,
    secs: f64,
}

/// The runs of one soak: the program, the config and where each run writes.
struct Runner<'a> {
    exe: PathBuf,
    config: PathBuf,
    dir: PathBuf,
    options: &'a Options,
}

impl Runner<'_> {
    /// Starts `run-benchmark` with `sub/out` and `sub/models`, logging to `sub/log`.
    fn spawn(&self, sub: &str, log: &str) -> Result<Child> {
        let run_dir = self.dir.join(sub);
        let mut command = Command::new(&self.exe);
        command
            .arg("run-benchmark")
            .arg(&self.config)
            .arg("--out")
            .arg(run_dir.join("out"))
            .arg("--models-dir")
            .arg(run_dir.join("models"));
        if let Some(threads) = self.options.threads {
            command.arg("--threads").arg(threads.to_string());
        }
        if let Some(ycb) = &self.options.ycb_dir {
            command.arg("--ycb-dir").arg(ycb);
        }
        if let Some(cache) = &self.options.cache_dir {
            command.arg("--cache-dir").arg(cache);
        }
        let log_path = run_dir.join(log);
        let log_file = std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        command
            .stdin(Stdio::null())
            .stdout(log_file.try_clone()?)
            .stderr(log_file);
        command
            .spawn()
            .with_context(|| format!("starting {}", self.exe.display()))
    }

    /// Runs `sub` to the end; its time in seconds.
    fn run_to_end(&self, sub: &str, log: &str, what: &str) -> Result<f64> {
        let started = Instant::now();
        let status = self.spawn(sub, log)?.wait()?;
        if !status.success() {
            bail!(
                "the {what} run failed ({status}); see {}",
                self.dir.join(sub).join(log).display()
            );
        }
        Ok(started.elapsed().as_secs_f64())
    }
}

pub fn run(options: Options) -> Result<()> {
    let root = crate::run_benchmark::workspace_root();
    let config = crate::run_benchmark::config_path(&options.config);
    let name = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = options.dir.clone().unwrap_or_else(|| {
        root.join("target")
            .join("kill-soak")
            .join(format!("{name}-seed{}", options.seed))
    });
    fresh_scratch(&dir)?;
    let runner = Runner {
        exe: std::env::current_exe().context("finding this program")?,
        config,
        dir: dir.clone(),
        options: &options,
    };
    eprintln!(
        "kill-soak: uninterrupted run of {name} in {}",
        dir.display()
    );
    let reference_secs = runner.run_to_end("reference", "run.log", "uninterrupted")?;
    let reference = episodes(&dir.join("reference/out"))?;
    let objects: std::collections::BTreeSet<&str> = reference
        .iter()
        .filter_map(|e| e["object"].as_str())
        .collect();
    let points = kill_points(options.kills, options.seed, objects.len(), reference.len());
    let units = unit_times(&dir.join("reference/out"), objects.len())?;
    let kills = killed_runs(&runner, &points, units)?;
    let final_secs = runner.run_to_end("killed", "run-final.log", "resumed")?;

    let resumed = episodes(&dir.join("killed/out"))?;
    let episodes_equal = reference == resumed;
    let models = compare_models(&dir.join("reference/models"), &dir.join("killed/models"))?;
    let models_equal = models.iter().all(|(_, same)| *same);
    let report = json!({
        "config": runner.config.display().to_string(),
        "seed": options.seed,
        "machine": provenance::machine(),
        "reference_secs": reference_secs,
        "final_run_secs": final_secs,
        "episodes": reference.len(),
        "episodes_equal": episodes_equal,
        "model_files": models.iter().map(|(n, same)| json!({"file": n, "equal": same})).collect::<Vec<_>>(),
        "models_equal": models_equal,
        "kills": kills.iter().map(kill_json).collect::<Vec<_>>(),
    });
    let report_path = dir.join("soak.json");
    safe_write::write_atomic(
        &report_path,
        format!("{}\n", serde_json::to_string_pretty(&report)?).as_bytes(),
    )
    .with_context(|| format!("writing {}", report_path.display()))?;
    print_table(&kills);
    let verdict = |equal: bool| if equal { "equal" } else { "DIFFER" };
    println!(
        "\n{} episodes {}; {} model file(s) {}; uninterrupted {reference_secs:.1} s, \
         final resumed run {final_secs:.1} s. Report: {}",
        reference.len(),
        verdict(episodes_equal),
        models.len(),
        verdict(models_equal),
        report_path.display()
    );
    if !episodes_equal || !models_equal {
        bail!(
            "the resumed run differs from the uninterrupted one (see {})",
            report_path.display()
        );
    }
    Ok(())
}

/// The soak's own scratch folders, cleared so that both runs start from nothing.
fn fresh_scratch(dir: &Path) -> Result<()> {
    for sub in ["reference", "killed"] {
        let path = dir.join(sub);
        if path.exists() {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("clearing {}", path.display()))?;
        }
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
    }
    Ok(())
}

/// Starts the run once per kill point and kills it there (each resumes the last).
fn killed_runs(runner: &Runner, points: &[KillPoint], units: (f64, f64)) -> Result<Vec<Kill>> {
    let (per_object, per_episode) = units;
    let mut kills = Vec::new();
    for (i, point) in points.iter().enumerate() {
        let started = Instant::now();
        let mut child = runner.spawn("killed", &format!("run-{i}.log"))?;
        let unit = if point.training {
            per_object
        } else {
            per_episode
        };
        let delay = Duration::from_secs_f64(point.fraction * unit);
        let kill = kill_at(&mut child, *point, delay, &runner.dir.join("killed"))?;
        eprintln!(
            "kill-soak: run {} {} ({} checkpoints, {} results)",
            i + 1,
            if kill.finished {
                "finished before its kill point".to_owned()
            } else {
                format!("killed in {}", kill.phase)
            },
            kill.checkpoints,
            kill.results
        );
        kills.push(Kill {
            secs: started.elapsed().as_secs_f64(),
            ..kill
        });
    }
    Ok(kills)
}

fn phase_name(training: bool) -> &'static str {
    if training {
        "training"
    } else {
        "evaluation"
    }
}

fn kill_json(k: &Kill) -> Value {
    json!({
        "aimed_at": phase_name(k.point.training),
        "after": k.point.after,
        "delay_fraction": k.point.fraction,
        "phase": if k.finished { "finished" } else { k.phase },
        "checkpoints_at_kill": k.checkpoints,
        "results_at_kill": k.results,
        "secs": k.secs,
    })
}

fn print_table(kills: &[Kill]) {
    println!("| run | aimed at | killed in | checkpoints | results | secs |");
    println!("|---|---|---|---|---|---|");
    for (i, k) in kills.iter().enumerate() {
        println!(
            "| {} | {} after {} (+{:.2}) | {} | {} | {} | {:.1} |",
            i + 1,
            phase_name(k.point.training),
            k.point.after,
            k.point.fraction,
            if k.finished { "(finished)" } else { k.phase },
            k.checkpoints,
            k.results,
            k.secs
        );
    }
}

/// `kills` seeded kill points, the first half in training (after 0 to `objects - 1`
/// checkpoints), the rest in evaluation (after 0 to `episodes - 1` results), each phase
/// in increasing order (progress only grows across resumed runs).
fn kill_points(kills: usize, seed: u64, objects: usize, episodes: usize) -> Vec<KillPoint> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let in_training = kills.div_ceil(2);
    let mut pick = |n: usize, max: usize, training: bool| {
        let mut afters: Vec<usize> = (0..n).map(|_| rng.gen_range(0..max.max(1))).collect();
        afters.sort_unstable();
        afters
            .into_iter()
            .map(|after| KillPoint {
                training,
                after,
                fraction: rng.gen_range(0.0..1.0),
            })
            .collect::<Vec<_>>()
    };
    let mut points = pick(in_training, objects, true);
    points.extend(pick(kills - in_training, episodes, false));
    points
}

/// The uninterrupted run's training time per object and evaluation wall time per
/// episode (its summary's `train_secs`, `wall_secs` and `episodes`).
fn unit_times(out: &Path, objects: usize) -> Result<(f64, f64)> {
    let path = out.join("summary.json");
    let summaries: Value = serde_json::from_slice(
        &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    let sum = |key: &str| {
        summaries
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|s| s[key].as_f64())
            .sum::<f64>()
    };
    let (train, wall, episodes) = (sum("train_secs"), sum("wall_secs"), sum("episodes"));
    Ok((
        train / objects.max(1) as f64,
        (wall - train).max(0.0) / episodes.max(1.0),
    ))
}

/// Waits for `point` (polling every 10 ms) and `delay`, then kills `child` with SIGKILL.
fn kill_at(child: &mut Child, point: KillPoint, delay: Duration, run_dir: &Path) -> Result<Kill> {
    let progress = || (checkpoints(&run_dir.join("models")), results(run_dir));
    loop {
        if let Some(status) = child.try_wait()? {
            if !status.success() {
                bail!(
                    "a run to be killed failed on its own ({status}); see its log in {}",
                    run_dir.display()
                );
            }
            let (c, r) = progress();
            return Ok(Kill {
                point,
                phase: "finished",
                checkpoints: c,
                results: r,
                finished: true,
                secs: 0.0,
            });
        }
        let (c, r) = progress();
        // Training is over once a result is written: a training point not reached by
        // then is taken in evaluation.
        let due = if point.training {
            (training_begun(&run_dir.join("models")) && c >= point.after) || r > 0
        } else {
            r >= point.after
        };
        if due {
            std::thread::sleep(delay);
            if child.try_wait()?.is_none() {
                let (c, r) = progress();
                // std's kill sends SIGKILL on Unix: no handler runs, nothing is flushed.
                child.kill().context("killing the run")?;
                child.wait()?;
                return Ok(Kill {
                    point,
                    phase: if r == 0 { "training" } else { "evaluation" },
                    checkpoints: c,
                    results: r,
                    finished: false,
                    secs: 0.0,
                });
            }
            continue;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Whether a training has begun: its checkpoint folder (`*.partial`) exists.
fn training_begun(models: &Path) -> bool {
    std::fs::read_dir(models).is_ok_and(|entries| {
        entries
            .filter_map(|e| e.ok())
            .any(|e| e.file_name().to_string_lossy().ends_with(".partial"))
    })
}

/// Object checkpoints written so far: model files in the models folder's
/// `*.partial` checkpoint folders.
fn checkpoints(models: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(models) else {
        return 0;
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .filter_map(|e| std::fs::read_dir(e.path()).ok())
        .flatten()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "tbsm"))
        .count()
}

/// Complete result lines in `out/episodes.jsonl`.
fn results(run_dir: &Path) -> usize {
    std::fs::read(run_dir.join("out/episodes.jsonl"))
        .map(|b| b.iter().filter(|&&c| c == b'\n').count())
        .unwrap_or(0)
}

/// The results in `out/episodes.jsonl`, in (experiment, condition, episode) order,
/// without their timings (wall and step times differ between any two runs).
fn episodes(out: &Path) -> Result<Vec<Value>> {
    let path = out.join("episodes.jsonl");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut episodes = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        // A line cut off by a kill is skipped by the run (and its episode re-run).
        let Ok(mut value) = serde_json::from_str::<Value>(line) else {
            continue;
        };
        let Some(map) = value.as_object_mut() else {
            bail!("{}:{}: not a JSON object", path.display(), i + 1);
        };
        map.retain(|key, _| !(key.ends_with("_secs") || key.contains("_ms_")));
        episodes.push(value);
    }
    episodes.sort_by_key(|e| {
        (
            e["experiment"].as_str().unwrap_or_default().to_owned(),
            e["condition"].as_str().unwrap_or_default().to_owned(),
            e["episode"].as_u64().unwrap_or_default(),
        )
    });
    Ok(episodes)
}

/// Each model file of `reference` and whether `resumed` has the same bytes.
fn compare_models(reference: &Path, resumed: &Path) -> Result<Vec<(String, bool)>> {
    let mut out = Vec::new();
    let mut names: Vec<String> = std::fs::read_dir(reference)
        .with_context(|| format!("reading {}", reference.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tbsm"))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!(
            "the uninterrupted run wrote no model file in {}",
            reference.display()
        );
    }
    for name in names {
        let a = std::fs::read(reference.join(&name))?;
        let same = std::fs::read(resumed.join(&name)).is_ok_and(|b| b == a);
        out.push((name, same));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kill_points_cover_both_phases_in_increasing_order() {
        let points = kill_points(10, 7, 10, 50);
        assert_eq!(points.len(), 10);
        let (training, evaluation): (Vec<&KillPoint>, Vec<&KillPoint>) =
            points.iter().partition(|p| p.training);
        assert_eq!((training.len(), evaluation.len()), (5, 5));
        for phase in [&training, &evaluation] {
            assert!(phase.windows(2).all(|w| w[0].after <= w[1].after));
        }
        assert!(training.iter().all(|p| p.after < 10));
        assert!(evaluation
            .iter()
            .all(|p| p.after < 50 && (0.0..1.0).contains(&p.fraction)));
        assert_eq!(
            format!("{points:?}"),
            format!("{:?}", kill_points(10, 7, 10, 50))
        );
    }
}
