//! `cargo xtask merge OUT`: the shards of a sharded run (`run-benchmark --shard I/N`)
//! merged into the results of one run: the model files from every object's checkpoints,
//! `OUT/episodes.jsonl` in canonical order, and the usual summaries and plots.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

#[derive(Debug, clap::Args)]
pub struct Options {
    /// The results folder the shards wrote to (their `--out`).
    pub out: PathBuf,
    /// Only these experiments (config names); default: every experiment with shards in
    /// OUT.
    #[arg(long = "experiment", value_name = "NAME")]
    pub experiments: Vec<String>,
    /// YCB directory the shards used; default ../shared/ycb if present.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Converted-asset cache the shards used (default target/tbs-assets).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Trained-model cache the shards used (default models/).
    #[arg(long)]
    pub models_dir: Option<PathBuf>,
}

pub fn run(options: Options) -> Result<()> {
    let commit = crate::report::commit_now();
    let defaults = crate::run_benchmark::default_paths(options.ycb_dir);
    let paths = orchestrator::run::RunPaths {
        cache_dir: options.cache_dir.unwrap_or(defaults.cache_dir.clone()),
        models_dir: options.models_dir.unwrap_or(defaults.models_dir.clone()),
        out_dir: options.out.clone(),
        ..defaults
    };
    if !paths.out_dir.is_dir() {
        bail!("merge: {} is not a results folder", paths.out_dir.display());
    }
    let experiments = if options.experiments.is_empty() {
        orchestrator::merge::sharded_experiments(&paths.out_dir)?
    } else {
        options.experiments
    };
    if experiments.is_empty() {
        bail!(
            "merge: {} holds no shards (no NAME.shard-I-of-N.config.json): nothing to merge",
            paths.out_dir.display()
        );
    }
    let (mut summaries, mut episodes) = (Vec::new(), Vec::new());
    for name in &experiments {
        let outcome = orchestrator::merge::merge_experiment(name, &paths).with_context(|| {
            format!(
                "merging the shards of '{name}' in {}",
                paths.out_dir.display()
            )
        })?;
        eprintln!(
            "{name}: merged {} episodes into {}",
            outcome.episodes.len(),
            paths.out_dir.join("episodes.jsonl").display()
        );
        summaries.extend(outcome.summaries);
        episodes.extend(outcome.episodes);
    }
    crate::report::write_all(&paths.out_dir, &summaries, &episodes, &commit)
}
