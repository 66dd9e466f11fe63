//! `cargo xtask scaling`: how the learning module's cost grows (issue 23). The
//! evidence-update step against the number of objects (10 to 154) and the points per
//! object (500 to 8000), and the voting step against the number of LMs (1 to 16), each
//! on the synthetic benchmark memory of `benches/lm_step.rs`, one thread, the median
//! and mean step after the warm-up of one noisy episode (the same walk for every size).
//! Fits each curve's exponent (the slope of log mean time on log size, least squares)
//! and writes `OUT/scaling.json` and a log-log `OUT/scaling.png`.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use cmp_messages::State;
use learning_module::voting::{VotingConfig, VotingLms};
use learning_module::{LearningModule, ModelStore};
use orchestrator::report::figures::{plot_log_log, Curve, LogLogPanel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

#[path = "../../crates/learning-module/tests/support/mod.rs"]
mod lm_support;

use lm_support::bench_memory::{self, EPISODE_STEPS, WARM_UP_STEPS};

/// `cargo xtask scaling` options.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// Where scaling.json and scaling.png go (default target/scaling).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads of the step (default 1: the one-core figures, whose mean
    /// step is the thread's CPU time, so other work on the machine inflates it less).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// The LM updater: `paper` (the default: no resampling, so the hypotheses of a step
    /// depend on the memory, not on when bursts happen) or `burst` (Monty HEAD's).
    #[arg(long, default_value = "paper")]
    pub updater: String,
}

/// One measured point: the size, the median and mean step (ms), and the mean number of
/// hypotheses tested per step.
type Point = (usize, f64, f64, f64);

/// The median and mean milliseconds of the timed steps (after the warm-up) of an
/// episode, and the mean hypotheses tested per timed step; `ms` and `tested` per step.
fn summarise(ms: &[f64], tested: &[usize]) -> (f64, f64, f64) {
    let from = WARM_UP_STEPS.min(ms.len());
    let timed = &ms[from..];
    let median = learning_module::stats::median(timed).unwrap_or(f64::NAN);
    let n = timed.len().max(1) as f64;
    let mean = timed.iter().sum::<f64>() / n;
    let tested = tested[from..].iter().sum::<usize>() as f64 / n;
    (median, mean, tested)
}

/// This thread's CPU time (Linux `schedstat`): with one worker the step runs on it, so
/// the mean step is its CPU time over the timed steps, which does not grow when other
/// work shares the cores (as the wall time does). Elsewhere the wall-time mean stays.
#[derive(Default)]
struct CpuClock {
    start_ns: Option<u64>,
}

impl CpuClock {
    fn now() -> Option<u64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        s.split_whitespace().next()?.parse().ok()
    }

    /// Starts the clock when `start`, on a one-thread pool (with more threads the step
    /// runs on several).
    fn mark_if(&mut self, start: bool) {
        if start && rayon::current_num_threads() == 1 {
            self.start_ns = Self::now();
        }
    }

    /// `(median, mean, tested)` with the mean replaced by the CPU time per timed step
    /// of an episode of `steps` steps, when it was measured.
    fn replace_mean(
        &self,
        (median, mean, tested): (f64, f64, f64),
        steps: usize,
    ) -> (f64, f64, f64) {
        let timed = steps.saturating_sub(WARM_UP_STEPS).max(1) as f64;
        match (self.start_ns, Self::now()) {
            (Some(a), Some(b)) if b > a => (median, (b - a) as f64 / 1e6 / timed, tested),
            _ => (median, mean, tested),
        }
    }
}

