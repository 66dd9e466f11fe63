//! `cargo xtask run-benchmark [CONFIG...]`: trains and evaluates each experiment,
//! appending per-episode results to `OUT/episodes.jsonl` (a killed run resumes), then
//! writes `OUT/summary.md`, `OUT/summary.json` and PNG plots.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use orchestrator::config::{BackendKind, ExperimentConfig};
use orchestrator::run::{run_experiment_in, Progress, RunPaths, RunScope, Stage};

/// The folder that relative defaults (`configs/`, `models/`, `out/`, `target/tbs-assets`,
/// `../shared/ycb`) resolve against: the workspace root found from the current
/// directory, else the current directory itself; never the tree the binary was built
/// in (issue 22 item 7).
pub fn workspace_root() -> PathBuf {
    let here = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
    find_root(&here)
}

/// The nearest folder at or above `start` holding a `Cargo.toml` with a `[workspace]`
/// table and a `configs/` folder; `start` when there is none.
fn find_root(start: &Path) -> PathBuf {
    start
        .ancestors()
        .find(|dir| {
            dir.join("configs").is_dir()
                && std::fs::read_to_string(dir.join("Cargo.toml"))
                    .is_ok_and(|text| text.lines().any(|l| l.trim() == "[workspace]"))
        })
        .unwrap_or(start)
        .to_owned()
}

/// A config name (`quick`) or path (`configs/quick.toml`).
pub fn config_path(name: &str) -> PathBuf {
    let as_path = PathBuf::from(name);
    if as_path.extension().is_some_and(|e| e == "toml") || as_path.components().count() > 1 {
        return as_path;
    }
    workspace_root()
        .join("configs")
        .join(format!("{name}.toml"))
}

/// A bar whose time left is [`mean_eta`] from position `start` (where this run began).
fn bar_style(start: u64) -> ProgressStyle {
    ProgressStyle::with_template(
        "{prefix:>28} [{bar:30}] {pos}/{len} {msg} ({elapsed}, {left} left)",
    )
    .expect("valid template")
    .with_key(
        "left",
        move |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
            let left = mean_eta(
                state.elapsed(),
                state.pos().saturating_sub(start),
                state.len().unwrap_or(0).saturating_sub(state.pos()),
            );
            let _ = match left {
                Some(left) => write!(w, "{}", indicatif::HumanDuration(left)),
                None => write!(w, "?"),
            };
        },
    )
    .progress_chars("=> ")
}

/// The time left at this run's mean rate so far: `elapsed x remaining / done` (`None`
/// before the first item is done). Objects differ several-fold in training cost and
/// finish two at a time, so indicatif's recent-rate estimate swung between 3 and 16
/// minutes from one object to the next.
fn mean_eta(
    elapsed: std::time::Duration,
    done: u64,
    remaining: u64,
) -> Option<std::time::Duration> {
    (done > 0).then(|| elapsed.mul_f64(remaining as f64 / done as f64))
}

#[derive(Debug, clap::Args)]
pub struct Options {
    /// Config names (`quick`) or paths; default `quick`.
    pub configs: Vec<String>,
    /// YCB directory (official google_16k layout); default ../shared/ycb if present.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Results folder (default out/benchmark).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Converted-asset cache (default target/tbs-assets).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Trained-model cache (default models/).
    #[arg(long)]
    pub models_dir: Option<PathBuf>,
    /// Also write the run's observations as a stream (STREAM.md) for `replay`.
    #[arg(long, value_name = "STREAM.jsonl")]
    pub record: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run only shard I of N (`I/N`, 0 <= I < N): the objects and the episodes whose
    /// index is congruent to I mod N; episodes go to OUT/episodes.shard-I-of-N.jsonl,
    /// and `cargo xtask merge OUT` assembles the run. `slurm` takes I and N from the
    /// Slurm array task (SLURM_ARRAY_TASK_ID minus SLURM_ARRAY_TASK_MIN, and
    /// SLURM_ARRAY_TASK_COUNT).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// The environment backend, overriding each config's `[environment] backend`:
    /// `mujoco` or `raycast`.
    #[arg(long, value_name = "NAME")]
    pub backend: Option<String>,
    /// The backend the models are trained on, when it is not the evaluation's (e.g.
    /// `--backend raycast --train-backend mujoco`: MuJoCo-trained models evaluated on
    /// ray-cast images), overriding `[environment] train_backend`.
    #[arg(long, value_name = "NAME")]
    pub train_backend: Option<String>,
    /// Run only one stage: `train` (the models; a shard's object checkpoints) or
    /// `evaluate` (on models trained before; without `--shard` it writes the report, as
    /// a whole run does). Default: both.
    #[arg(long, value_enum)]
    pub stage: Option<StageArg>,
    /// Continual conditions (`continual = { every = K }`) evaluate after every K-th
    /// task (and the last) instead of the config's K: a quicker look at the curve. Use
    /// another --out than the full run's.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub tasks: Option<u64>,
    /// Train for and evaluate only these conditions (`[[evaluation]] name`s of the one
    /// config given, comma-separated), in the whole run's results folder: a part of the
    /// run, like a shard, so it writes no summary; `cargo xtask report CONFIG --out OUT`
    /// reports on what is finished, and a run without --conditions resumes the rest and
    /// writes the run's report.
    #[arg(long, value_name = "NAME,...", value_delimiter = ',')]
    pub conditions: Option<Vec<String>>,
}

