//! Issue 4 benchmark: 77 synthetic objects of 2000 points each; the wall time of one
//! inference step after the first 5 steps, on 1 and 2 threads, and the hypotheses
//! updated per second, with the paper defaults (default updater, "80%" threshold,
//! k = 10) and with Monty HEAD's burst sampling (4.6, "all").
//!
//! Prints a summary over steps 6..=36 of one noisy 36-step episode, every step after
//! the warm-up (median step time, hypotheses tested per second), then runs criterion
//! on step 6.
//!
//! Quicker: `cargo run --release -p learning-module --example lm_step_quick` runs the
//! same episode and prints a result fingerprint, to check that an optimisation leaves
//! every evidence value unchanged; `cargo run --release -p orchestrator --example
//! replay_fingerprint -- STREAM.jsonl` does the same on a recorded stream.

#[path = "../tests/support/mod.rs"]
mod support;

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::State;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use learning_module::{LearningModule, ModelStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::bench_memory::WARM_UP_STEPS;
use support::*;

const OBJECTS: usize = 77;
const POINTS: usize = 2000;

fn memory(rng: &mut ChaCha8Rng) -> (ModelStore, Vec<SurfacePoint>) {
    bench_memory::memory(OBJECTS, POINTS, rng)
}

fn states(cloud: &[SurfacePoint], rng: &mut ChaCha8Rng) -> Vec<State> {
    bench_memory::noisy_walk(cloud, bench_memory::EPISODE_STEPS, rng)
}

fn warmed_up(store: &Arc<ModelStore>, states: &[State], burst: bool) -> LearningModule {
    let mut lm = LearningModule::new(bench_memory::lm_config(burst), store.clone()).unwrap();
    for s in &states[..WARM_UP_STEPS] {
        lm.step(s).unwrap();
    }
    lm
}

fn summary(store: &Arc<ModelStore>, states: &[State], threads: usize, burst: bool) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut lm = warmed_up(store, states, burst);
        let mut ms = Vec::new();
        let mut updated = 0usize;
        let mut total = 0usize;
        for s in &states[WARM_UP_STEPS..] {
            let t = Instant::now();
            let r = lm.step(s).unwrap();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            updated += r.hypotheses_updated;
            total = r.hypotheses_total;
        }
        let secs: f64 = ms.iter().sum::<f64>() / 1e3;
        let median = learning_module::stats::median(&ms).unwrap_or(f64::NAN);
        ms.sort_by(f64::total_cmp);
        println!(
            "lm_step {} {threads} thread(s): median {:.2} ms, mean {:.2} ms, max {:.2} ms over steps {}..={}; \
             {:.0} hypotheses tested/step of {total}; {:.2e} hypotheses tested/s; MLH {:?}",
            if burst { "burst_sampling" } else { "paper default" },
            median,
            secs * 1e3 / ms.len() as f64,
            ms[ms.len() - 1],
            WARM_UP_STEPS + 1,
            states.len(),
            updated as f64 / ms.len() as f64,
            updated as f64 / secs,
            lm.mlh().map(|m| m.object.clone()),
        );
    });
}

fn bench(c: &mut Criterion) {
    println!("machine: {}", support::bench_memory::machine());
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (store, walk_cloud) = memory(&mut rng);
    let store = Arc::new(store);
    let states = states(&walk_cloud, &mut rng);
    for burst in [false, true] {
        for threads in [1, 2] {
            summary(&store, &states, threads, burst);
        }
    }
    let mut group = c.benchmark_group("lm_step_6");
    group.sample_size(10);
    for burst in [false, true] {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let lm = pool.install(|| warmed_up(&store, &states, burst));
            let name = format!(
                "{}_{threads}_threads",
                if burst { "burst" } else { "paper" }
            );
            group.bench_function(name, |b| {
                // The stepped LM is returned so that dropping it is not timed.
                b.iter_batched(
                    || lm.clone(),
                    |mut lm| {
                        pool.install(|| lm.step(&states[WARM_UP_STEPS]).unwrap());
                        lm
                    },
                    BatchSize::PerIteration,
                )
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
