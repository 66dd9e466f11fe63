//! `cargo xtask`: the project's task runner (benchmarks, replays, experiment runs).

mod bench_env;
mod merge;
mod model_info;
mod paper_report;
mod replay_table;
mod report;
mod rss;
mod run_benchmark;
mod run_episode;
mod scaling;
mod slurm;
mod soak;
mod tidy;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "cargo xtask",
    about = "Thousand-brains system tasks",
    after_help = "Relative defaults (configs/, models/, out/, target/tbs-assets, ../shared/ycb) \
                  resolve against the workspace root found from the current directory (the \
                  nearest folder above it with a [workspace] Cargo.toml and configs/), else \
                  against the current directory."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Measure environment steps per second (distant agent: turn + render patch and
    /// view finder), on one environment or several side by side.
    BenchEnv(bench_env::Options),
    /// Replay a recorded observation stream (STREAM.md) through the learning module
    /// alone: train on its training lines, evaluate its episodes, print the report.
    Replay {
        /// The stream (.jsonl).
        stream: PathBuf,
        /// Also write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Override a header config value, e.g. `--set lm.max_nneighbors=5`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Run one evaluation episode (training first if the models are not cached) and
    /// plot its evidence and sensor path.
    RunEpisode(run_episode::Options),
    /// Report on the episodes a run has finished so far (a run still going, or killed):
    /// the summary table, OUT/interim/summary.{md,json} and the plots.
    Report {
        /// Config names (`quick`) or paths; default `quick`.
        configs: Vec<String>,
        /// The run's results folder (default out/benchmark).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run an experiment uninterrupted, then again killed by SIGKILL at seeded points of
    /// its training and evaluation and resumed each time; check that the resumed run's
    /// episodes and model files equal the uninterrupted run's. Writes DIR/soak.json.
    KillSoak(soak::Options),
    /// What model files hold: objects, points per object, values per point, file size and
    /// the parameter count by the paper's definition (ALGORITHM.md 8.10).
    ModelInfo(model_info::Options),
    /// The paper's experiments beside ours: OUT/PAPER.md (one table per figure: the
    /// paper's number, ours and the difference) and the figure PNGs, from the runs of
    /// every `paper_*` config in RUNS/NAME, finished or not.
    PaperReport(paper_report::Options),
    /// How the learning module's step grows with objects, points per object and voting
    /// LMs (synthetic memory, one thread): the fitted exponents, OUT/scaling.json and a
    /// log-log OUT/scaling.png.
    Scaling(scaling::Options),
    /// Check the code map of docs/ARCHITECTURE.md: forbidden dependency edges, `unsafe`
    /// outside the MuJoCo crates, crates missing from the map. Run by `cargo test`.
    Tidy,
    /// Train and evaluate experiments (configs/NAME.toml), writing OUT/episodes.jsonl,
    /// OUT/summary.md, OUT/summary.json and plots. A killed run resumes.
    RunBenchmark(run_benchmark::Options),
    /// Merge the shards of a sharded run (`run-benchmark --shard I/N`) in OUT: the model
    /// files from the objects' checkpoints, OUT/episodes.jsonl in canonical order, and the
    /// run's summaries and plots. Refuses, naming it, when anything is missing.
    Merge(merge::Options),
    /// Run an experiment on a Slurm cluster as job arrays (`submit`), and follow it
    /// (`status`).
    #[command(subcommand)]
    Slurm(slurm::SlurmCommand),
}

fn main() -> Result<()> {
    // Mesa's llvmpipe renders a 64x64 image fastest on the calling thread (a rasteriser
    // thread costs more in hand-offs than it saves); our parallelism is one environment
    // per worker instead.
    if std::env::var_os("LP_NUM_THREADS").is_none() {
        std::env::set_var("LP_NUM_THREADS", "0");
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::BenchEnv(options) => bench_env::run(options),
        Command::ModelInfo(options) => model_info::run(options),
        Command::PaperReport(options) => paper_report::run(options),
        Command::Scaling(options) => scaling::run(options),
        Command::RunEpisode(options) => run_episode::run(options),
        Command::Replay {
            stream,
            json,
            overrides,
        } => replay(&stream, json.as_deref(), &overrides),
        Command::Report { configs, out } => run_benchmark::interim_report(&configs, out),
        Command::Tidy => tidy::run(&run_benchmark::workspace_root()),
        Command::KillSoak(options) => soak::run(options),
        Command::RunBenchmark(options) => run_benchmark::run(options),
        Command::Merge(options) => merge::run(options),
        Command::Slurm(command) => slurm::run(command),
    }
}

fn replay(
    stream: &std::path::Path,
    json: Option<&std::path::Path>,
    overrides: &[String],
) -> Result<()> {
    use anyhow::Context;
    let mut options = orchestrator::replay::ReplayOptions::default();
    for assignment in overrides {
        options.set(assignment).map_err(anyhow::Error::msg)?;
    }
    if let Some(path) = json {
        safe_write::check_target(path).with_context(|| format!("--json {}", path.display()))?;
    }
    let report = orchestrator::replay::run(stream, &options)
        .with_context(|| format!("replaying {}", stream.display()))?;
    replay_table::print(&report, &mut std::io::stdout().lock())?;
    if let Some(path) = json {
        let bytes = serde_json::to_vec_pretty(&report).context("serialising the replay report")?;
        safe_write::write_atomic(path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