/// One LM's episode over a memory of `objects` x `points`.
fn lm_episode(objects: usize, points: usize, burst: bool) -> Result<(f64, f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (store, cloud) = bench_memory::memory(objects, points, &mut rng);
    // The walk has a seed of its own, so that every memory size gets the same walk.
    let states = bench_memory::noisy_walk(&cloud, EPISODE_STEPS, &mut ChaCha8Rng::seed_from_u64(8));
    let mut lm = LearningModule::new(bench_memory::lm_config(burst), Arc::new(store))?;
    let (mut ms, mut tested) = (Vec::new(), Vec::new());
    let mut cpu = CpuClock::default();
    for (i, s) in states.iter().enumerate() {
        cpu.mark_if(i == WARM_UP_STEPS);
        let t = Instant::now();
        let r = lm.step(s)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        tested.push(r.hypotheses_updated);
    }
    Ok(cpu.replace_mean(summarise(&ms, &tested), states.len()))
}

/// A voting episode of `lms` LMs on the 77 x 2000 memory, each on its own walk.
fn voting_episode(
    store: &Arc<ModelStore>,
    walks: &[Vec<State>],
    burst: bool,
) -> Result<(f64, f64, f64)> {
    let lms = (0..walks.len())
        .map(|_| LearningModule::new(bench_memory::lm_config(burst), store.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut voting = VotingLms::new(lms, VotingConfig::default())?;
    let (mut ms, mut tested) = (Vec::new(), Vec::new());
    let mut cpu = CpuClock::default();
    for i in 0..walks[0].len() {
        cpu.mark_if(i == WARM_UP_STEPS);
        let states: Vec<State> = walks.iter().map(|w| w[i].clone()).collect();
        let t = Instant::now();
        let step = voting.step(&states)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        tested.push(step.results.iter().map(|r| r.hypotheses_updated).sum());
        if voting.is_done() {
            break;
        }
    }
    Ok(cpu.replace_mean(summarise(&ms, &tested), ms.len()))
}

/// The three sweeps on `pool`: objects, points per object, voting LMs.
fn sweeps(pool: &rayon::ThreadPool, burst: bool) -> Result<(Vec<Point>, Vec<Point>, Vec<Point>)> {
    let measure = |label: &str,
                   size: usize,
                   f: &(dyn Fn() -> Result<(f64, f64, f64)> + Sync)|
     -> Result<Point> {
        let (median, mean, tested) = pool.install(f)?;
        println!(
                "{label} {size:>5}: median {median:8.2} ms  mean {mean:8.2} ms  {tested:9.0} hypotheses tested/step  {:6.1} ns/hypothesis",
                mean * 1e6 / tested.max(1.0)
            );
        Ok((size, median, mean, tested))
    };
    let objects = [10, 20, 40, 77, 154]
        .iter()
        .map(|&n| measure("objects", n, &|| lm_episode(n, 2000, burst)))
        .collect::<Result<Vec<_>>>()?;
    let points = [500, 1000, 2000, 4000, 8000]
        .iter()
        .map(|&p| measure("points ", p, &|| lm_episode(77, p, burst)))
        .collect::<Result<Vec<_>>>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (store, cloud) = bench_memory::memory(77, 2000, &mut rng);
    let store = Arc::new(store);
    let voting = [1, 2, 4, 8, 16]
        .iter()
        .map(|&n| {
            let mut rng = ChaCha8Rng::seed_from_u64(8);
            let walks: Vec<Vec<State>> = (0..n)
                .map(|_| bench_memory::noisy_walk(&cloud, EPISODE_STEPS, &mut rng))
                .collect();
            measure("LMs    ", n, &|| voting_episode(&store, &walks, burst))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((objects, points, voting))
}

/// The log-log plot of the three sweeps with their fitted exponents.
fn plot(
    out: &std::path::Path,
    machine: &str,
    options: &Options,
    sweeps: [&[Point]; 3],
    fits: &[(&str, f64); 3],
) -> Result<()> {
    let [objects, points, voting] = sweeps;
    let panel = |x: &str, y: &str, pts: &[Point], e: f64| LogLogPanel {
        x_desc: x.into(),
        y_desc: y.into(),
        curves: vec![
            Curve {
                label: format!("mean step, fitted exponent {e:.2}"),
                points: pts.iter().map(|p| (p.0 as f64, p.2)).collect(),
                paper: false,
            },
            Curve {
                label: "median step".into(),
                points: pts.iter().map(|p| (p.0 as f64, p.1)).collect(),
                paper: false,
            },
        ],
    };
    let panels = [
        panel(
            "objects (2000 points each)",
            "LM step (ms)",
            objects,
            fits[0].1,
        ),
        panel(
            "points per object (77 objects)",
            "LM step (ms)",
            points,
            fits[1].1,
        ),
        panel(
            "voting LMs (77 x 2000)",
            "voting step (ms)",
            voting,
            fits[2].1,
        ),
    ];
    let subtitle = format!(
        "{machine}; {} thread(s), updater {}",
        options.threads, options.updater
    );
    plot_log_log(
        &out.join("scaling.png"),
        "How the step's cost grows",
        &subtitle,
        &panels,
    )?;
    Ok(())
}

/// The least-squares slope of log(mean step) on log(size). The mean, not the median:
/// the early steps, with the most hypotheses, are most of an episode's cost, and the
/// median moves with when the hypotheses thin out.
pub fn exponent(points: &[Point]) -> f64 {
    slope(points, |p| p.2)
}

/// The least-squares slope of log(`value`) on log(size).
fn slope(points: &[Point], value: impl Fn(&Point) -> f64) -> f64 {
    let xy: Vec<(f64, f64)> = (points.iter())
        .filter(|p| value(p) > 0.0)
        .map(|p| ((p.0 as f64).ln(), value(p).ln()))
        .collect();
    let n = xy.len() as f64;
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    sxy / sxx
}

pub fn run(options: Options) -> Result<()> {
    let burst = match options.updater.as_str() {
        "burst" => true,
        "paper" => false,
        other => anyhow::bail!("--updater {other}: expected burst or paper"),
    };
    let out = (options.out.clone()).unwrap_or_else(|| {
        crate::run_benchmark::workspace_root()
            .join("target")
            .join("scaling")
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()?;
    let machine = provenance::machine();
    println!(
        "machine: {machine}; {} thread(s), updater {}",
        options.threads, options.updater
    );
    let (objects, points, voting) = sweeps(&pool, burst)?;
    let fits = [
        ("objects", exponent(&objects)),
        ("points per object", exponent(&points)),
        ("LMs (voting)", exponent(&voting)),
    ];
    for ((what, e), sweep) in fits.iter().zip([&objects, &points, &voting]) {
        println!(
            "exponent against {what}: {e:.2} (hypotheses tested per step {:.2}, time per tested hypothesis {:.2})",
            slope(sweep, |p| p.3),
            slope(sweep, |p| p.2 / p.3.max(1.0))
        );
    }
    let record = json!({
        "machine": machine,
        "threads": options.threads,
        "updater": options.updater,
        "objects": objects, "points": points, "voting": voting,
        "exponents": fits.iter().map(|(w, e)| json!({"against": w, "exponent": e})).collect::<Vec<_>>(),
    });
    let json_path = out.join("scaling.json");
    safe_write::write_atomic(
        &json_path,
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )
    .with_context(|| format!("writing {}", json_path.display()))?;
    plot(
        &out,
        &machine,
        &options,
        [&objects, &points, &voting],
        &fits,
    )?;
    eprintln!("scaling figures in {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::exponent;

    #[test]
    fn the_exponent_is_the_log_log_slope() {
        let linear: Vec<(usize, f64, f64, f64)> = [1, 2, 4, 8]
            .iter()
            .map(|&n| (n, 0.0, 3.0 * n as f64, 1.0))
            .collect();
        assert!((exponent(&linear) - 1.0).abs() < 1e-12);
        let square: Vec<(usize, f64, f64, f64)> = [1, 2, 4]
            .iter()
            .map(|&n| (n, 0.0, (n * n) as f64, 1.0))
            .collect();
        assert!((exponent(&square) - 2.0).abs() < 1e-12);
    }
}
