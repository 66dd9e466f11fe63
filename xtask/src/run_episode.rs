//! `cargo xtask run-episode`: one evaluation episode of a config's condition on one
//! object at one rotation, with its evidence and path plots.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use orchestrator::report::{plot_evidence, plot_path};
use orchestrator::run::{run_single_episode, Progress, RunPaths};

use crate::run_benchmark::{config_path, default_paths};

#[derive(Debug, clap::Args)]
pub struct Options {
    /// Config name or path (default `quick`).
    #[arg(long, default_value = "quick")]
    pub config: String,
    /// Evaluation condition name (default: the first).
    #[arg(long)]
    pub condition: Option<String>,
    /// Object to evaluate.
    #[arg(long)]
    pub object: String,
    /// Rotation as Euler "xyz" degrees, e.g. `--rotation 19,339,301`.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0,0,0"
    )]
    pub rotation: Vec<f64>,
    /// Use the seed of this global episode index (reproduces that episode of a
    /// run-benchmark run with the same object and rotation).
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// YCB directory; default ../shared/ycb if present.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Output folder (default out/episodes).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The environment backend (`mujoco` or `raycast`), overriding the config's.
    #[arg(long, value_name = "NAME")]
    pub backend: Option<String>,
}

pub fn run(options: Options) -> Result<()> {
    let path = config_path(&options.config);
    let mut config = orchestrator::config::ExperimentConfig::load(&path)
        .with_context(|| format!("loading config '{}'", options.config))?;
    crate::run_benchmark::override_backends(&mut config, options.backend.as_deref(), None)?;
    let condition = match &options.condition {
        None => 0,
        Some(name) => config
            .evaluation
            .iter()
            .position(|e| &e.name == name)
            .with_context(|| {
                let names: Vec<&str> = config.evaluation.iter().map(|e| e.name.as_str()).collect();
                format!(
                    "no condition '{name}' in {}; it has {}",
                    path.display(),
                    names.join(", ")
                )
            })?,
    };
    let rotation: [f64; 3] = match options.rotation.as_slice() {
        [x, y, z] => [*x, *y, *z],
        other => bail!("--rotation takes three Euler xyz angles in degrees, got {other:?}"),
    };
    let root = crate::run_benchmark::workspace_root();
    let out = options
        .out
        .unwrap_or_else(|| root.join("out").join("episodes"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let paths = RunPaths {
        out_dir: out.clone(),
        backend: crate::run_benchmark::backend(config.environment.backend)?,
        train_backend: (config.environment.train_backend)
            .map(crate::run_benchmark::backend)
            .transpose()?,
        ..default_paths(options.ycb_dir)
    };
    let progress = |event: Progress| {
        if let Progress::TrainingStarted { objects, done } = event {
            eprintln!(
                "training {} of {objects} objects (cached for later runs)...",
                objects - done
            );
        }
    };
    let result = run_single_episode(
        &config,
        &paths,
        condition,
        &options.object,
        rotation,
        options.episode,
        &progress,
    )?;
    println!(
        "{} at {:?}: {} ({}), detected {}, {} matching steps, {} env steps, rotation error {}, {:.2} s",
        result.object,
        rotation,
        result.performance.as_str(),
        result.terminal_state,
        result.detected_object.as_deref().unwrap_or("nothing"),
        result.matching_steps,
        result.env_steps,
        result.rotation_error_deg.map_or("n/a".into(), |e| format!("{e:.2} deg")),
        result.episode_secs
    );
    let stem = format!("{}-{}", config.name, options.object);
    plot_evidence(&out.join(format!("{stem}-evidence.png")), &result, 5)?;
    plot_path(&out.join(format!("{stem}-path.png")), &result)?;
    let json = serde_json::to_vec_pretty(&result)?;
    std::fs::write(out.join(format!("{stem}.json")), json)?;
    eprintln!("plots and result in {}", out.display());
    Ok(())
}
