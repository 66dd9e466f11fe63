//! `cargo xtask bench-env`: distant-agent steps per second.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use cmp_messages::geometry::transform;
use cmp_messages::{Action, Rot3, Vec3};
use environment::config::{EnvConfig, ObjectSource};
use environment::{Environment, ObjectPlacement};

pub fn run(
    ycb_dir: Option<PathBuf>,
    object: &str,
    steps: usize,
    cache_dir: Option<PathBuf>,
    backend: Option<&str>,
) -> Result<()> {
    let kind = crate::run_benchmark::backend_option(backend)?.unwrap_or_default();
    let source = match ycb_dir {
        Some(dir) => ObjectSource::Ycb { dir },
        None => ObjectSource::Builtin,
    };
    let label = match &source {
        ObjectSource::Builtin => "built-in".to_string(),
        ObjectSource::Ycb { dir } => format!("YCB {}", dir.display()),
    };
    let cache_dir =
        cache_dir.unwrap_or_else(|| crate::run_benchmark::default_paths(None).cache_dir);
    let config = EnvConfig::distant(source, cache_dir);
    let started = Instant::now();
    let mut env = crate::run_benchmark::backend(kind)?
        .make(&config)
        .with_context(|| format!("creating the {} environment", kind.name()))?;
    let placement = ObjectPlacement {
        object: object.into(),
        body_from_model: transform(Rot3::identity(), Vec3::new(0.0, 1.5, 0.0)),
    };
    env.reset(&placement)
        .with_context(|| format!("placing object '{object}'"))?;
    let setup = started.elapsed();
    let mut on_object = 0usize;
    let started = Instant::now();
    for i in 0..steps {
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
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "bench-env: {} backend, {label}, object '{object}': setup {:.2} s; {steps} steps in {elapsed:.3} s = {:.0} steps/s ({:.3} ms/step, patch + view finder 64x64); centre on object in {on_object}/{steps} steps",
        kind.name(),
        setup.as_secs_f64(),
        steps as f64 / elapsed,
        1000.0 * elapsed / steps as f64,
    );
    Ok(())
}