/// `--stage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StageArg {
    /// Training only.
    Train,
    /// Evaluation only.
    Evaluate,
}

/// The default paths: YCB from `--ycb-dir` or `../shared/ycb`, assets in
/// `target/tbs-assets`, models in `models/`, results in `out/benchmark`.
pub fn default_paths(ycb_dir: Option<PathBuf>) -> RunPaths {
    let root = workspace_root();
    let default_ycb = root.join("../shared/ycb");
    RunPaths {
        // Replaced per config by the runs that render (merge and slurm render nothing).
        backend: std::sync::Arc::new(env_raycast::RaycastBackend),
        train_backend: None,
        ycb_dir: ycb_dir.or_else(|| default_ycb.is_dir().then_some(default_ycb)),
        cache_dir: std::env::var_os("TBS_CACHE_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| root.join("target").join("tbs-assets")),
        models_dir: root.join("models"),
        out_dir: root.join("out").join("benchmark"),
        record: None,
    }
}

/// The environment backend of `kind` (an error names the feature a build without it
/// lacks).
pub fn backend(kind: BackendKind) -> Result<std::sync::Arc<dyn environment::Backend>> {
    Ok(orchestrator::backends::backend(kind)?)
}

/// `--tasks K`: every continual condition of `config` evaluates after every K-th task;
/// an error when it has none.
pub fn override_task_stride(config: &mut ExperimentConfig, every: usize) -> Result<()> {
    let mut any = false;
    for eval in &mut config.evaluation {
        if let Some(continual) = &mut eval.continual {
            continual.every = every;
            any = true;
        }
    }
    anyhow::ensure!(
        any,
        "--tasks {every}: experiment '{}' has no continual condition (`continual = {{ every = K }}` in an [[evaluation]] table)",
        config.name
    );
    Ok(())
}

/// `--backend` and `--train-backend` over `config`'s `[environment]`; a training
/// backend equal to the evaluation's is left out (the same run as without it).
pub fn override_backends(
    config: &mut ExperimentConfig,
    backend: Option<&str>,
    train_backend: Option<&str>,
) -> Result<()> {
    let env = &mut config.environment;
    if let Some(kind) = backend_option(backend)? {
        env.backend = kind;
    }
    if let Some(name) = train_backend {
        let kind =
            BackendKind::parse(name).map_err(|e| anyhow::anyhow!("--train-backend {name}: {e}"))?;
        env.train_backend = Some(kind);
    }
    if env.train_backend == Some(env.backend) {
        env.train_backend = None;
    }
    Ok(())
}

/// `--backend NAME`, parsed (an error names the allowed values).
pub fn backend_option(name: Option<&str>) -> Result<Option<BackendKind>> {
    name.map(|n| BackendKind::parse(n).map_err(|e| anyhow::anyhow!("--backend {n}: {e}")))
        .transpose()
}

/// The configs named on the command line (default `quick`), loaded and validated.
fn load_configs(names: &[String]) -> Result<Vec<ExperimentConfig>> {
    let quick = ["quick".to_string()];
    let names = if names.is_empty() { &quick[..] } else { names };
    names
        .iter()
        .map(|name| {
            let path = config_path(name);
            ExperimentConfig::load(&path).with_context(|| format!("loading config '{name}'"))
        })
        .collect()
}

pub fn run(options: Options) -> Result<()> {
    let commit = crate::report::commit_now();
    if let Some(threads) = options.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()?;
    }
    let scope = scope_of(&options)?;
    let mut loaded = load_configs(&options.configs)?;
    if scope.conditions.is_some() && loaded.len() != 1 {
        bail!("--conditions names the conditions of one config: give exactly one");
    }
    for config in &mut loaded {
        override_backends(
            config,
            options.backend.as_deref(),
            options.train_backend.as_deref(),
        )?;
        if let Some(every) = options.tasks {
            override_task_stride(config, every as usize)?;
        }
    }
    let configs = options.configs.clone();
    let paths = run_paths(options, loaded.len())?;
    let bars = Bars::new();
    let mut summaries = Vec::new();
    let mut episodes = Vec::new();
    let default_names = ["quick".to_string()];
    let names = if configs.is_empty() {
        &default_names[..]
    } else {
        &configs[..]
    };
    for (config, arg) in loaded.iter().zip(names) {
        let paths = RunPaths {
            backend: backend(config.environment.backend)
                .with_context(|| format!("experiment '{}'", config.name))?,
            train_backend: (config.environment.train_backend.map(backend).transpose())
                .with_context(|| format!("experiment '{}'", config.name))?,
            ..paths.clone()
        };
        let (train_bar, eval_bar) = (Mutex::new(None), Mutex::new(None));
        let progress = |event| bars.show(&config.name, &train_bar, &eval_bar, event);
        crate::rss::reset_peak();
        let mut outcome = run_experiment_in(config, &paths, scope.clone(), &progress)
            .with_context(|| {
                format!(
                    "running experiment '{}' of {}",
                    config.name,
                    config_path(arg).display()
                )
            })?;
        if let Some(bar) = eval_bar.lock().expect("progress lock").take() {
            bar.finish();
        }
        let peak = crate::rss::peak_mib();
        for summary in &mut outcome.summaries {
            summary.peak_rss_mib = peak;
        }
        summaries.extend(outcome.summaries);
        episodes.extend(outcome.episodes);
    }
    if scope.shard.is_some() || scope.stage == Stage::Train || scope.conditions.is_some() {
        // A part of a run: the report is the merge's (or the whole run's) to write.
        say_part_done(&scope, episodes.len(), &paths.out_dir);
        return Ok(());
    }
    crate::report::write_all(&paths.out_dir, &summaries, &episodes, &commit)?;
    Ok(())
}

