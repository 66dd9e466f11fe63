//! Replays an observation stream (STREAM.md) through the learning module alone and
//! prints the totals, the LM step times, and a fingerprint of the per-episode outcomes
//! (object, terminal state, steps, rotation error bits), so that an optimisation can be
//! checked to leave results unchanged on recorded input.
//!
//! `cargo run --release -p orchestrator --example replay_fingerprint -- STREAM.jsonl [key=value ...]`

use std::path::Path;

use orchestrator::replay::{run, ReplayOptions};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .expect("usage: replay_fingerprint STREAM.jsonl [key=value ...]");
    let mut options = ReplayOptions::default();
    for a in &args[1..] {
        options.set(a).unwrap();
    }
    let t = std::time::Instant::now();
    let report = run(Path::new(path), &options).unwrap();
    let mut fnv: u64 = 0xcbf2_9ce4_8422_2325;
    for e in &report.per_episode {
        let line = format!(
            "{}|{}|{:?}|{}|{:?}|{:?}",
            e.episode,
            e.object,
            e.detected_object,
            e.terminal_state.as_str(),
            e.steps,
            e.rotation_error_deg.map(f64::to_bits)
        );
        for b in line.bytes() {
            fnv ^= u64::from(b);
            fnv = fnv.wrapping_mul(0x100_0000_01b3);
        }
    }
    println!(
        "{} episodes, {} correct ({:.1}%), median steps {:?}, LM step median {:.3} ms mean {:.3} ms, \
         train {:.3} s/object, wall {:.1} s, fingerprint {fnv:016x}",
        report.episodes,
        report.correct,
        report.accuracy_pct,
        report.median_steps,
        report.lm_step_ms_median.unwrap_or(f64::NAN),
        report.lm_step_ms_mean.unwrap_or(f64::NAN),
        report.train_secs_per_object.unwrap_or(f64::NAN),
        t.elapsed().as_secs_f64()
    );
}
