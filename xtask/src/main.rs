//! `cargo xtask`: the project's task runner (benchmarks, replays, experiment runs).

mod bench_env;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "cargo xtask", about = "Thousand-brains system tasks")]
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
}

fn main() -> Result<()> {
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
    }
}
