//! The operation count of one evidence update (ALGORITHM.md 8.10), computed before the
//! update from the same hypotheses, thresholds and neighbours, so that the update
//! itself carries no counting.

use cmp_messages::flops;

use super::*;

/// `x += R d`: a 3 x 3 product and three sums.
pub(crate) const DISPLACE: u64 = flops::matmul(1, 3, 3, 1) + 3;
/// `e <- past e + present delta`.
const ACCUMULATE: u64 = 3;
/// The two rotated sensed vectors `R n`, `R d1` of a hypothesis with neighbours.
const ROTATE_QUERY: u64 = 2 * flops::matmul(1, 3, 3, 1);
/// A neighbour's offset (3) and its component along the rotated normal.
const OFFSET: u64 = 3 + flops::dot(3);
/// The normal term: a dot, `0.5 - sqrt((1 - c) / 2)` (4), the weight.
const NORMAL_TERM: u64 = flops::dot(3) + 4 + 1;
/// The curvature-direction term: a dot, `0.5 - sqrt(1 - c^2)` (4), the weight, the sum.
const DIRECTION_TERM: u64 = flops::dot(3) + 4 + 1 + 1;

/// One evidence update's counts: the LM's arithmetic, and its neighbour search by our
/// index and by the k-d tree formula.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct UpdateFlops {
    pub lm: u64,
    pub search_grid: u64,
    pub search_kd_tree: u64,
}

impl std::ops::Add for UpdateFlops {
    type Output = Self;

    fn add(self, o: Self) -> Self {
        Self {
            lm: self.lm + o.lm,
            search_grid: self.search_grid + o.search_grid,
            search_kd_tree: self.search_kd_tree + o.search_kd_tree,
        }
    }
}

/// The feature evidence of one point ([`FeatureEvidence::of_point`]): per hsv column
/// the difference (the hue's circular one: 8; else 2), the ramp (2), the weight and the
/// sum; the same for the two log curvatures; then the increment and the division.
pub(crate) fn feature_flops(query: &Query) -> u64 {
    let f = &query.features;
    if !f.counts() {
        return 0;
    }
    let hsv = if f.uses_hsv() {
        (8 + 2 + 2) + 2 * (2 + 2 + 2)
    } else {
        0
    };
    let pcl = if f.uses_pcl() { 2 * (2 + 2 + 2) } else { 0 };
    hsv + pcl + 2
}

impl StepConstants {
    /// The operations of [`Self::matches`] for one neighbour, in its order: the scaled
    /// offset (2) and the quick bound (1); when that bound is positive its square and
    /// test (1); past it the second bound (1), and when positive its square (1) and, within
    /// it, the custom distance (root, abs, the scale's 2, division, sum: 6).
    fn matches_flops(&self, d2: f64, along: f64) -> u64 {
        let a = along.abs() * self.inverse_scale;
        let pass = self.pass_below - a;
        let mut n = 3;
        if pass > 0.0 {
            n += 1;
            if d2 < pass * pass {
                return n;
            }
        }
        let fail = self.fail_above - a;
        n += 1;
        if fail > 0.0 {
            n += 1;
            if d2 <= fail * fail {
                n += 6;
            }
        }
        n
    }
}

