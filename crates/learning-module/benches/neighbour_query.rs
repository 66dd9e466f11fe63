//! The neighbour index's query (ALGORITHM.md 4.3 step 3: k = 10, r = 1 cm) on a
//! 2000-point mug, at queries near its surface: the cost of one query through the main
//! grid and through the halo lists, for several main-grid voxel sizes, with the halo
//! lists' size and the mean number found.
//!
//! `cargo bench -p learning-module --features bench-internals --bench neighbour_query`
//! (the index is crate-private; the `bench-internals` feature exposes handles on it).
//! `LM_QUERIES` (default 100000) sets the number of queries and `LM_CELLS` (comma
//! separated, in m; default `0.005,0.0067,0.01,0.02`) the main-grid voxels. Both modes
//! run interleaved and the fastest of 15 rounds is reported: steadier on a shared
//! machine.

use std::time::Instant;

use learning_module::bench_internals::{cloud, Found, Index};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Timed rounds per mode; the fastest is reported.
const ROUNDS: usize = 15;
/// The evidence update's neighbours and radius (the benchmark's `max_match_distance`).
const K: usize = 10;
const RADIUS_M: f64 = 0.01;

fn main() {
    println!("machine: {}", provenance::machine());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let points = cloud(&mut rng, 2000);
    let count: usize = std::env::var("LM_QUERIES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let queries: Vec<[f64; 3]> = (0..count)
        .map(|_| {
            let p = points[rng.gen_range(0..points.len())];
            p.map(|v| v + rng.gen_range(-0.006..0.006))
        })
        .collect();
    let cells: Vec<f64> = std::env::var("LM_CELLS").map_or(vec![0.005, 0.0067, 0.01, 0.02], |v| {
        v.split(',')
            .map(|c| {
                c.trim()
                    .parse()
                    .unwrap_or_else(|_| panic!("LM_CELLS: '{c}' is not a voxel size in m"))
            })
            .collect()
    });
    for cell in cells {
        let index = Index::new(&points, cell);
        let (slots, voxels) = index.halo_sizes(RADIUS_M).expect("small model");
        println!(
            "halo lists: {slots} slots ({:.0} per point), {voxels} voxels",
            slots as f64 / points.len() as f64,
        );
        let mut out = Found::default();
        // Builds the halo lists before the timing.
        index.nearest_within_cached(&queries[0], K, RADIUS_M, &mut out);
        let modes = ["main grid", "halo lists"];
        let mut best = [f64::INFINITY; 2];
        let mut found = [0usize; 2];
        for _ in 0..ROUNDS {
            for (m, best) in best.iter_mut().enumerate() {
                found[m] = 0;
                let t = Instant::now();
                for q in &queries {
                    if m == 0 {
                        index.nearest_within(q, K, RADIUS_M, &mut out);
                    } else {
                        index.nearest_within_cached(q, K, RADIUS_M, &mut out);
                    }
                    found[m] += out.len();
                }
                *best = best.min(t.elapsed().as_secs_f64() * 1e9 / queries.len() as f64);
            }
        }
        for (m, mode) in modes.iter().enumerate() {
            println!(
                "cell {cell}, {mode}: {:.0} ns/query (fastest of {ROUNDS}), {:.2} found",
                best[m],
                found[m] as f64 / queries.len() as f64
            );
        }
    }
}