/// `--shard` and `--stage`.
fn scope_of(options: &Options) -> Result<RunScope> {
    if options.conditions.is_some() && options.shard.is_some() {
        bail!(
            "--conditions cannot be combined with --shard: the merge of a sharded run needs \
             every condition's episodes"
        );
    }
    Ok(RunScope {
        shard: (options.shard.as_deref())
            .map(orchestrator::shard::Shard::parse)
            .transpose()?,
        stage: match options.stage {
            None => Stage::All,
            Some(StageArg::Train) => Stage::Train,
            Some(StageArg::Evaluate) => Stage::Evaluate,
        },
        conditions: options.conditions.clone(),
    })
}

/// What a run of part of an experiment (a shard, a stage) did.
fn say_part_done(scope: &RunScope, episodes: usize, out: &Path) {
    let what = match (scope.shard, &scope.conditions) {
        (Some(shard), _) => format!("shard {shard}"),
        (None, Some(names)) => format!("condition(s) {}", names.join(", ")),
        (None, None) => "this stage".to_owned(),
    };
    let stage = match scope.stage {
        Stage::Train => "trained",
        _ => "evaluated",
    };
    let merge = match scope.shard {
        Some(_) => {
            "; when every shard has finished, `cargo xtask merge OUT` writes the run's report"
        }
        None if scope.conditions.is_some() => {
            "; `cargo xtask report CONFIG --out OUT` reports on the finished episodes, and a \
             run without --conditions evaluates the rest and writes the run's report"
        }
        None => "",
    };
    eprintln!(
        "{what} {stage}: {episodes} episodes in {}{merge}",
        out.display()
    );
}

