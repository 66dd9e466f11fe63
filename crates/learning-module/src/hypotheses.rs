//! The hypothesis space of one object, structure of arrays (ALGORITHM.md 4.1, 4.7), and
//! the per-object parts of one step: displacement (4.2) and the evidence update (4.3).

use cmp_messages::geometry::Mat3;
use cmp_messages::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::LmConfig;
use crate::evidence::{
    curvature_direction_evidence, custom_distance, normal_evidence, FeatureEvidence,
};
use crate::model::ObjectModel;
use crate::observation::Observation;

/// Below this many hypotheses an object is processed on one thread; above it, in chunks
/// of at least this size (results do not depend on the split, 4.7).
const PARALLEL_CHUNK: usize = 2048;

/// A rotation matrix stored row-major, `model_from_body` for a hypothesis.
pub type RowMajor3 = [f64; 9];

fn mat_vec(r: &RowMajor3, v: &[f64; 3]) -> [f64; 3] {
    [
        r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
        r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
    ]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Converts a row-major array to a matrix.
pub fn to_matrix(r: &RowMajor3) -> Mat3 {
    Mat3::from_row_slice(r)
}

/// The hypotheses of one object: location `x_k` in M, `R_k = model_from_body`, evidence
/// `e_k` and the symmetry flag `possible_k` (4.1, 4.5), each in its own array. Index `k`
/// is the same hypothesis in every array and across steps (the default updater never
/// adds or removes hypotheses after initialisation).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Hypotheses {
    locations: Vec<[f64; 3]>,
    rotations: Vec<RowMajor3>,
    evidence: Vec<f64>,
    possible: Vec<bool>,
}

/// The sensed quantities one evidence update compares with the stored points.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Query {
    pub normal: [f64; 3],
    pub dir1: [f64; 3],
    pub pose_fully_defined: bool,
    /// `max(|pcl_1|, |pcl_2|)` (4.3 step 3).
    pub curvature: f64,
    pub features: FeatureEvidence,
}

impl Hypotheses {
    /// Number of hypotheses.
    pub fn len(&self) -> usize {
        self.evidence.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.evidence.is_empty()
    }

    /// Locations in the model frame.
    pub fn locations(&self) -> &[[f64; 3]] {
        &self.locations
    }

    /// `model_from_body` rotations, row-major.
    pub fn rotations(&self) -> &[RowMajor3] {
        &self.rotations
    }

    /// Accumulated evidence.
    pub fn evidence(&self) -> &[f64] {
        &self.evidence
    }

    /// Mutable evidence, for votes (ALGORITHM.md 5.3 adds to `e_k`).
    pub fn evidence_mut(&mut self) -> &mut [f64] {
        &mut self.evidence
    }

    /// The symmetry flags of 4.5.
    pub fn possible(&self) -> &[bool] {
        &self.possible
    }

    pub(crate) fn possible_mut(&mut self) -> &mut [bool] {
        &mut self.possible
    }

    /// Index and value of the highest evidence, first index on ties (4.4).
    pub fn best(&self) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (k, &e) in self.evidence.iter().enumerate() {
            if best.is_none_or(|(_, b)| e > b) {
                best = Some((k, e));
            }
        }
        best
    }

    /// ALGORITHM.md 4.1: every stored point times every candidate frame of the first
    /// observation, candidate-major (index `c * N + i`), with `R_k = N_i^T C` and
    /// `e_k = f_i` (the feature evidence of point i).
    pub(crate) fn initialise(
        model: &ObjectModel,
        candidates: &[Mat3],
        feature_evidence: &[f64],
    ) -> Self {
        let n = model.len();
        let total = n * candidates.len();
        let mut h = Hypotheses {
            locations: Vec::with_capacity(total),
            rotations: Vec::with_capacity(total),
            evidence: Vec::with_capacity(total),
            possible: vec![false; total],
        };
        let stored: Vec<Mat3> = (0..n).map(|i| model.pose_matrix(i)).collect();
        for c in candidates {
            for (i, n_i) in stored.iter().enumerate() {
                let model_from_body = n_i.transpose() * c;
                h.locations.push(model.locations()[i]);
                h.rotations.push(row_major(&model_from_body));
                h.evidence.push(feature_evidence[i]);
            }
        }
        h
    }

    /// ALGORITHM.md 4.2: `x_k += R_k d_B` for every hypothesis.
    pub(crate) fn displace(&mut self, displacement: &Vec3) {
        let d: [f64; 3] = (*displacement).into();
        self.locations
            .par_iter_mut()
            .zip(self.rotations.par_iter())
            .with_min_len(PARALLEL_CHUNK)
            .for_each(|(x, r)| {
                let m = mat_vec(r, &d);
                x[0] += m[0];
                x[1] += m[1];
                x[2] += m[2];
            });
    }

    /// ALGORITHM.md 4.3 steps 2 to 6 for hypothesis `k`: the best neighbour value
    /// `delta_k` in [-1, 2].
    fn delta(
        &self,
        k: usize,
        model: &ObjectModel,
        query: &Query,
        feature_evidence: &[f64],
        config: &LmConfig,
    ) -> f64 {
        let r = &self.rotations[k];
        let x = &self.locations[k];
        let n_k = mat_vec(r, &query.normal);
        let d1_k = mat_vec(r, &query.dir1);
        let [w_n, w_d, _] = config.feature_weights.pose_vectors;
        // Only neighbours with D < max_match_distance count, and D >= the Euclidean
        // distance, so the query can be bounded: the result is the in-radius part of
        // the k nearest (3.8), and an empty set gives the "no neighbour" value -1. The
        // bound is widened by a relative 1e-9 so rounding never drops a point; the exact
        // test on D decides.
        let bound = config.max_match_distance * (1.0 + 1e-9);
        let mut best = -1.0_f64;
        for (j, _) in model.nearest_within(x, config.max_nneighbors, bound) {
            let p = &model.locations()[j];
            let offset = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
            let v = if custom_distance(offset, n_k, query.curvature) < config.max_match_distance {
                let mut pose = w_n * normal_evidence(dot(&model.normals()[j], &n_k));
                if query.pose_fully_defined && model.pose_fully_defined()[j] {
                    pose += w_d * curvature_direction_evidence(dot(&model.dir1()[j], &d1_k));
                }
                pose + feature_evidence[j]
            } else {
                -1.0
            };
            best = best.max(v);
        }
        best
    }

    /// ALGORITHM.md 4.3: tests the hypotheses with `e_k >= threshold`, gives the others
    /// `max(0, min tested delta)`, and accumulates `e <- past e + present delta`.
    /// Returns the number of hypotheses tested.
    pub(crate) fn update_evidence(
        &mut self,
        model: &ObjectModel,
        query: &Query,
        feature_evidence: &[f64],
        threshold: f64,
        config: &LmConfig,
    ) -> usize {
        let this = &*self;
        let deltas: Vec<Option<f64>> = (0..self.len())
            .into_par_iter()
            .with_min_len(PARALLEL_CHUNK)
            .map(|k| {
                (this.evidence[k] >= threshold)
                    .then(|| this.delta(k, model, query, feature_evidence, config))
            })
            .collect();
        let tested = deltas.iter().filter(|d| d.is_some()).count();
        if tested == 0 {
            return 0;
        }
        let min_tested = deltas
            .iter()
            .flatten()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let untested = min_tested.max(0.0);
        for (e, d) in self.evidence.iter_mut().zip(&deltas) {
            *e = config.past_weight * *e + config.present_weight * d.unwrap_or(untested);
        }
        tested
    }
}

