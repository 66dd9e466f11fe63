//! The time of one voting step with N learning modules (issue 8: "the time per step with
//! N LMs on 2 cores, from 1 to 16 LMs"): every LM holds the issue 4 benchmark memory
//! (77 synthetic objects of 2000 points, one shared store) and follows its own noisy
//! walk over object 0 at one common rotation, as the patches of one agent see different
//! parts of one object. Each step is [`VotingLms::step`]: all N evidence updates (in
//! parallel over the LMs and, inside each, over objects), then the votes built and
//! delivered, then the terminal checks. One episode runs at a time, so with 2 threads
//! both cores work on the same step.
//!
//! `cargo run --release -p learning-module --example voting_step_quick -- [lms,..] [threads,..] [steps]`
//! (defaults: 1,2,4,8,16 1,2 36). The LMs run Monty HEAD's settings (burst sampling,
//! evidence threshold "all"), as `paper_fig6_voting` does. Prints per N and thread count
//! the median and mean step after the first 5 steps, the steps run (an episode can end
//! early in `match`), and a fingerprint (FNV-1a over every step's results and votes
//! gained) that must not depend on the thread count.

#[path = "../tests/support/mod.rs"]
mod support;

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::geometry::sample_uniform_rotation;
use cmp_messages::State;
use learning_module::voting::{VotingConfig, VotingLms};
use learning_module::{LearningModule, ModelStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::bench_memory::WARM_UP_STEPS;
use support::{bench_memory, noisy_surface_walk, SurfacePoint};

/// `lms` walks of `steps` noisy States over `cloud` at one rotation, LM `i` from its own
/// seeded start.
fn walks(cloud: &[SurfacePoint], lms: usize, steps: usize, seed: u64) -> Vec<Vec<State>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let body_from_model = sample_uniform_rotation(&mut rng);
    (0..lms)
        .map(|_| {
            noisy_surface_walk(
                cloud,
                steps,
                &body_from_model,
                bench_memory::WALK_NOISE,
                &mut rng,
            )
        })
        .collect()
}

fn fnv(hash: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *hash ^= u64::from(*b);
        *hash = hash.wrapping_mul(0x100_0000_01b3);
    }
}

fn run(store: &Arc<ModelStore>, walks: &[Vec<State>], threads: usize) {
    let n = walks.len();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool");
    pool.install(|| {
        let lms = (0..n)
            .map(|_| {
                LearningModule::new(bench_memory::lm_config(true), store.clone())
                    .expect("a valid LM config")
            })
            .collect();
        let mut voting = VotingLms::new(lms, VotingConfig::default()).expect("all-to-all voting");
        let mut ms = Vec::new();
        let mut hash = 0xcbf2_9ce4_8422_2325u64;
        let mut steps = 0;
        for i in 0..walks[0].len() {
            let states: Vec<State> = walks.iter().map(|w| w[i].clone()).collect();
            let t = Instant::now();
            let step = voting.step(&states).expect("a valid step");
            let elapsed = t.elapsed().as_secs_f64() * 1e3;
            steps += 1;
            if i >= WARM_UP_STEPS {
                ms.push(elapsed);
            }
            for r in &step.results {
                fnv(
                    &mut hash,
                    serde_json::to_string(r).expect("serialisable").as_bytes(),
                );
            }
            for g in &step.gains {
                fnv(&mut hash, format!("{g:?}").as_bytes());
            }
            if voting.is_done() {
                break;
            }
        }
        let median = learning_module::stats::median(&ms).unwrap_or(f64::NAN);
        let mean = ms.iter().sum::<f64>() / ms.len() as f64;
        println!(
            "{n:>2} LMs {threads}t: median {median:8.2} ms  mean {mean:8.2} ms  ({steps} steps)  \
             fingerprint {hash:016x}"
        );
    });
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let list = |i: usize, default: &[usize]| -> Vec<usize> {
        args.get(i).map_or(default.to_vec(), |a| {
            a.split(',')
                .map(|t| t.parse().expect("comma-separated counts"))
                .collect()
        })
    };
    let lm_counts = list(0, &[1, 2, 4, 8, 16]);
    let threads = list(1, &[1, 2]);
    let steps: usize = args.get(2).map_or(36, |a| a.parse().expect("a step count"));
    println!("machine: {}", bench_memory::machine());
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (store, cloud) = bench_memory::memory(77, 2000, &mut rng);
    let store = Arc::new(store);
    for &n in &lm_counts {
        let walks = walks(&cloud, n, steps, 8);
        for &t in &threads {
            run(&store, &walks, t);
        }
    }
}