/// The run's paths from the options and the defaults, checked before any work (the
/// `--record` target, the YCB folder).
fn run_paths(options: Options, configs: usize) -> Result<RunPaths> {
    let root = workspace_root();
    if options.record.is_some() && configs != 1 {
        bail!("--record writes one stream: give exactly one config");
    }
    if let Some(record) = &options.record {
        safe_write::check_target(record)
            .with_context(|| format!("--record {}", record.display()))?;
    }
    let defaults = default_paths(options.ycb_dir);
    let paths = RunPaths {
        cache_dir: options.cache_dir.unwrap_or(defaults.cache_dir.clone()),
        models_dir: options.models_dir.unwrap_or(defaults.models_dir.clone()),
        out_dir: options
            .out
            .unwrap_or_else(|| root.join("out").join("benchmark")),
        record: options.record,
        ..defaults
    };
    if let Some(dir) = &paths.ycb_dir {
        if !dir.is_dir() {
            bail!("--ycb-dir {} is not a directory", dir.display());
        }
    }
    Ok(paths)
}

/// The progress display: bars on a terminal, plain lines otherwise (a log file, CI),
/// where the bars would draw nothing.
struct Bars {
    multi: MultiProgress,
    plain: bool,
    /// Where each bar (by prefix) began in this run.
    starts: Mutex<std::collections::HashMap<String, u64>>,
}

impl Bars {
    fn new() -> Self {
        Self {
            multi: MultiProgress::new(),
            plain: !std::io::stderr().is_terminal(),
            starts: Mutex::new(std::collections::HashMap::new()),
        }
    }

    fn say(&self, line: String) {
        if self.plain {
            eprintln!("{line}");
        } else {
            let _ = self.multi.println(line);
        }
    }

    /// Without a terminal, one line for `bar`'s progress.
    fn plain_progress(&self, bar: &ProgressBar, what: &str) {
        if !self.plain {
            return;
        }
        let start = (self.starts.lock().expect("progress lock"))
            .get(&bar.prefix())
            .copied()
            .unwrap_or(0);
        let (position, length) = (bar.position(), bar.length().unwrap_or(0));
        let eta = mean_eta(
            bar.elapsed(),
            position.saturating_sub(start),
            length.saturating_sub(position),
        )
        .map(|d| d.as_secs_f64());
        let left = match eta {
            None => String::new(),
            Some(_) if position >= length => String::new(),
            Some(eta) if eta >= 90.0 => format!(", about {:.0} min left", eta / 60.0),
            Some(eta) => format!(", about {eta:.0} s left"),
        };
        eprintln!(
            "{}: {}/{} {what} ({:.0} s{left})",
            bar.prefix().trim(),
            bar.position(),
            bar.length().unwrap_or(0),
            bar.elapsed().as_secs_f64()
        );
    }

    /// A bar of `len` items, `done` of them done by an earlier run (the time left counts
    /// only this run's).
    fn new_bar(
        &self,
        len: usize,
        done: usize,
        prefix: String,
        message: &'static str,
    ) -> ProgressBar {
        let bar = self.multi.add(ProgressBar::new(len as u64));
        bar.set_style(bar_style(done as u64));
        bar.set_position(done as u64);
        (self.starts.lock().expect("progress lock")).insert(prefix.clone(), done as u64);
        bar.set_prefix(prefix);
        bar.set_message(message);
        bar
    }

    /// Shows one progress event of experiment `name`.
    fn show(
        &self,
        name: &str,
        train_bar: &Mutex<Option<ProgressBar>>,
        eval_bar: &Mutex<Option<ProgressBar>>,
        event: Progress,
    ) {
        match event {
            Progress::TrainingStarted { objects, done } => {
                let bar = self.new_bar(objects, done, format!("{name}: training"), "objects");
                if done > 0 {
                    self.say(format!(
                        "{name}: {done} of {objects} objects already trained by an earlier run"
                    ));
                }
                *train_bar.lock().expect("progress lock") = Some(bar);
            }
            Progress::ObjectTrained => {
                if let Some(bar) = &*train_bar.lock().expect("progress lock") {
                    bar.inc(1);
                    self.plain_progress(bar, "objects trained");
                }
            }
            Progress::ModelsCached { path } => {
                self.say(format!("{name}: models from {}", path.display()));
            }
            Progress::ConditionStarted {
                name: condition,
                episodes,
                done,
            } => {
                if let Some(bar) = train_bar.lock().expect("progress lock").take() {
                    bar.finish();
                }
                let bar = self.new_bar(episodes, done, condition, "episodes");
                *eval_bar.lock().expect("progress lock") = Some(bar);
            }
            Progress::EpisodeFinished(result) => {
                if let Some(bar) = &*eval_bar.lock().expect("progress lock") {
                    bar.inc(1);
                    let outcome = format!(
                        "{} -> {} ({}, {} steps)",
                        result.object,
                        result.detected_object.as_deref().unwrap_or("-"),
                        result.performance.as_str(),
                        result.matching_steps
                    );
                    self.plain_progress(bar, &format!("episodes, last {outcome}"));
                    bar.set_message(outcome);
                }
            }
        }
    }
}