/// A matrix as a row-major array.
pub fn row_major(m: &Mat3) -> RowMajor3 {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// ALGORITHM.md 4.1: the candidate sensed frames of an observation, as matrices with
/// rows `[n; d1'; d2']`. Two (`S` and `S` turned 180 degrees about n) when the pose is
/// fully defined, otherwise `umbilical_num_poses` frames around the normal.
pub fn candidate_frames(observation: &Observation, umbilical_num_poses: usize) -> Vec<Mat3> {
    let p = &observation.pose_vectors;
    if observation.pose_fully_defined {
        let flipped = cmp_messages::PoseVectors::new(p.normal, -p.dir1, -p.dir2);
        return vec![p.as_matrix(), flipped.as_matrix()];
    }
    (0..umbilical_num_poses)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / umbilical_num_poses as f64;
            if i == 0 {
                return p.as_matrix();
            }
            let d1 = p.dir1 * a.cos() + p.dir2 * a.sin();
            cmp_messages::PoseVectors::new(p.normal, d1, p.normal.cross(&d1)).as_matrix()
        })
        .collect()
}

/// The feature evidence `f_j` of every stored point against this step's query
/// (4.3 step 5), computed once per object and step.
pub(crate) fn feature_evidence_of(model: &ObjectModel, features: &FeatureEvidence) -> Vec<f64> {
    model
        .hsv()
        .par_iter()
        .zip(model.principal_curvatures_log().par_iter())
        .with_min_len(PARALLEL_CHUNK)
        .map(|(h, c)| features.of_point(h.as_ref(), c.as_ref()))
        .collect()
}

/// Rotation angle between two row-major rotations, `arccos(clip((tr(A^T B) - 1) / 2))`
/// (4.4 pose resolved).
pub fn rotation_angle_between(a: &RowMajor3, b: &RowMajor3) -> f64 {
    let trace: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::from_euler_xyz_deg;
    use cmp_messages::PoseVectors;

    #[test]
    fn candidate_rotation_maps_sensed_frame_onto_stored_frame() {
        // A stored frame N in M and the same surface sensed after rotating the object by
        // body_from_model: the sensed rows are R_BM n. Then N^T S = R_MB.
        let body_from_model = from_euler_xyz_deg([30.0, 45.0, 60.0]);
        let n = Vec3::new(0.0, 0.6, 0.8);
        let d1 = Vec3::new(1.0, 0.0, 0.0);
        let stored = PoseVectors::new(n, d1, n.cross(&d1));
        let sensed = Observation {
            location: Vec3::zeros(),
            pose_vectors: stored.rotated(&body_from_model),
            pose_fully_defined: true,
            hsv: None,
            principal_curvatures_log: None,
        };
        let frames = candidate_frames(&sensed, 8);
        assert_eq!(frames.len(), 2);
        let model_from_body = stored.as_matrix().transpose() * frames[0];
        let err = (model_from_body - body_from_model.inverse().matrix()).norm();
        assert!(err < 1e-12, "{err}");
        // Umbilical: 8 frames 45 degrees apart about the normal, all right-handed.
        let umbilical = candidate_frames(
            &Observation {
                pose_fully_defined: false,
                ..sensed
            },
            8,
        );
        assert_eq!(umbilical.len(), 8);
        for f in &umbilical {
            assert!((f.determinant() - 1.0).abs() < 1e-12);
        }
        let a = rotation_angle_between(&row_major(&umbilical[0]), &row_major(&umbilical[1]));
        assert!((a - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }
}
