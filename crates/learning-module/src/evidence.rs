//! The terms of the evidence update (ALGORITHM.md 4.3), as pure functions of their inputs.
//!
//! The angle terms use half-angle identities instead of `arccos` followed by `sin`:
//! `sin(theta / 2) = sqrt((1 - cos theta) / 2)` and, for the d1 term,
//! `sin(pi/2 - |alpha - pi/2|) = sin(alpha) = sqrt(1 - cos^2 alpha)`. Both are exact
//! identities on the clipped cosine, so the values equal the spec's formulas up to rounding.

use crate::config::{FeatureWeights, Tolerances};

/// Circular hue difference with range 1 (ALGORITHM.md 4.3 step 5):
/// `min(|1 + a - b|, |a - b|, |a - (b + 1)|)`.
pub fn hue_difference(a: f64, b: f64) -> f64 {
    (1.0 + a - b)
        .abs()
        .min((a - b).abs())
        .min((a - (b + 1.0)).abs())
}

/// The linear tolerance ramp of one feature column: 1 at equality, 0 at `diff >= tol`.
pub fn tolerance_ramp(diff: f64, tol: f64) -> f64 {
    (tol - diff).max(0.0) / tol
}

/// Evidence of two normals whose cosine is `cos_theta`: `0.5 - sin(theta / 2)`, in
/// [-0.5, 0.5] (4.3 step 4, `ev_n`).
pub fn normal_evidence(cos_theta: f64) -> f64 {
    0.5 - ((1.0 - cos_theta.clamp(-1.0, 1.0)) * 0.5).sqrt()
}

/// Evidence of two curvature directions whose cosine is `cos_alpha`:
/// `0.5 - sin(pi/2 - |alpha - pi/2|)`, so 0 and 180 degrees are equal (4.3 step 4, `ev_d`).
pub fn curvature_direction_evidence(cos_alpha: f64) -> f64 {
    let c = cos_alpha.clamp(-1.0, 1.0);
    0.5 - (1.0 - c * c).max(0.0).sqrt()
}

/// The curvature scale of the custom distance: `max(|pcl_1|, |pcl_2|)` of the sensed
/// log curvatures, 10 when absent (4.3 step 3, `get_relevant_curvature`).
pub fn relevant_curvature(principal_curvatures_log: Option<[f64; 2]>) -> f64 {
    principal_curvatures_log.map_or(10.0, |c| c[0].abs().max(c[1].abs()))
}

/// Monty's custom distance between a hypothesis location and a stored point
/// (4.3 step 3): `|x_j - x_k| + |(x_j - x_k) . n_k| / (|c| + 0.5)`. Offsets along the
/// rotated sensed normal `n_k` count more on flat surfaces.
pub fn custom_distance(offset: [f64; 3], normal_k: [f64; 3], curvature: f64) -> f64 {
    let along = offset[0] * normal_k[0] + offset[1] * normal_k[1] + offset[2] * normal_k[2];
    let dist_sq = offset[0] * offset[0] + offset[1] * offset[1] + offset[2] * offset[2];
    custom_distance_parts(dist_sq, along, curvature)
}

/// [`custom_distance`] from `|offset|^2` and `offset . n_k`.
#[inline]
pub(crate) fn custom_distance_parts(dist_sq: f64, along: f64, curvature: f64) -> f64 {
    dist_sq.sqrt() + along.abs() / custom_distance_scale(curvature)
}

/// The divisor of the custom distance's normal offset: `|c| + 0.5`.
#[inline]
pub(crate) fn custom_distance_scale(curvature: f64) -> f64 {
    curvature.abs() + 0.5
}

/// The sensed features one step compares against every stored point (4.3 step 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryFeatures {
    /// Sensed hsv, if the State carried it.
    pub hsv: Option<[f64; 3]>,
    /// Sensed log curvatures, if the State carried them.
    pub principal_curvatures_log: Option<[f64; 2]>,
}

