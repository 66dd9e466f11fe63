//! Floating-point operation counts as the paper counts them (ALGORITHM.md 8.10): the
//! per-operation costs of its table, and [`Flops`], the counts of one episode (or one
//! training run) by module.
//!
//! The modules count their own arithmetic with these costs when counting is switched on
//! (`[flops] count = true`); off, they count nothing. Neighbour searches are counted
//! twice: by the operations our algorithm performs (the voxel grid of the evidence
//! update, the greedy grid of learning) and by the k-d tree formula for the same
//! queries, so that a total can be set beside the paper's, which counted a k-d tree.

use serde::{Deserialize, Serialize};

/// `n` elementwise additions, subtractions, multiplications, divisions, abs or negations.
pub const fn elementwise(n: u64) -> u64 {
    n
}

/// Dot product of two `n`-vectors: `2n - 1`.
pub const fn dot(n: u64) -> u64 {
    if n == 0 {
        0
    } else {
        2 * n - 1
    }
}

/// Matrix product `(m x n)(n x p)`, batched `b` times: `b m p (2n - 1)`. A 3 x 3 matrix
/// times a 3-vector is `matmul(1, 3, 3, 1)` = 15.
pub const fn matmul(b: u64, m: u64, n: u64, p: u64) -> u64 {
    b * m * p * dot(n)
}

/// Cross product of two 3-vectors.
pub const CROSS: u64 = 9;
/// Square root.
pub const SQRT: u64 = 1;
/// `exp` or `log`.
pub const EXP: u64 = 20;
/// sin, cos, tan, arctan.
pub const TRIG: u64 = 20;
/// arcsin.
pub const ARCSIN: u64 = 24;
/// arccos.
pub const ARCCOS: u64 = 26;
/// arctan2.
pub const ARCTAN2: u64 = 40;
/// Remainder / modulo.
pub const MOD: u64 = 3;
/// A fractional or array power.
pub const POWER: u64 = 40;

/// L2 norm of an `n`-vector: `2n + 1` (the squares, their sum and the root).
pub const fn l2_norm(n: u64) -> u64 {
    2 * n + 1
}

/// Sum of `n` values: `n - 1`.
pub const fn sum(n: u64) -> u64 {
    n.saturating_sub(1)
}

/// Mean of `n` values: `n`.
pub const fn mean(n: u64) -> u64 {
    n
}

/// Inverse of an `n x n` matrix: `int(2/3 n^3) + 2 n^2` (36 for 3 x 3).
pub const fn inverse(n: u64) -> u64 {
    2 * n * n * n / 3 + 2 * n * n
}

/// Solving an `n x n` system for `k` right-hand sides: `int(2/3 n^3) + 2 k n^2`.
pub const fn solve(n: u64, k: u64) -> u64 {
    2 * n * n * n / 3 + 2 * k * n * n
}

/// Eigen-decomposition of an `n x n` matrix: `round(30 n^3)`.
pub const fn eigen(n: u64) -> u64 {
    30 * n * n * n
}

/// `int(log2 n)` for `n >= 1`, else 0: the k-d tree's depth `m`.
fn log2_floor(n: u64) -> u64 {
    if n == 0 {
        0
    } else {
        u64::from(n.ilog2())
    }
}

/// The k-d tree query formula of 8.10: `s` queries of `k` neighbours among `n` stored
/// points in dimension 3, with `m = int(log2 n)`:
/// `int(s D log2 n + s m (4D + 1) + s m log2 k + s m D)`.
pub fn kd_tree_query(s: u64, n: u64, k: u64) -> u64 {
    if s == 0 || n == 0 {
        return 0;
    }
    const D: f64 = 3.0;
    let (s, nf, kf) = (s as f64, n as f64, k.max(1) as f64);
    let m = log2_floor(n) as f64;
    let total = s * D * nf.log2() + s * m * (4.0 * D + 1.0) + s * m * kf.log2() + s * m * D;
    total as u64
}

/// The k-d tree build formula of 8.10 over `n` points in dimension 3:
/// `int((5 + D) n log2 n)`.
pub fn kd_tree_build(n: u64) -> u64 {
    if n == 0 {
        return 0;
    }
    let nf = n as f64;
    ((5.0 + 3.0) * nf * nf.log2()) as u64
}

