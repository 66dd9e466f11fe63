//! `cargo xtask bench-env`: distant-agent steps per second, on one environment or on
//! several side by side.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use cmp_messages::geometry::transform;
use cmp_messages::{Action, Rot3, Vec3};
use environment::config::{EnvConfig, ObjectSource};
use environment::{Backend, Environment, ObjectPlacement};
use orchestrator::config::BackendKind;

/// `cargo xtask bench-env` options.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// YCB directory (official google_16k layout); default: the built-in objects.
    #[arg(long)]
    pub ycb_dir: Option<PathBuf>,
    /// Object to place.
    #[arg(long, default_value = "mug")]
    pub object: String,
    /// Steps to time (per environment).
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Cache directory for converted assets (default: target/tbs-assets).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// The environment backend: `mujoco` (default) or `raycast`.
    #[arg(long, value_name = "NAME")]
    pub backend: Option<String>,
    /// Worker threads (the ray-cast backend renders a step's sensors side by side on
    /// them; MuJoCo renders one at a time).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Environments stepped side by side, each on a pool thread of its own (at most
    /// `--threads`).
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
}

/// What one environment measured.
struct Timed {
    setup: Duration,
    stepping: Duration,
    on_object: usize,
}

pub fn run(options: Options) -> Result<()> {
    if options.threads == 0 || options.envs == 0 {
        bail!("--threads and --envs must be at least 1");
    }
    if options.envs > options.threads {
        bail!(
            "--envs {} needs --threads {} or more: each environment steps on a pool thread \
             of its own (fewer threads would run them one after another)",
            options.envs,
            options.envs
        );
    }
    let kind =
        crate::run_benchmark::backend_option(options.backend.as_deref())?.unwrap_or_default();
    let backend = crate::run_benchmark::backend(kind)?;
    let source = match &options.ycb_dir {
        Some(dir) => ObjectSource::Ycb { dir: dir.clone() },
        None => ObjectSource::Builtin,
    };
    let label = match &source {
        ObjectSource::Builtin => "built-in".to_string(),
        ObjectSource::Ycb { dir } => format!("YCB {}", dir.display()),
    };
    let cache_dir = (options.cache_dir.clone())
        .unwrap_or_else(|| crate::run_benchmark::default_paths(None).cache_dir);
    let config = EnvConfig::distant(source, cache_dir);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()?;
    let started = Instant::now();
    let timed: Vec<Result<Timed>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..options.envs)
            .map(|_| {
                scope.spawn(|| pool.install(|| step_one(backend.as_ref(), kind, &config, &options)))
            })
            .collect();
        (workers.into_iter())
            .map(|w| {
                w.join()
                    .unwrap_or_else(|_| bail!("an environment's thread panicked"))
            })
            .collect()
    });
    let wall = started.elapsed().as_secs_f64();
    let timed = timed.into_iter().collect::<Result<Vec<_>>>()?;
    let steps = options.steps * options.envs;
    let stepping = timed
        .iter()
        .map(|t| t.stepping.as_secs_f64())
        .fold(0.0, f64::max);
    let setup = timed
        .iter()
        .map(|t| t.setup.as_secs_f64())
        .fold(0.0, f64::max);
    let on_object: usize = timed.iter().map(|t| t.on_object).sum();
    let latency_ms =
        1000.0 * timed.iter().map(|t| t.stepping.as_secs_f64()).sum::<f64>() / steps as f64;
    println!(
        "bench-env: {} backend, {label}, object '{}', {} env(s) on {} thread(s): setup {setup:.2} s; \
         {steps} steps in {stepping:.3} s = {:.0} steps/s ({latency_ms:.3} ms/step per env, patch + \
         view finder 64x64; {wall:.2} s wall in all); centre on object in {on_object}/{steps} steps",
        kind.name(),
        options.object,
        options.envs,
        options.threads,
        steps as f64 / stepping,
    );
    println!("machine: {}", provenance::machine());
    Ok(())
}

/// Makes an environment and steps it `options.steps` times, turning left and right by
/// 5 degrees (so the view stays on the object) and rendering the patch and the view
/// finder.
fn step_one(
    backend: &dyn Backend,
    kind: BackendKind,
    config: &EnvConfig,
    options: &Options,
) -> Result<Timed> {
    let started = Instant::now();
    let mut env = backend
        .make(config)
        .with_context(|| format!("creating the {} environment", kind.name()))?;
    let placement = ObjectPlacement {
        object: options.object.clone(),
        body_from_model: transform(Rot3::identity(), Vec3::new(0.0, 1.5, 0.0)),
    };
    env.reset(&placement)
        .with_context(|| format!("placing object '{}'", options.object))?;
    let setup = started.elapsed();
    let mut on_object = 0usize;
    let started = Instant::now();
    for i in 0..options.steps {
        let agent_id = "agent_0".to_string();
        let action = if i % 2 == 0 {
            Action::TurnLeft {
                agent_id,
                rotation_degrees: 5.0,
            }
        } else {
            Action::TurnRight {
                agent_id,
                rotation_degrees: 5.0,
            }
        };
        let obs = env.step(&[action])?;
        let patch = obs.image("patch").context("no patch image")?;
        if patch.depth_m[patch.index(32, 32)] < 1.0 {
            on_object += 1;
        }
    }
    Ok(Timed {
        setup,
        stepping: started.elapsed(),
        on_object,
    })
}
