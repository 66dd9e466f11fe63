//! A quick version of `benches/lm_step.rs` for measuring and for checking that an
//! optimisation leaves results unchanged: runs one noisy episode over the synthetic
//! benchmark memory with both updaters on the given thread counts, prints the median
//! step time after the warm-up and a fingerprint (FNV-1a over every step's result and
//! every hypothesis's final location, rotation and evidence bits).
//!
//! `cargo run --release -p learning-module --example lm_step_quick -- [objects] [points] [threads,..] [steps]`
//! (defaults: 77 2000 1,2 36, the benchmark episode). `LM_UPDATERS=paper|burst` runs one
//! updater, `LM_VERBOSE=1` prints every step. `LM_REPEAT_FROM=S` (with `LM_REPEAT=N`,
//! default 50) then replays steps S.. on N copies of the LM and prints each step's median
//! and minimum time: steadier than one episode on a shared machine.

#[path = "../tests/support/mod.rs"]
mod support;

use std::sync::Arc;
use std::time::Instant;

use learning_module::{LearningModule, ModelStore, StepResult};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::*;

use learning_module::stats::median;
use support::bench_memory::{EPISODE_STEPS, WARM_UP_STEPS};

/// Nanoseconds this thread has spent on a CPU (Linux `schedstat`), so that one-thread
/// timings can be read on a machine shared with other work; `None` elsewhere. Only
/// differences over long intervals are accurate (the counter of a running thread lags).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

struct Fnv(u64);

impl Fnv {
    fn bytes(&mut self, b: &[u8]) {
        for x in b {
            self.0 ^= u64::from(*x);
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&x.to_bits().to_le_bytes());
        }
    }
}

fn run(store: &Arc<ModelStore>, states: &[cmp_messages::State], burst: bool, threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut lm = LearningModule::new(bench_memory::lm_config(burst), store.clone()).unwrap();
        let mut fnv = Fnv(0xcbf2_9ce4_8422_2325);
        let mut ms = Vec::new();
        let mut cpu_start = None;
        let mut tested = 0usize;
        let repeat_from: Option<usize> = std::env::var("LM_REPEAT_FROM").ok().map(|v| {
            v.parse()
                .ok()
                .filter(|&s: &usize| s < states.len())
                .unwrap_or_else(|| {
                    panic!("LM_REPEAT_FROM={v}: expected a step below {}", states.len())
                })
        });
        let mut snapshot = None;
        for (i, s) in states.iter().enumerate() {
            if Some(i) == repeat_from {
                snapshot = Some(lm.clone());
            }
            if i == WARM_UP_STEPS {
                cpu_start = thread_cpu_ns();
            }
            let t = Instant::now();
            let r: StepResult = lm.step(s).unwrap();
            let elapsed = t.elapsed().as_secs_f64() * 1e3;
            if std::env::var_os("LM_VERBOSE").is_some() {
                println!(
                    "  step {i}: {elapsed:.2} ms, {} tested of {}",
                    r.hypotheses_updated, r.hypotheses_total
                );
            }
            if i >= WARM_UP_STEPS {
                ms.push(elapsed);
                tested += r.hypotheses_updated;
            }
            fnv.bytes(serde_json::to_string(&r).unwrap().as_bytes());
        }
        let cpu_end = thread_cpu_ns();
        if let Some((from, lm0)) = repeat_from.zip(snapshot) {
            repeat_late_steps(&lm0, &states[from..], from);
        }
        for m in 0..store.len() {
            let h = lm.hypotheses(m);
            fnv.f64s(h.evidence());
            for x in h.locations() {
                fnv.f64s(x);
            }
            for r in h.rotations() {
                fnv.f64s(r);
            }
        }
        let secs = ms.iter().sum::<f64>() / 1e3;
        let cpu_ms = cpu_end
            .zip(cpu_start)
            .map(|(b, a)| (b - a) as f64 / 1e6 / ms.len() as f64);
        let median = median(&ms).unwrap_or(f64::NAN);
        let mut sorted = ms.clone();
        sorted.sort_by(f64::total_cmp);
        // With one thread all the work runs on this (pool) thread.
        let cpu = match cpu_ms {
            Some(c) if threads == 1 => format!(" (cpu mean {c:7.2})"),
            _ => String::new(),
        };
        println!(
            "{:>5} {threads}t: median {:7.2} ms  mean {:7.2} ms{cpu}  max {:7.2} ms  {:.2e} tested/s  \
             {:.0} tested/step  fingerprint {:016x}",
            if burst { "burst" } else { "paper" },
            median,
            secs * 1e3 / sorted.len() as f64,
            sorted[sorted.len() - 1],
            tested as f64 / secs,
            tested as f64 / sorted.len() as f64,
            fnv.0
        );
    });
}

/// `LM_REPEAT_FROM=S` (optionally `LM_REPEAT=N`, default 50): replays the steps from S
/// on N clones of the LM as it was before step S and prints each step's median time,
/// steadier than one episode's timings for small changes, and a profile target.
fn repeat_late_steps(lm0: &LearningModule, states: &[cmp_messages::State], from: usize) {
    let n: usize = std::env::var("LM_REPEAT").ok().map_or(50, |v| {
        v.parse()
            .ok()
            .filter(|&n: &usize| n > 0)
            .unwrap_or_else(|| panic!("LM_REPEAT={v}: expected a positive count"))
    });
    let mut times = vec![Vec::with_capacity(n); states.len()];
    for _ in 0..n {
        let mut lm = lm0.clone();
        for (s, t) in states.iter().zip(&mut times) {
            let start = Instant::now();
            lm.step(s).unwrap();
            t.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    let mut total = 0.0;
    let mut fastest = 0.0;
    for (i, t) in times.iter().enumerate() {
        let m = median(t).unwrap_or(f64::NAN);
        total += m;
        fastest += t.iter().copied().fold(f64::INFINITY, f64::min);
        println!("  repeated step {}: median {m:.3} ms", from + i);
    }
    println!("  repeated steps {from}..: sum of medians {total:.2} ms, of minima {fastest:.2} ms");
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let objects: usize = args.first().map_or(77, |a| a.parse().unwrap());
    let points: usize = args.get(1).map_or(2000, |a| a.parse().unwrap());
    let threads: Vec<usize> = args.get(2).map_or(vec![1, 2], |a| {
        a.split(',').map(|t| t.parse().unwrap()).collect()
    });
    let steps: usize = args.get(3).map_or(EPISODE_STEPS, |a| a.parse().unwrap());
    println!("machine: {}", bench_memory::machine());
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (store, cloud) = bench_memory::memory(objects, points, &mut rng);
    let store = Arc::new(store);
    let states = bench_memory::noisy_walk(&cloud, steps, &mut rng);
    // LM_UPDATERS=paper or burst selects one updater.
    let only = std::env::var("LM_UPDATERS").unwrap_or_default();
    for burst in [false, true] {
        if (only == "paper" && burst) || (only == "burst" && !burst) {
            continue;
        }
        for &t in &threads {
            run(&store, &states, burst, t);
        }
    }
}