/// `cargo xtask report [CONFIG...] [--out DIR]`: the summary table and plots of the
/// episodes a run has finished so far, written to `OUT/interim/` (the run's own
/// `OUT/summary.*` are left to the run).
pub fn interim_report(configs: &[String], out: Option<PathBuf>) -> Result<()> {
    let out = out.unwrap_or_else(|| workspace_root().join("out").join("benchmark"));
    let mut summaries = Vec::new();
    let mut episodes = Vec::new();
    for config in load_configs(configs)? {
        let name = &config.name;
        let (s, e) = orchestrator::run::interim_summaries(&config, &out)
            .with_context(|| format!("reading the results of '{name}' in {}", out.display()))?;
        if s.is_empty() {
            eprintln!("{name}: no finished episodes in {}", out.display());
        }
        summaries.extend(s);
        episodes.extend(e);
    }
    let dir = out.join("interim");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::report::write_all(&dir, &summaries, &episodes, &crate::report::commit_now())?;
    eprintln!("interim report in {}", dir.display());
    Ok(())
}

#[cfg(test)]
mod eta_tests {
    use super::mean_eta;
    use std::time::Duration;

    #[test]
    fn the_time_left_is_at_the_mean_rate_of_this_run() {
        assert_eq!(mean_eta(Duration::from_secs(10), 0, 5), None);
        // 4 done in 100 s, 6 left: 150 s, however unevenly the 4 arrived.
        assert_eq!(
            mean_eta(Duration::from_secs(100), 4, 6),
            Some(Duration::from_secs(150))
        );
        assert_eq!(
            mean_eta(Duration::from_secs(100), 4, 0),
            Some(Duration::ZERO)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 22 item 7: defaults resolve against the workspace found from the current
    /// directory, or the current directory, not the build tree.
    #[test]
    fn the_root_is_found_from_the_current_directory() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("checkout");
        std::fs::create_dir_all(root.join("configs")).unwrap();
        std::fs::create_dir_all(root.join("crates/a/src")).unwrap();
        std::fs::write(root.join("Cargo.toml"), "[workspace]\nmembers = []\n").unwrap();
        std::fs::write(
            root.join("crates/a/Cargo.toml"),
            "[package]\nname = \"a\"\n",
        )
        .unwrap();
        assert_eq!(find_root(&root.join("crates/a/src")), root);
        assert_eq!(find_root(&root), root);
        let elsewhere = dir.path().join("elsewhere");
        std::fs::create_dir_all(&elsewhere).unwrap();
        assert_eq!(find_root(&elsewhere), elsewhere);
    }

    #[derive(Debug, clap::Parser)]
    struct Cli {
        #[command(flatten)]
        options: Options,
    }

    fn parse(args: &[&str]) -> Options {
        <Cli as clap::Parser>::try_parse_from(
            std::iter::once("run-benchmark").chain(args.iter().copied()),
        )
        .unwrap()
        .options
    }

    /// `--conditions a,b` takes one comma-separated value (a config name after it stays a
    /// config), and is refused with `--shard`, whose merge needs every condition.
    #[test]
    fn conditions_are_one_list_and_not_a_shard() {
        let options = parse(&["--conditions", "a,b", "paper_fig7_fewshot"]);
        assert_eq!(options.configs, ["paper_fig7_fewshot"]);
        assert_eq!(
            options.conditions,
            Some(vec!["a".to_owned(), "b".to_owned()])
        );
        assert_eq!(scope_of(&options).unwrap().conditions, options.conditions);
        let sharded = parse(&["x", "--conditions", "a", "--shard", "0/2"]);
        let err = scope_of(&sharded).unwrap_err();
        assert!(
            err.to_string()
                .contains("--conditions cannot be combined with --shard"),
            "{err}"
        );
    }
}