/// Precomputed weights of the feature evidence: the columns `[h, s, v, pcl_1, pcl_2]` in
/// use for one query (a column is used when its tolerance is configured, its weight is
/// non-zero and the State carries the feature).
#[derive(Debug, Clone, Copy)]
pub struct FeatureEvidence {
    hsv: Option<([f64; 3], [f64; 3], [f64; 3])>,
    pcl: Option<([f64; 2], [f64; 2], [f64; 2])>,
    weight_sum: f64,
    increment: f64,
}

impl FeatureEvidence {
    /// Prepares the feature evidence of `query` under `tolerances` and `weights`, scaled
    /// by `increment` (`feature_evidence_increment`).
    pub fn new(
        query: &QueryFeatures,
        tolerances: &Tolerances,
        weights: &FeatureWeights,
        increment: f64,
    ) -> Self {
        let hsv = match (query.hsv, tolerances.hsv) {
            (Some(q), Some(t)) if weights.hsv.iter().any(|w| *w > 0.0) => Some((q, t, weights.hsv)),
            _ => None,
        };
        let pcl = match (
            query.principal_curvatures_log,
            tolerances.principal_curvatures_log,
        ) {
            (Some(q), Some(t)) if weights.principal_curvatures_log.iter().any(|w| *w > 0.0) => {
                Some((q, t, weights.principal_curvatures_log))
            }
            _ => None,
        };
        let weight_sum = hsv.map_or(0.0, |(_, _, w)| w.iter().sum::<f64>())
            + pcl.map_or(0.0, |(_, _, w)| w.iter().sum::<f64>());
        // ALGORITHM.md 4.3 step 5: features count only with a non-pose weight and a
        // positive increment; otherwise f = 0.
        let increment = if weight_sum > 0.0 { increment } else { 0.0 };
        Self {
            hsv,
            pcl,
            weight_sum,
            increment,
        }
    }

    /// Whether the feature evidence is computed at all (a positive increment with a
    /// non-pose weight).
    pub fn counts(&self) -> bool {
        self.increment != 0.0
    }

    /// Whether the hsv columns are compared.
    pub fn uses_hsv(&self) -> bool {
        self.hsv.is_some()
    }

    /// Whether the log-curvature columns are compared.
    pub fn uses_pcl(&self) -> bool {
        self.pcl.is_some()
    }

    /// `f_j` of one stored point, in `[0, increment]`. Features never subtract evidence.
    /// A stored point without a feature the query uses scores 0 in those columns.
    pub fn of_point(&self, hsv: Option<&[f64; 3]>, pcl: Option<&[f64; 2]>) -> f64 {
        if self.increment == 0.0 {
            return 0.0;
        }
        let mut sum = 0.0;
        if let (Some((q, t, w)), Some(p)) = (&self.hsv, hsv) {
            sum += w[0] * tolerance_ramp(hue_difference(p[0], q[0]), t[0]);
            sum += w[1] * tolerance_ramp((p[1] - q[1]).abs(), t[1]);
            sum += w[2] * tolerance_ramp((p[2] - q[2]).abs(), t[2]);
        }
        if let (Some((q, t, w)), Some(p)) = (&self.pcl, pcl) {
            sum += w[0] * tolerance_ramp((p[0] - q[0]).abs(), t[0]);
            sum += w[1] * tolerance_ramp((p[1] - q[1]).abs(), t[1]);
        }
        self.increment * sum / self.weight_sum
    }
}

/// Stored features as flat columns (one entry per point, 0 where a point lacks the
/// feature), for [`FeatureEvidence::of_columns`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct FeatureColumns {
    /// hsv columns.
    pub hsv: [Vec<f64>; 3],
    /// log-curvature columns.
    pub pcl: [Vec<f64>; 2],
    /// Whether each point has hsv.
    pub has_hsv: Vec<bool>,
    /// Whether each point has log curvatures.
    pub has_pcl: Vec<bool>,
}

