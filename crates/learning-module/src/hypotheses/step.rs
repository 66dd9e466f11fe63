//! The per-step constants of the evidence update (ALGORITHM.md 4.3 steps 2 to 6) and
//! one hypothesis's evidence from them.

use super::*;

/// The per-step constants of 4.3 steps 2 to 6.
pub(super) struct StepConstants {
    pub(super) normal: [f64; 3],
    pub(super) dir1: [f64; 3],
    pub(super) pose_fully_defined: bool,
    pub(super) curvature: f64,
    pub(super) w_n: f64,
    pub(super) w_d: f64,
    pub(super) k: usize,
    pub(super) max_match_distance: f64,
    pub(super) bound: f64,
    /// `1 / (|curvature| + 0.5)`, for the quick custom-distance test.
    pub(super) inverse_scale: f64,
    /// `max_match_distance` times `1 - MATCH_MARGIN` and `1 + MATCH_MARGIN`: a custom
    /// distance clearly below the first or above the second is decided without a
    /// square root or a division.
    pub(super) pass_below: f64,
    pub(super) fail_above: f64,
    /// Query through the model's halo lists.
    pub(super) halo: bool,
}

/// `pass_below` and `fail_above` of [`StepConstants`] for `max_match_distance` `r`.
/// Where the margin is lost to rounding (`r` zero, subnormal, infinite or NaN), the
/// bounds send every distance to the exact computation.
pub(super) fn match_bounds(r: f64) -> (f64, f64) {
    let (pass_below, fail_above) = (r * (1.0 - MATCH_MARGIN), r * (1.0 + MATCH_MARGIN));
    if pass_below < r && r < fail_above {
        (pass_below, fail_above)
    } else {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
}

/// Relative margin of the quick custom-distance test, far above its rounding error
/// (about 1e-16 relative): only distances within it of `max_match_distance` are
/// computed exactly.
const MATCH_MARGIN: f64 = 1e-9;

impl StepConstants {
    pub(super) fn new(query: &Query, config: &LmConfig) -> Self {
        let [w_n, w_d, _] = config.feature_weights.pose_vectors;
        let (pass_below, fail_above) = match_bounds(config.max_match_distance);
        Self {
            normal: query.normal,
            dir1: query.dir1,
            pose_fully_defined: query.pose_fully_defined,
            curvature: query.curvature,
            w_n,
            w_d,
            k: config.max_nneighbors,
            max_match_distance: config.max_match_distance,
            // Only neighbours with D < max_match_distance count, and D >= the Euclidean
            // distance, so the query can be bounded: the result is the in-radius part of
            // the k nearest (3.8), and an empty set gives the "no neighbour" value -1.
            // The bound is widened by a relative 1e-9 so rounding never drops a point;
            // the exact test on D decides.
            bound: config.max_match_distance * (1.0 + 1e-9),
            inverse_scale: 1.0 / custom_distance_scale(query.curvature),
            pass_below,
            fail_above,
            halo: false,
        }
    }

    /// Whether the custom distance `sqrt(d2) + |along| / (|c| + 0.5)` is below
    /// `max_match_distance`: the same answer as computing it (4.3 step 3), mostly
    /// without the square root and the division. With `a = |along| / (|c| + 0.5)`
    /// taken through the inverse (a few ulp off), the distance is clearly below when
    /// `d2 < (max_match_distance (1 - MATCH_MARGIN) - a)^2` and clearly above when that
    /// bound with `1 + MATCH_MARGIN` is not positive or below `d2`. The margin exceeds
    /// the rounding of both sides by orders of magnitude, so only distances within it
    /// of the threshold are computed ([`match_bounds`] turns the quick test off where
    /// it does not). NaN inputs fail either way.
    #[inline]
    pub(super) fn matches(&self, d2: f64, along: f64) -> bool {
        let a = along.abs() * self.inverse_scale;
        let pass = self.pass_below - a;
        if pass > 0.0 && d2 < pass * pass {
            return true;
        }
        let fail = self.fail_above - a;
        fail > 0.0
            && d2 <= fail * fail
            && custom_distance_parts(d2, along, self.curvature) < self.max_match_distance
    }

    /// ALGORITHM.md 4.3 steps 2 to 6 for one hypothesis at `x` with rotation `r`: the
    /// best neighbour value `delta_k` in [-1, 2]. `buf` is scratch space.
    #[inline]
    pub(super) fn delta(
        &self,
        x: &[f64; 3],
        r: &RowMajor3,
        index: &NeighbourIndex,
        f: &impl Fn(u32) -> f64,
        buf: &mut Neighbours,
    ) -> f64 {
        if self.halo {
            index.nearest_within_cached(x, self.k, self.bound, buf);
        } else {
            index.nearest_within(x, self.k, self.bound, buf);
        }
        if buf.is_empty() {
            return -1.0;
        }
        let n_k = mat_vec(r, &self.normal);
        let d1_k = mat_vec(r, &self.dir1);
        let data = index.slot_data();
        let mut best = -1.0_f64;
        for nb in buf.iter() {
            let p = data.location(nb.slot);
            let offset = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
            // `distance_sq` is `|offset|^2` computed the same way as in
            // `custom_distance`, so this equals `custom_distance(offset, n_k, c)`.
            let along = dot(&offset, &n_k);
            let v = if self.matches(nb.distance_sq, along) {
                let mut pose = self.w_n * normal_evidence(dot(data.normal(nb.slot), &n_k));
                if self.pose_fully_defined && data.pose_fully_defined(nb.slot) {
                    pose += self.w_d * curvature_direction_evidence(dot(data.dir1(nb.slot), &d1_k));
                }
                pose + f(nb.slot)
            } else {
                -1.0
            };
            best = best.max(v);
        }
        best
    }
}
