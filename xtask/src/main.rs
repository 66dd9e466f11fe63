//! `cargo xtask`: the project's task runner (benchmarks, replays, experiment runs).

mod bench_env;
mod replay_table;
mod report;
mod run_benchmark;
mod run_episode;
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
    /// view finder) on one core.
    BenchEnv {
        /// YCB directory (official google_16k layout); default: the built-in objects.
        #[arg(long)]
        ycb_dir: Option<PathBuf>,
        /// Object to place.
        #[arg(long, default_value = "mug")]
        object: String,
        /// Steps to time.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Cache directory for converted assets (default: target/tbs-assets).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
    },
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
    RunEpisode {
        /// Config name or path (default `quick`).
        #[arg(long, default_value = "quick")]
        config: String,
        /// Evaluation condition name (default: the first).
        #[arg(long)]
        condition: Option<String>,
        /// Object to evaluate.
        #[arg(long)]
        object: String,
        /// Rotation as Euler "xyz" degrees, e.g. `--rotation 19,339,301`.
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            default_value = "0,0,0"
        )]
        rotation: Vec<f64>,
        /// Use the seed of this global episode index (reproduces that episode of a
        /// run-benchmark run with the same object and rotation).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// YCB directory; default ../shared/ycb if present.
        #[arg(long)]
        ycb_dir: Option<PathBuf>,
        /// Output folder (default out/episodes).
        #[arg(long)]
        out: Option<PathBuf>,
    },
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
    KillSoak {
        /// Config name or path (default `quick`).
        #[arg(long, default_value = "quick")]
        config: String,
        /// Kills (half in training, half in evaluation).
        #[arg(long, default_value_t = 10)]
        kills: usize,
        /// Seed of the kill points.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scratch folder, cleared first (default target/kill-soak/CONFIG-seedN).
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Worker threads of each run (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// YCB directory; default ../shared/ycb if present.
        #[arg(long)]
        ycb_dir: Option<PathBuf>,
        /// Converted-asset cache (default target/tbs-assets).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
    },
    /// Check the code map of docs/ARCHITECTURE.md: forbidden dependency edges, `unsafe`
    /// outside the MuJoCo crates, crates missing from the map. Run by `cargo test`.
    Tidy,
    /// Train and evaluate experiments (configs/NAME.toml), writing OUT/episodes.jsonl,
    /// OUT/summary.md, OUT/summary.json and plots. A killed run resumes.
    RunBenchmark {
        /// Config names (`quick`) or paths; default `quick`.
        configs: Vec<String>,
        /// YCB directory (official google_16k layout); default ../shared/ycb if present.
        #[arg(long)]
        ycb_dir: Option<PathBuf>,
        /// Results folder (default out/benchmark).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Converted-asset cache (default target/tbs-assets).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
        /// Trained-model cache (default models/).
        #[arg(long)]
        models_dir: Option<PathBuf>,
        /// Also write the run's observations as a stream (STREAM.md) for `replay`.
        #[arg(long, value_name = "STREAM.jsonl")]
        record: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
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
        Command::BenchEnv {
            ycb_dir,
            object,
            steps,
            cache_dir,
        } => bench_env::run(ycb_dir, &object, steps, cache_dir),
        Command::RunEpisode {
            config,
            condition,
            object,
            rotation,
            episode,
            ycb_dir,
            out,
        } => run_episode::run(run_episode::Options {
            config,
            condition,
            object,
            rotation,
            episode,
            ycb_dir,
            out,
        }),
        Command::Replay {
            stream,
            json,
            overrides,
        } => replay(&stream, json.as_deref(), &overrides),
        Command::Report { configs, out } => run_benchmark::interim_report(&configs, out),
        Command::Tidy => tidy::run(&run_benchmark::workspace_root()),
        Command::KillSoak {
            config,
            kills,
            seed,
            dir,
            threads,
            ycb_dir,
            cache_dir,
        } => soak::run(soak::Options {
            config,
            kills,
            seed,
            dir,
            threads,
            ycb_dir,
            cache_dir,
        }),
        Command::RunBenchmark {
            configs,
            ycb_dir,
            out,
            cache_dir,
            models_dir,
            record,
            threads,
        } => {
            if let Some(threads) = threads {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build_global()?;
            }
            run_benchmark::run(run_benchmark::Options {
                configs,
                ycb_dir,
                out,
                cache_dir,
                models_dir,
                record,
            })
        }
    }
}

fn replay(
    stream: &std::path::Path,
    json: Option<&std::path::Path>,
    overrides: &[String],
) -> Result<()> {
    use anyhow::Context;
    let mut options = learning_module::replay::ReplayOptions::default();
    for assignment in overrides {
        options.set(assignment).map_err(anyhow::Error::msg)?;
    }
    if let Some(path) = json {
        safe_write::check_target(path).with_context(|| format!("--json {}", path.display()))?;
    }
    let report = learning_module::replay::run(stream, &options)
        .with_context(|| format!("replaying {}", stream.display()))?;
    replay_table::print(&report, &mut std::io::stdout().lock())?;
    if let Some(path) = json {
        let bytes = serde_json::to_vec_pretty(&report).context("serialising the replay report")?;
        safe_write::write_atomic(path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