impl FeatureColumns {
    /// Columns of the given per-point features, in the given order.
    pub(crate) fn new<'a>(
        points: impl Iterator<Item = (Option<&'a [f64; 3]>, Option<&'a [f64; 2]>)>,
    ) -> Self {
        let mut c = Self::default();
        for (hsv, pcl) in points {
            let h = hsv.copied().unwrap_or([0.0; 3]);
            let p = pcl.copied().unwrap_or([0.0; 2]);
            for (column, v) in c.hsv.iter_mut().zip(h) {
                column.push(v);
            }
            for (column, v) in c.pcl.iter_mut().zip(p) {
                column.push(v);
            }
            c.has_hsv.push(hsv.is_some());
            c.has_pcl.push(pcl.is_some());
        }
        c
    }

    /// Number of points.
    pub(crate) fn len(&self) -> usize {
        self.has_hsv.len()
    }
}

impl FeatureEvidence {
    /// [`Self::of_point`] for point `j` of `columns` (the same operations, so the
    /// same bits).
    #[inline]
    pub(crate) fn of_column_point(&self, columns: &FeatureColumns, j: usize) -> f64 {
        if self.increment == 0.0 {
            return 0.0;
        }
        let mut sum = 0.0;
        if let Some((q, t, w)) = &self.hsv {
            if columns.has_hsv[j] {
                let [h, s, v] = [0, 1, 2].map(|i| columns.hsv[i][j]);
                sum += w[0] * tolerance_ramp(hue_difference(h, q[0]), t[0]);
                sum += w[1] * tolerance_ramp((s - q[1]).abs(), t[1]);
                sum += w[2] * tolerance_ramp((v - q[2]).abs(), t[2]);
            }
        }
        if let Some((q, t, w)) = &self.pcl {
            if columns.has_pcl[j] {
                sum += w[0] * tolerance_ramp((columns.pcl[0][j] - q[0]).abs(), t[0]);
                sum += w[1] * tolerance_ramp((columns.pcl[1][j] - q[1]).abs(), t[1]);
            }
        }
        self.increment * sum / self.weight_sum
    }