impl Hypotheses {
    /// The counts of [`Self::update_evidence`] with the same arguments (`f_slots_given`:
    /// the caller computed the feature evidence and counts it). Called before it.
    pub(crate) fn update_flops(
        &self,
        model: &ObjectModel,
        query: &Query,
        f_slots_given: bool,
        threshold: f64,
        config: &LmConfig,
        displacement: Option<&Vec3>,
    ) -> UpdateFlops {
        let index = model.neighbour_index();
        let n = self.len() as u64;
        // Queued displacements were counted when queued ([`Self::displace`]'s caller).
        let displacements = u64::from(displacement.is_some());
        let tested: Vec<usize> = (0..self.len())
            .filter(|&k| self.evidence[k] >= threshold)
            .collect();
        let mut step = StepConstants::new(query, config);
        step.halo = tested.len() >= HALO_MIN_QUERIES;
        let per_point = feature_flops(query);
        let slots = index.slot_index().len();
        let column_pass = !f_slots_given
            && tested
                .len()
                .saturating_mul(step.k)
                .saturating_mul(FEATURE_GATHER_COST)
                >= slots;
        // This step's displacement of all; a finite threshold (3: the "80%" of the MLH);
        // the accumulation of all, which the update skips when it tests none.
        let threshold_flops = if threshold.is_finite() { 3 } else { 0 };
        let accumulate = if tested.is_empty() { 0 } else { n * ACCUMULATE };
        let mut out = UpdateFlops {
            lm: n * displacements * DISPLACE + threshold_flops + accumulate,
            search_grid: 0,
            search_kd_tree: flops::kd_tree_query(tested.len() as u64, slots as u64, step.k as u64),
        };
        if column_pass {
            out.lm += slots as u64 * per_point;
        }
        let d: Option<[f64; 3]> = displacement.map(|d| (*d).into());
        let locations = self.locations();
        let mut buf = Neighbours::default();
        for &k in &tested {
            let mut x = locations[k];
            let r = &self.rotations[k];
            if let Some(d) = &d {
                displace_one(&mut x, r, std::slice::from_ref(d));
            }
            if step.halo {
                index.nearest_within_cached(&x, step.k, step.bound, &mut buf);
            } else {
                index.nearest_within(&x, step.k, step.bound, &mut buf);
            }
            out.search_grid += index.query_flops(&x, step.bound, step.halo);
            if buf.is_empty() {
                continue;
            }
            out.lm += ROTATE_QUERY;
            let n_k = mat_vec(r, &step.normal);
            let data = index.slot_data();
            for nb in buf.iter() {
                let p = data.location(nb.slot);
                let offset = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
                let along = dot(&offset, &n_k);
                out.lm += OFFSET + step.matches_flops(nb.distance_sq, along);
                if step.matches(nb.distance_sq, along) {
                    out.lm += NORMAL_TERM + 1;
                    if step.pose_fully_defined && data.pose_fully_defined(nb.slot) {
                        out.lm += DIRECTION_TERM;
                    }
                    if !column_pass && !f_slots_given {
                        out.lm += per_point;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evidence::QueryFeatures;
    use cmp_messages::PoseVectors;

    fn from_rotation_z(angle: f64) -> cmp_messages::Rot3 {
        cmp_messages::Rot3::from_axis_angle(&Vec3::z_axis(), angle)
    }

    /// Three stored points 10 cm apart (farther than the match radius), each with a
    /// hypothesis on it; two are above the threshold. No features, so the update is
    /// pose evidence only.
    fn tiny() -> (ObjectModel, Hypotheses, Query, LmConfig) {
        let points = [0.0, 0.1, 0.2].map(|x| FeatureObservation {
            location: Vec3::new(x, 0.0, 0.0),
            pose_vectors: PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
            pose_fully_defined: true,
            hsv: None,
            principal_curvatures_log: None,
        });
        let model = ObjectModel::from_points("m", Vec3::zeros(), &points);
        let mut h = Hypotheses::at_points(&model, &[0, 1, 2], &[Mat3::identity()], &[0.0; 3], 0);
        h.evidence_mut().copy_from_slice(&[1.0, 0.0, 0.5]);
        let config = LmConfig::default();
        let features = FeatureEvidence::new(
            &QueryFeatures {
                hsv: None,
                principal_curvatures_log: None,
            },
            &config.tolerances,
            &config.feature_weights,
            config.feature_evidence_increment,
        );
        let query = Query {
            normal: [0.0, 0.0, 1.0],
            dir1: [1.0, 0.0, 0.0],
            pose_fully_defined: true,
            curvature: 10.0,
            features,
        };
        (model, h, query, config)
    }

    /// Counting before an update through the halo lists (many tested hypotheses) with
    /// queued displacements leaves the update bit for bit as without counting.
    #[test]
    fn counting_leaves_the_update_unchanged() {
        let points: Vec<FeatureObservation> = (0..1600)
            .map(|i| FeatureObservation {
                location: Vec3::new((i % 40) as f64 * 0.003, (i / 40) as f64 * 0.003, 0.0),
                pose_vectors: PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
                pose_fully_defined: i % 3 == 0,
                hsv: None,
                principal_curvatures_log: None,
            })
            .collect();
        let model = ObjectModel::from_points("m", Vec3::zeros(), &points);
        let all: Vec<usize> = (0..points.len()).collect();
        let frames = [Mat3::identity(), *from_rotation_z(0.3).matrix()];
        let f = vec![0.0; points.len()];
        let mut plain = Hypotheses::at_points(&model, &all, &frames, &f, 0);
        plain.displace(&Vec3::new(0.001, 0.0, 0.0));
        plain.displace(&Vec3::new(0.0, -0.002, 0.0005));
        let mut counted = plain.clone();
        let (_, _, query, config) = tiny();
        let step = Vec3::new(0.0005, 0.0005, 0.0);
        let count = counted.update_flops(&model, &query, false, -1.0, &config, Some(&step));
        assert!(count.search_grid > 0 && count.lm > 0);
        let a = plain.update_evidence(&model, &query, None, -1.0, &config, Some(&step));
        let b = counted.update_evidence(&model, &query, None, -1.0, &config, Some(&step));
        assert!(a >= HALO_MIN_QUERIES, "{a} tested: the halo path");
        assert_eq!(a, b);
        let bits = |h: &Hypotheses| -> Vec<u64> {
            (h.evidence().iter().copied())
                .chain(h.locations().iter().flatten().copied())
                .map(f64::to_bits)
                .collect()
        };
        assert_eq!(bits(&plain), bits(&counted));
    }

    /// The count of one evidence update of three hypotheses equals the hand count.
    #[test]
    fn one_update_counts_as_the_formula_says() {
        let (model, mut h, query, config) = tiny();
        let counted = h.update_flops(&model, &query, false, 0.4, &config, None);
        // No feature evidence: nothing per point.
        assert_eq!(feature_flops(&query), 0);
        // All three: the threshold (3) and the accumulation (3 each); no displacement.
        // Each of the two tested has one neighbour, itself: the rotated sensed vectors
        // (2 x 15), the offset and its normal component (3 + 5), the quick bound (4),
        // the normal term (5 + 4 + 1) and the sum with f (1), the direction term
        // (5 + 4 + 1 + 1).
        let per_tested = 30 + 8 + 4 + 10 + 1 + 11;
        assert_eq!(counted.lm, 3 + 3 * 3 + 2 * per_tested);
        // The k-d tree formula for S = 2 queries, N = 3 points, k = max_nneighbors.
        let (s, n, k) = (2.0_f64, 3.0_f64, config.max_nneighbors as f64);
        let m = 1.0; // int(log2 3)
        let formula = s * 3.0 * n.log2() + s * m * 13.0 + s * m * k.log2() + s * m * 3.0;
        assert_eq!(counted.search_kd_tree, formula as u64);
        // The grid scans at least one block of 4 slots (8 each) per query.
        assert!(counted.search_grid >= 2 * 32, "{counted:?}");
        // Counting changed nothing, and the update tests the two it counted.
        let before = h.clone();
        assert_eq!(
            h.update_flops(&model, &query, false, 0.4, &config, None),
            counted
        );
        assert_eq!(h, before);
        assert_eq!(
            h.update_evidence(&model, &query, None, 0.4, &config, None),
            2
        );
        // With a displacement every hypothesis is moved (15 + 3 each).
        let (model, h, query, config) = tiny();
        let moved = h.update_flops(&model, &query, false, 0.4, &config, Some(&Vec3::zeros()));
        assert_eq!(moved.lm, counted.lm + 3 * 18);
    }
}