/// The counts of one episode (or one training run), by module (8.8: the simulator is
/// excluded; the sensor module's feature extraction and every array operation of the
/// LM, GSG and motor system are included).
///
/// The neighbour searches have two counts each: `*_grid` (what our algorithm computes)
/// and `*_kd_tree` (the paper's k-d tree formula for the same queries). [`Self::total`]
/// takes ours, [`Self::total_kd_tree`] the formula's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Flops {
    /// Feature extraction in the sensor modules (2.1 to 2.7): back-projection, normal,
    /// curvature fit, colour, noise, filter.
    pub sensor_module: u64,
    /// The LM's hypothesis arithmetic: initialisation, displacement, the evidence of
    /// each neighbour, accumulation, thresholds, MLH (4.1 to 4.4, 4.6).
    pub lm: u64,
    /// The evidence update's neighbour search as our voxel grid performs it: the
    /// squared distance of every slot it scans.
    pub lm_search_grid: u64,
    /// The same queries by the k-d tree formula (S tested hypotheses, N points of the
    /// object, k = `max_nneighbors`).
    pub lm_search_kd_tree: u64,
    /// Voting (5.1 to 5.3): scaling the sender's evidence, displacing the votes, the
    /// per-step vote tree (built and queried: a k-d tree here too) and the additions.
    pub voting: u64,
    /// The goal-state generator (6.3 to 6.6), its nearest-point search by the k-d tree
    /// formula (our search is a k-d tree as well).
    pub gsg: u64,
    /// The motor system's policy arithmetic.
    pub motor: u64,
    /// Learning (3.2 to 3.5): mapping observations into the model frame and the
    /// redundancy tests, excluding the search.
    pub learning: u64,
    /// Learning's redundancy search as our grid performs it.
    pub learning_search_grid: u64,
    /// The same queries by the k-d tree formula (k = 1).
    pub learning_search_kd_tree: u64,
}

impl Flops {
    /// Everything with our own search counts.
    pub fn total(&self) -> u64 {
        self.common() + self.lm_search_grid + self.learning_search_grid
    }

    /// Everything with the k-d tree formula for the searches (the paper's way).
    pub fn total_kd_tree(&self) -> u64 {
        self.common() + self.lm_search_kd_tree + self.learning_search_kd_tree
    }

    fn common(&self) -> u64 {
        self.sensor_module + self.lm + self.voting + self.gsg + self.motor + self.learning
    }

    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: &Flops) {
        self.sensor_module += other.sensor_module;
        self.lm += other.lm;
        self.lm_search_grid += other.lm_search_grid;
        self.lm_search_kd_tree += other.lm_search_kd_tree;
        self.voting += other.voting;
        self.gsg += other.gsg;
        self.motor += other.motor;
        self.learning += other.learning;
        self.learning_search_grid += other.learning_search_grid;
        self.learning_search_kd_tree += other.learning_search_kd_tree;
    }

    /// The counts as (name, value) pairs, in field order, for tables.
    pub fn parts(&self) -> [(&'static str, u64); 10] {
        [
            ("sensor_module", self.sensor_module),
            ("lm", self.lm),
            ("lm_search_grid", self.lm_search_grid),
            ("lm_search_kd_tree", self.lm_search_kd_tree),
            ("voting", self.voting),
            ("gsg", self.gsg),
            ("motor", self.motor),
            ("learning", self.learning),
            ("learning_search_grid", self.learning_search_grid),
            ("learning_search_kd_tree", self.learning_search_kd_tree),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_of_8_10() {
        assert_eq!(dot(3), 5);
        assert_eq!(matmul(1, 3, 3, 1), 15);
        assert_eq!(matmul(4, 3, 3, 3), 4 * 9 * 5);
        assert_eq!(l2_norm(3), 7);
        assert_eq!(inverse(3), 36);
        assert_eq!(solve(6, 1), 144 + 72);
        assert_eq!(eigen(3), 810);
        assert_eq!(sum(4), 3);
        assert_eq!(sum(0), 0);
    }

    #[test]
    fn kd_tree_formulas() {
        // s = 10 queries, n = 1024 points (log2 = m = 10), k = 4 (log2 = 2), D = 3:
        // 10*3*10 + 10*10*13 + 10*10*2 + 10*10*3 = 300 + 1300 + 200 + 300.
        assert_eq!(kd_tree_query(10, 1024, 4), 2100);
        // n not a power of two: log2 n is fractional, m its floor.
        // 1*3*log2(1000) + 1*9*13 + 0 + 1*9*3 = 29.897 + 117 + 27 = 173.9.
        assert_eq!(kd_tree_query(1, 1000, 1), 173);
        assert_eq!(kd_tree_query(0, 1000, 1), 0);
        assert_eq!(kd_tree_build(1024), 8 * 1024 * 10);
        assert_eq!(kd_tree_build(1), 0);
    }

    #[test]
    fn totals_take_one_search_count_each() {
        let f = Flops {
            sensor_module: 1,
            lm: 2,
            lm_search_grid: 100,
            lm_search_kd_tree: 1000,
            voting: 4,
            gsg: 8,
            motor: 16,
            learning: 32,
            learning_search_grid: 10_000,
            learning_search_kd_tree: 100_000,
        };
        assert_eq!(f.total(), 63 + 10_100);
        assert_eq!(f.total_kd_tree(), 63 + 101_000);
        let mut g = f;
        g.add(&f);
        assert_eq!(g.total(), 2 * f.total());
        assert_eq!(f.parts().iter().map(|(_, v)| v).sum::<u64>(), 111_163);
    }
}
