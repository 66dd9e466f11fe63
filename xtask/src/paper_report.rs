//! `cargo xtask paper-report`: the paper's experiments beside ours (`PAPER.md` and its
//! plots), from the runs of every `paper_*` config, finished or not.

use std::path::PathBuf;

use anyhow::{Context, Result};
use learning_module::ModelStore;

use crate::model_info::Counts;
use crate::run_benchmark::workspace_root;

/// `cargo xtask paper-report` options.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// The folder holding each experiment's results folder as RUNS/NAME (what
    /// `cargo xtask run-benchmark NAME --out RUNS/NAME` writes); default out/.
    #[arg(long, value_name = "RUNS")]
    pub runs: Option<PathBuf>,
    /// Where PAPER.md and the plots go; default out/paper.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The paper_fig3 (distant-agent, 77-object) model file, for the parameter count.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
}

pub fn run(options: Options) -> Result<()> {
    let root = workspace_root();
    let runs = options.runs.unwrap_or_else(|| root.join("out"));
    let out = options
        .out
        .unwrap_or_else(|| root.join("out").join("paper"));
    let parameters = match &options.model {
        Some(path) => {
            let store = ModelStore::load(path)?;
            let c = Counts::of(store.models());
            Some(format!(
                "{} ({:.2} M) for {} objects and {} points, counted as the paper does (31 values per point, 26 per object), from {}",
                c.paper_parameters,
                c.paper_parameters as f64 / 1e6,
                c.objects,
                c.points,
                path.display()
            ))
        }
        None => None,
    };
    let md = orchestrator::paper::write_report(&runs, &out, parameters.as_deref())
        .with_context(|| format!("writing the paper report from {}", runs.display()))?;
    println!("{md}");
    eprintln!("paper report in {}", out.join("PAPER.md").display());
    Ok(())
}