    /// [`Self::of_point`] for the points `start..start + out.len()` of `columns`, into
    /// `out`: the same operations in the same order per point, so the values are
    /// bit-identical.
    pub(crate) fn of_columns(&self, columns: &FeatureColumns, start: usize, out: &mut [f64]) {
        if self.increment == 0.0 {
            out.fill(0.0);
            return;
        }
        let (a, b) = (start, start + out.len());
        out.fill(0.0);
        let sums = out;
        // The running sum starts at +0 and only ever adds, so it is never -0: skipping
        // a missing feature and adding +0 for it give the same bits. Adding in the
        // column order of `of_point` keeps the rounding.
        if let Some((q, t, w)) = &self.hsv {
            let (h, s, v) = (
                &columns.hsv[0][a..b],
                &columns.hsv[1][a..b],
                &columns.hsv[2][a..b],
            );
            let has = &columns.has_hsv[a..b];
            for (j, sum) in sums.iter_mut().enumerate() {
                let e0 = w[0] * tolerance_ramp(hue_difference(h[j], q[0]), t[0]);
                let e1 = w[1] * tolerance_ramp((s[j] - q[1]).abs(), t[1]);
                let e2 = w[2] * tolerance_ramp((v[j] - q[2]).abs(), t[2]);
                if has[j] {
                    *sum = ((*sum + e0) + e1) + e2;
                }
            }
        }
        if let Some((q, t, w)) = &self.pcl {
            let (c0, c1) = (&columns.pcl[0][a..b], &columns.pcl[1][a..b]);
            let has = &columns.has_pcl[a..b];
            for (j, sum) in sums.iter_mut().enumerate() {
                let e0 = w[0] * tolerance_ramp((c0[j] - q[0]).abs(), t[0]);
                let e1 = w[1] * tolerance_ramp((c1[j] - q[1]).abs(), t[1]);
                if has[j] {
                    *sum = (*sum + e0) + e1;
                }
            }
        }
        for sum in sums.iter_mut() {
            *sum = self.increment * *sum / self.weight_sum;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn deg(a: f64) -> f64 {
        a.to_radians().cos()
    }

    #[test]
    fn normal_term_matches_the_spec_table() {
        // ALGORITHM.md 4.3 step 4 table: ev_n = 0.5 - sin(theta/2).
        let table: [(f64, f64); 7] = [
            (0.0, 0.5),
            (30.0, 0.241),
            (45.0, 0.117),
            (60.0, 0.0),
            (90.0, -0.2071),
            (135.0, -0.424),
            (180.0, -0.5),
        ];
        for (angle, expected) in table {
            let exact = 0.5 - (angle.to_radians() / 2.0_f64).sin();
            assert_abs_diff_eq!(normal_evidence(deg(angle)), exact, epsilon = 1e-12);
            assert_abs_diff_eq!(normal_evidence(deg(angle)), expected, epsilon = 6e-4);
        }
        // Issue 4: normals 0, 90, 180 degrees apart give +0.5, about -0.21, -0.5.
        assert_abs_diff_eq!(normal_evidence(1.0), 0.5, epsilon = 1e-15);
        assert_abs_diff_eq!(normal_evidence(0.0), 0.5 - 0.5_f64.sqrt(), epsilon = 1e-15);
        assert_abs_diff_eq!(normal_evidence(-1.0), -0.5, epsilon = 1e-15);
        // Clipping: a cosine slightly beyond 1 from rounding is fine.
        assert_abs_diff_eq!(normal_evidence(1.0 + 1e-12), 0.5, epsilon = 1e-15);
    }

    #[test]
    fn curvature_direction_term_matches_the_spec_table() {
        let table = [
            (0.0, 0.5),
            (30.0, 0.0),
            (45.0, -0.2071),
            (60.0, -0.366),
            (90.0, -0.5),
            (135.0, -0.2071),
            (180.0, 0.5),
        ];
        for (angle, expected) in table {
            let a = f64::to_radians(angle);
            let err = std::f64::consts::FRAC_PI_2 - (a - std::f64::consts::FRAC_PI_2).abs();
            assert_abs_diff_eq!(
                curvature_direction_evidence(a.cos()),
                0.5 - err.sin(),
                epsilon = 1e-7
            );
            assert_abs_diff_eq!(
                curvature_direction_evidence(a.cos()),
                expected,
                epsilon = 6e-4
            );
        }
    }

    #[test]
    fn custom_distance_weights_the_normal_offset() {
        // ALGORITHM.md 4.3 step 3 examples on a flat patch (c = 0).
        let n = [0.0, 0.0, 1.0];
        assert_abs_diff_eq!(
            custom_distance([0.0, 0.0, 0.005], n, 0.0),
            0.015,
            epsilon = 1e-15
        );
        assert_abs_diff_eq!(
            custom_distance([0.009, 0.0, 0.0], n, 0.0),
            0.009,
            epsilon = 1e-15
        );
        // 1 cm radius of curvature: c = ln(101); the normal offset counts 1/(c + 0.5).
        let c = relevant_curvature(Some([-(101.0_f64.ln()), 0.0]));
        assert_abs_diff_eq!(c, 4.6151, epsilon = 1e-4);
        let d = custom_distance([0.0, 0.0, -0.005], n, c);
        assert_abs_diff_eq!(d, 0.005 * (1.0 + 1.0 / (c + 0.5)), epsilon = 1e-15);
        assert_abs_diff_eq!(1.0 / (c + 0.5), 0.1955, epsilon = 1e-4);
        assert_eq!(relevant_curvature(None), 10.0);
    }

    #[test]
    fn hue_difference_is_circular() {
        let cases = [
            (0.05, 0.95, 0.1),
            (0.95, 0.05, 0.1),
            (0.2, 0.5, 0.3),
            (0.0, 1.0, 0.0),
            (0.3, 0.3, 0.0),
        ];
        for (a, b, expected) in cases {
            assert_abs_diff_eq!(hue_difference(a, b), expected, epsilon = 1e-12);
        }
    }

    /// The column evaluator gives exactly `of_point`'s bits, with missing features,
    /// hue wrap-around and every combination of used columns.
    #[test]
    fn feature_columns_equal_of_point() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        type Point = (Option<[f64; 3]>, Option<[f64; 2]>);
        let points: Vec<Point> = (0..500)
            .map(|i| {
                let hsv = (i % 7 != 0).then(|| [rng.gen(), rng.gen(), rng.gen()]);
                let pcl =
                    (i % 5 != 0).then(|| [rng.gen_range(-6.0..6.0), rng.gen_range(-6.0..6.0)]);
                (hsv, pcl)
            })
            .collect();
        let columns = FeatureColumns::new(points.iter().map(|(h, p)| (h.as_ref(), p.as_ref())));
        for case in 0..40 {
            let q = QueryFeatures {
                hsv: (case % 3 != 0).then(|| [rng.gen(), rng.gen(), rng.gen()]),
                principal_curvatures_log: (case % 4 != 1)
                    .then(|| [rng.gen_range(-6.0..6.0), rng.gen_range(-6.0..6.0)]),
            };
            let mut w = FeatureWeights::default();
            if case % 5 == 2 {
                w.hsv = [0.0; 3];
            }
            let tol = Tolerances::default();
            let f = FeatureEvidence::new(&q, &tol, &w, [1.0, 0.5, 0.0][case % 3]);
            let mut got = vec![7.0; columns.len() - 10];
            f.of_columns(&columns, 10, &mut got);
            for (j, (h, p)) in points.iter().enumerate().skip(10) {
                let want = f.of_point(h.as_ref(), p.as_ref());
                assert_eq!(
                    got[j - 10].to_bits(),
                    want.to_bits(),
                    "case {case} point {j}"
                );
                let single = f.of_column_point(&columns, j);
                assert_eq!(single.to_bits(), want.to_bits(), "case {case} point {j}");
            }
        }
    }

    #[test]
    fn feature_tolerance_ramp_and_weights() {
        let tol = Tolerances::default();
        let w = FeatureWeights::default();
        let q = QueryFeatures {
            hsv: Some([0.98, 0.5, 0.5]),
            principal_curvatures_log: Some([1.0, -2.0]),
        };
        let f = FeatureEvidence::new(&q, &tol, &w, 1.0);
        // Identical features: 1.
        assert_abs_diff_eq!(
            f.of_point(Some(&[0.98, 0.5, 0.5]), Some(&[1.0, -2.0])),
            1.0,
            epsilon = 1e-12
        );
        // Hue 0.03 across the wrap (diff 0.05 of tol 0.1: 0.5 of weight 1); s off by 0.1
        // (0.5 of weight 0.5); v equal; pcl_1 off by 2 (0), pcl_2 off by 0.25 (0.75).
        let got = f.of_point(Some(&[0.03, 0.6, 0.5]), Some(&[3.0, -2.25]));
        let expected = (1.0 * 0.5 + 0.5 * 0.5 + 0.5 * 1.0 + 0.0 + 0.75) / 4.0;
        assert_abs_diff_eq!(got, expected, epsilon = 1e-12);
        // Far away in every feature: 0, never negative.
        assert_eq!(f.of_point(Some(&[0.5, 0.0, 1.0]), Some(&[-5.0, 5.0])), 0.0);
        // No feature weight: f = 0.
        let none = FeatureEvidence::new(
            &QueryFeatures {
                hsv: None,
                principal_curvatures_log: None,
            },
            &tol,
            &w,
            1.0,
        );
        assert_eq!(none.of_point(Some(&[0.98, 0.5, 0.5]), None), 0.0);
    }
}
