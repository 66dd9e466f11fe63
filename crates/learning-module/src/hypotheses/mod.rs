//! The hypothesis space of one object, structure of arrays (ALGORITHM.md 4.1, 4.7), and
//! the per-object parts of one step: displacement (4.2) and the evidence update (4.3).

use crate::par::*;
use cmp_messages::geometry::Mat3;
use cmp_messages::Vec3;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::config::LmConfig;
use crate::evidence::{
    curvature_direction_evidence, custom_distance_parts, custom_distance_scale, normal_evidence,
    FeatureEvidence,
};
use crate::model::ObjectModel;
use crate::neighbours::{NeighbourIndex, Neighbours};
use crate::observation::FeatureObservation;

mod count;
mod step;

pub(crate) use count::{feature_flops, UpdateFlops, DISPLACE};
#[cfg(test)]
use step::match_bounds;
use step::StepConstants;

/// Below this many hypotheses an object is processed on one thread; above it, in chunks
/// of at least this size (results do not depend on the split, 4.7).
const PARALLEL_CHUNK: usize = 2048;

/// Objects with fewer hypotheses tested in a step query the main neighbour grid: the
/// halo lists are larger, so they pay off only when many queries keep them in cache.
const HALO_MIN_QUERIES: usize = 1024;

/// Cost of evaluating the feature evidence of one neighbour on its own, in units of one
/// point of the vectorised pass over all stored points (measured: `lm_step_quick`).
const FEATURE_GATHER_COST: usize = 8;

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
///
/// With burst sampling (4.6) each hypothesis also has an age and a ring buffer of its
/// last `window` evidence values (the slope tracker); hypotheses are then deleted and
/// appended, and every per-hypothesis array (flags included) moves with them.
///
/// Displacements of location-only steps (4.2) are queued and applied, in order and with
/// the same arithmetic, in the next evidence pass; [`Self::locations`] applies them on
/// demand, so callers always see the displaced locations.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(into = "HypothesesData", try_from = "HypothesesData")]
pub struct Hypotheses {
    /// Locations before the `pending` displacements.
    locations: Vec<[f64; 3]>,
    /// Displacements `d_B` not yet applied to `locations`, oldest first.
    pending: Vec<[f64; 3]>,
    /// `locations` with `pending` applied, computed when asked for.
    displaced: OnceLock<Vec<[f64; 3]>>,
    rotations: Vec<RowMajor3>,
    evidence: Vec<f64>,
    possible: Vec<bool>,
    /// Slope-tracker window; 0 without burst sampling.
    window: usize,
    /// Evidence updates recorded per hypothesis.
    age: Vec<usize>,
    /// `window` values per hypothesis; the value of age `a` sits in slot `a % window`.
    history: Vec<f64>,
    /// Each hypothesis's slope of its recorded values ([`Self::slope`]), computed when a
    /// value is recorded, so that the burst trigger and the deletion read one array.
    slopes: Vec<f64>,
}

/// The serialised form of [`Hypotheses`] (no queued displacements).
#[derive(Serialize, Deserialize)]
struct HypothesesData {
    locations: Vec<[f64; 3]>,
    rotations: Vec<RowMajor3>,
    evidence: Vec<f64>,
    possible: Vec<bool>,
    window: usize,
    age: Vec<usize>,
    history: Vec<f64>,
}

impl From<Hypotheses> for HypothesesData {
    fn from(h: Hypotheses) -> Self {
        Self {
            locations: h.locations().to_vec(),
            rotations: h.rotations,
            evidence: h.evidence,
            possible: h.possible,
            window: h.window,
            age: h.age,
            history: h.history,
        }
    }
}

impl TryFrom<HypothesesData> for Hypotheses {
    type Error = String;

    /// Checks that every array has one entry per hypothesis (`window` history values
    /// each with a slope tracker) before rebuilding the cached slopes.
    fn try_from(d: HypothesesData) -> Result<Self, String> {
        let n = d.evidence.len();
        let tracked = if d.window > 0 { n } else { 0 };
        let lengths = [
            ("locations", d.locations.len(), n),
            ("rotations", d.rotations.len(), n),
            ("possible", d.possible.len(), n),
            ("age", d.age.len(), tracked),
            ("history", d.history.len(), tracked * d.window),
        ];
        if let Some((name, got, want)) = lengths.iter().find(|(_, got, want)| got != want) {
            return Err(format!(
                "hypotheses: `{name}` has {got} entries, expected {want} for {n} hypotheses"
            ));
        }
        let slopes = if d.window > 0 {
            d.history
                .chunks_exact(d.window)
                .zip(&d.age)
                .map(|(row, &age)| history_slope(row, age))
                .collect()
        } else {
            Vec::new()
        };
        Ok(Self {
            locations: d.locations,
            pending: Vec::new(),
            displaced: OnceLock::new(),
            rotations: d.rotations,
            evidence: d.evidence,
            possible: d.possible,
            window: d.window,
            age: d.age,
            history: d.history,
            slopes,
        })
    }
}

impl PartialEq for Hypotheses {
    fn eq(&self, other: &Self) -> bool {
        self.locations() == other.locations()
            && self.rotations == other.rotations
            && self.evidence == other.evidence
            && self.possible == other.possible
            && self.window == other.window
            && self.age == other.age
            && self.history == other.history
    }
}

/// ALGORITHM.md 4.6 slope of one hypothesis's ring buffer `row` (its `window` values)
/// after `age` recorded values: the mean of the consecutive differences of the values in
/// the window, i.e. `(newest - oldest) / (n - 1)`; NaN with fewer than 2 values.
fn history_slope(row: &[f64], age: usize) -> f64 {
    let window = row.len();
    let n = age.min(window);
    if n < 2 {
        return f64::NAN;
    }
    (row[(age - 1) % window] - row[(age - n) % window]) / (n - 1) as f64
}

/// `x += R d` for each displacement in order (ALGORITHM.md 4.2), the one arithmetic
/// used for every displacement.
#[inline]
fn displace_one(x: &mut [f64; 3], r: &RowMajor3, displacements: &[[f64; 3]]) {
    for d in displacements {
        let m = mat_vec(r, d);
        x[0] += m[0];
        x[1] += m[1];
        x[2] += m[2];
    }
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
        if self.pending.is_empty() {
            return &self.locations;
        }
        // Sequential on purpose: a rayon job stolen while this initialiser runs could
        // wait on the same cell.
        self.displaced.get_or_init(|| {
            let mut x = self.locations.clone();
            for (x, r) in x.iter_mut().zip(&self.rotations) {
                displace_one(x, r, &self.pending);
            }
            x
        })
    }

    /// Applies the queued displacements to the stored locations.
    fn flush_displacements(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let pending = std::mem::take(&mut self.pending);
        self.displaced = OnceLock::new();
        self.locations
            .par_iter_mut()
            .zip(self.rotations.par_iter())
            .with_min_len(PARALLEL_CHUNK)
            .for_each(|(x, r)| displace_one(x, r, &pending));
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
        let all: Vec<usize> = (0..model.len()).collect();
        Self::at_points(model, &all, candidates, feature_evidence, 0)
    }

    /// Hypotheses at the stored points `points` times `candidates`, candidate-major,
    /// `R_k = N_i^T C`, `e_k = f_i` (4.1; 4.6 samples a subset of points). A non-zero
    /// `window` starts a slope tracker (age 0, no values yet).
    pub(crate) fn at_points(
        model: &ObjectModel,
        points: &[usize],
        candidates: &[Mat3],
        feature_evidence: &[f64],
        window: usize,
    ) -> Self {
        let total = points.len() * candidates.len();
        let mut h = Hypotheses {
            locations: Vec::with_capacity(total),
            pending: Vec::new(),
            displaced: OnceLock::new(),
            rotations: Vec::with_capacity(total),
            evidence: Vec::with_capacity(total),
            possible: vec![false; total],
            window,
            age: if window > 0 {
                vec![0; total]
            } else {
                Vec::new()
            },
            history: if window > 0 {
                vec![f64::NAN; total * window]
            } else {
                Vec::new()
            },
            slopes: if window > 0 {
                vec![f64::NAN; total]
            } else {
                Vec::new()
            },
        };
        let stored: Vec<Mat3> = points.iter().map(|&i| model.pose_matrix(i)).collect();
        for c in candidates {
            for (&i, n_i) in points.iter().zip(&stored) {
                let model_from_body = n_i.transpose() * c;
                h.locations.push(model.locations()[i]);
                h.rotations.push(row_major(&model_from_body));
                h.evidence.push(feature_evidence[i]);
            }
        }
        h
    }

    /// ALGORITHM.md 4.6 slope of hypothesis `k`: the mean of the consecutive differences
    /// of its recorded values in the window, i.e. `(newest - oldest) / (n - 1)`; NaN with
    /// fewer than 2 values.
    pub fn slope(&self, k: usize) -> f64 {
        if self.window == 0 {
            return f64::NAN;
        }
        self.slopes[k]
    }

    /// The largest finite slope, if any (4.6 burst trigger).
    pub(crate) fn max_slope(&self) -> Option<f64> {
        self.slopes
            .iter()
            .copied()
            .filter(|s| s.is_finite())
            .reduce(f64::max)
    }

    /// ALGORITHM.md 4.6 deletion: keeps hypotheses with `slope >= deletion_trigger_slope`
    /// or `age < min_age`, in order; every array moves with them.
    pub(crate) fn retain_by_slope(&mut self, deletion_trigger_slope: f64, min_age: usize) {
        let keep: Vec<bool> = self
            .age
            .iter()
            .zip(&self.slopes)
            .map(|(&age, &slope)| age < min_age || slope >= deletion_trigger_slope)
            .collect();
        if keep.iter().all(|k| *k) {
            return;
        }
        let w = self.window;
        // Deletion does not depend on locations, so queued displacements stay queued.
        self.displaced = OnceLock::new();
        let mut next = 0;
        for (k, _) in keep.iter().enumerate().filter(|(_, keep)| **keep) {
            self.locations[next] = self.locations[k];
            self.rotations[next] = self.rotations[k];
            self.evidence[next] = self.evidence[k];
            self.possible[next] = self.possible[k];
            self.age[next] = self.age[k];
            self.slopes[next] = self.slopes[k];
            self.history.copy_within(k * w..(k + 1) * w, next * w);
            next += 1;
        }
        self.locations.truncate(next);
        self.rotations.truncate(next);
        self.evidence.truncate(next);
        self.possible.truncate(next);
        self.age.truncate(next);
        self.slopes.truncate(next);
        self.history.truncate(next * w);
    }

    /// Appends `other`'s hypotheses after these (4.6: new hypotheses go last).
    pub(crate) fn append(&mut self, mut other: Hypotheses) {
        // Earlier displacements belong to the old hypotheses only.
        self.flush_displacements();
        other.flush_displacements();
        self.window = self.window.max(other.window);
        self.locations.append(&mut other.locations);
        self.rotations.append(&mut other.rotations);
        self.evidence.append(&mut other.evidence);
        self.possible.append(&mut other.possible);
        self.age.append(&mut other.age);
        self.history.append(&mut other.history);
        self.slopes.append(&mut other.slopes);
    }

    /// Records every hypothesis's current evidence in its tracker (4.6), `age += 1`.
    pub(crate) fn record(&mut self) {
        let w = self.window;
        for (k, ((age, slope), e)) in self
            .age
            .iter_mut()
            .zip(&mut self.slopes)
            .zip(&self.evidence)
            .enumerate()
        {
            let row = &mut self.history[k * w..(k + 1) * w];
            row[*age % w] = *e;
            *age += 1;
            *slope = history_slope(row, *age);
        }
    }

    /// ALGORITHM.md 4.2: `x_k += R_k d_B` for every hypothesis, queued until the next
    /// evidence pass (or a call of [`Self::locations`]).
    pub(crate) fn displace(&mut self, displacement: &Vec3) {
        if self.is_empty() {
            return;
        }
        self.pending.push((*displacement).into());
        self.displaced = OnceLock::new();
    }

    /// ALGORITHM.md 4.3: tests the hypotheses with `e_k >= threshold`, gives the others
    /// `max(0, min tested delta)`, and accumulates `e <- past e + present delta`.
    /// `f_slots` is the feature evidence in the model's slot order
    /// ([`feature_evidence_in_slots`]) if the caller has it. With `displacement`, first applies 4.2 (`x_k += R_k d`) to every hypothesis in
    /// the same pass (the same arithmetic as [`Self::displace`]).
    /// Returns the number of hypotheses tested.
    pub(crate) fn update_evidence(
        &mut self,
        model: &ObjectModel,
        query: &Query,
        f_slots: Option<&[f64]>,
        threshold: f64,
        config: &LmConfig,
        displacement: Option<&Vec3>,
    ) -> usize {
        let index = model.neighbour_index();
        let tested = self.evidence.iter().filter(|e| **e >= threshold).count();
        let mut step = StepConstants::new(query, config);
        // The halo lists pay off (and are built) only for many queries; both give the
        // same neighbours.
        step.halo = tested >= HALO_MIN_QUERIES;
        // Feature evidence of every stored point, unless so few hypotheses are tested
        // that evaluating it per neighbour is cheaper (same values either way). The
        // column pass vectorises; a neighbour's own evaluation gathers from five
        // columns, about FEATURE_GATHER_COST times the cost per point.
        let computed;
        let f_slots = match f_slots {
            Some(f) => Some(f),
            None => {
                if tested
                    .saturating_mul(step.k)
                    .saturating_mul(FEATURE_GATHER_COST)
                    < index.slot_index().len()
                {
                    None
                } else {
                    computed = feature_evidence_in_slots(model, &query.features);
                    Some(&computed[..])
                }
            }
        };
        match f_slots {
            Some(f) => self.update_evidence_with(
                model,
                &step,
                move |s| f[s as usize],
                threshold,
                config,
                displacement,
            ),
            None => {
                let columns = index.features();
                let features = &query.features;
                self.update_evidence_with(
                    model,
                    &step,
                    |s| features.of_column_point(columns, s as usize),
                    threshold,
                    config,
                    displacement,
                )
            }
        }
    }

    /// [`Self::update_evidence`] with the feature evidence of slot `s` given by `f(s)`.
    fn update_evidence_with(
        &mut self,
        model: &ObjectModel,
        step: &StepConstants,
        f: impl Fn(u32) -> f64 + Sync,
        threshold: f64,
        config: &LmConfig,
        displacement: Option<&Vec3>,
    ) -> usize {
        let n = self.len();
        // The queued displacements and this step's, in order (4.2 before 4.3).
        let mut displacements = std::mem::take(&mut self.pending);
        displacements.extend(displacement.map(|d| <[f64; 3]>::from(*d)));
        self.displaced = OnceLock::new();
        let displacements = &displacements[..];
        let index = model.neighbour_index();
        let mut deltas = vec![0.0; n];
        let evidence = &self.evidence;
        let (tested, min_tested) = self
            .locations
            .par_chunks_mut(PARALLEL_CHUNK)
            .zip(self.rotations.par_chunks(PARALLEL_CHUNK))
            .zip(evidence.par_chunks(PARALLEL_CHUNK))
            .zip(deltas.par_chunks_mut(PARALLEL_CHUNK))
            .map(|(((xs, rs), es), ds)| {
                let mut buf = Neighbours::default();
                let mut tested = 0usize;
                let mut min = f64::INFINITY;
                for (((x, r), e), out) in xs.iter_mut().zip(rs).zip(es).zip(ds.iter_mut()) {
                    displace_one(x, r, displacements);
                    if *e >= threshold {
                        let v = step.delta(x, r, index, &f, &mut buf);
                        *out = v;
                        tested += 1;
                        min = min.min(v);
                    }
                }
                (tested, min)
            })
            // Collected, then combined in order: the same with or without rayon.
            .collect::<Vec<(usize, f64)>>()
            .into_iter()
            .fold((0, f64::INFINITY), |a, b| (a.0 + b.0, a.1.min(b.1)));
        if tested == 0 {
            return 0;
        }
        let untested = min_tested.max(0.0);
        let (past, present) = (config.past_weight, config.present_weight);
        self.evidence
            .par_iter_mut()
            .zip(deltas.par_iter())
            .with_min_len(PARALLEL_CHUNK)
            .for_each(|(e, d)| {
                let delta = if *e >= threshold { *d } else { untested };
                *e = past * *e + present * delta;
            });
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
/// fully defined, otherwise `umbilical_num_poses` frames around the normal,
/// `d1' = cos(a) d1 + sin(a) d2` and `d2' = n x d1'`, the first (a = 0) included: Monty's
/// `get_more_directions_in_plane` replaces the sensed `d2` by `n x d1` there too.
pub fn candidate_frames(observation: &FeatureObservation, umbilical_num_poses: usize) -> Vec<Mat3> {
    let p = &observation.pose_vectors;
    if observation.pose_fully_defined {
        let flipped = cmp_messages::PoseVectors::new(p.normal, -p.dir1, -p.dir2);
        return vec![p.as_matrix(), flipped.as_matrix()];
    }
    (0..umbilical_num_poses)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / umbilical_num_poses as f64;
            let d1 = p.dir1 * a.cos() + p.dir2 * a.sin();
            cmp_messages::PoseVectors::new(p.normal, d1, p.normal.cross(&d1)).as_matrix()
        })
        .collect()
}

/// The feature evidence `f_j` of every stored point against this step's query
/// (4.3 step 5), computed once per object and step, in point order.
pub(crate) fn feature_evidence_of(model: &ObjectModel, features: &FeatureEvidence) -> Vec<f64> {
    point_order(model, &feature_evidence_in_slots(model, features))
}

/// [`feature_evidence_of`] in the slot order of the model's neighbour index.
pub(crate) fn feature_evidence_in_slots(
    model: &ObjectModel,
    features: &FeatureEvidence,
) -> Vec<f64> {
    let columns = model.neighbour_index().features();
    let mut f = vec![0.0; columns.len()];
    f.par_chunks_mut(PARALLEL_CHUNK)
        .enumerate()
        .for_each(|(c, out)| features.of_columns(columns, c * PARALLEL_CHUNK, out));
    f
}

/// Slot-order values in point order.
pub(crate) fn point_order(model: &ObjectModel, in_slots: &[f64]) -> Vec<f64> {
    let mut f = vec![0.0; in_slots.len()];
    for (&i, &v) in model.neighbour_index().slot_index().iter().zip(in_slots) {
        f[i as usize] = v;
    }
    f
}

/// ALGORITHM.md 4.6 sampling: the `count / h` stored points with the highest feature
/// evidence (stable ascending sort, the last ones), where
/// `count = round(N * min(multiplier, h))` rounded down to a multiple of `h`.
pub(crate) fn burst_sample_points(
    feature_evidence: &[f64],
    frames: usize,
    sampling_multiplier: f64,
) -> Vec<usize> {
    let n = feature_evidence.len();
    let mut count = (n as f64 * sampling_multiplier.min(frames as f64)).round() as usize;
    count -= count % frames;
    let nodes = (count / frames).min(n);
    if nodes == 0 {
        return Vec::new();
    }
    // The stable ascending sort orders by (f, index); selecting the last `nodes` under
    // that total order and sorting only them gives the same list.
    let key = |&a: &usize, &b: &usize| {
        feature_evidence[a]
            .total_cmp(&feature_evidence[b])
            .then(a.cmp(&b))
    };
    let mut order: Vec<usize> = (0..n).collect();
    if nodes < n {
        order.select_nth_unstable_by(n - nodes, key);
    }
    let mut top = order.split_off(n - nodes);
    top.sort_unstable_by(key);
    top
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
    use crate::observation::FeatureObservation;
    use cmp_messages::geometry::from_euler_xyz_deg;
    use cmp_messages::PoseVectors;

    /// The quick custom-distance test gives the exact comparison's answer, also for
    /// distances a few ulp either side of `max_match_distance`, far off, and NaN.
    #[test]
    fn quick_match_test_equals_the_custom_distance() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let step_for = |r: f64, curvature: f64| {
            let (pass_below, fail_above) = match_bounds(r);
            StepConstants {
                normal: [0.0; 3],
                dir1: [0.0; 3],
                pose_fully_defined: true,
                curvature,
                w_n: 1.0,
                w_d: 1.0,
                k: 10,
                max_match_distance: r,
                bound: r,
                inverse_scale: 1.0 / custom_distance_scale(curvature),
                pass_below,
                fail_above,
                halo: false,
            }
        };
        // A subnormal distance, where the margin is below the rounding: the inverse
        // and the division round differently here.
        let tiny = f64::from_bits(135_977);
        let (along, curvature) = (f64::from_bits(492_028), 3.118478192923042);
        assert_eq!(
            step_for(tiny, curvature).matches(0.0, along),
            custom_distance_parts(0.0, along, curvature) < tiny
        );
        let r: f64 = 0.01;
        for curvature in [0.0, 0.3, -2.5, 10.0, f64::INFINITY, f64::NAN] {
            let step = step_for(r, curvature);
            let scale = custom_distance_scale(curvature);
            for i in 0..200_000 {
                let along: f64 = rng.gen_range(-0.02..0.02);
                let d2 = match i % 3 {
                    0 => rng.gen_range(0.0..r * r),
                    // Exactly at the threshold, then a few ulp either side.
                    _ => {
                        let d = r - along.abs() / scale;
                        let d = if d > 0.0 { d } else { rng.gen_range(0.0..r) };
                        let ulps = rng.gen_range(-4i64..=4);
                        let d = f64::from_bits((d.to_bits() as i64 + ulps) as u64);
                        d * d
                    }
                };
                let along = if i % 1000 == 7 { f64::NAN } else { along };
                assert_eq!(
                    step.matches(d2, along),
                    custom_distance_parts(d2, along, curvature) < r,
                    "d2 {d2:e} along {along:e} curvature {curvature}"
                );
            }
        }
    }

    #[test]
    fn slope_tracker_keeps_a_window_and_deletion_moves_every_array() {
        let model = ObjectModel::from_points(
            "m",
            Vec3::zeros(),
            &[0.0, 1.0, 2.0].map(|x| FeatureObservation {
                location: Vec3::new(x, 0.0, 0.0),
                pose_vectors: PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
                pose_fully_defined: true,
                hsv: None,
                principal_curvatures_log: None,
            }),
        );
        let mut h =
            Hypotheses::at_points(&model, &[0, 1, 2], &[Mat3::identity()], &[0.0, 0.0, 0.0], 3);
        assert!(h.slope(0).is_nan());
        // Hypothesis 0 gains 2 per step, 1 gains 0.25, 2 gains 1.
        for step in 1..=6 {
            let s = step as f64;
            h.evidence_mut().copy_from_slice(&[2.0 * s, 0.25 * s, s]);
            h.record();
        }
        assert_eq!(h.slope(0), 2.0); // window 3: (12 - 8) / 2
        assert_eq!(h.slope(1), 0.25);
        assert_eq!(h.max_slope(), Some(2.0));
        // The cached slopes are rebuilt from the histories when deserialised.
        let json = serde_json::to_string(&h).unwrap();
        let back: Hypotheses = serde_json::from_str(&json).unwrap();
        // A history of the wrong length is an error, not a panic.
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value["history"].as_array_mut().unwrap().pop();
        let err = serde_json::from_value::<Hypotheses>(value)
            .unwrap_err()
            .to_string();
        assert!(err.contains("`history` has 8 entries, expected 9"), "{err}");
        assert_eq!(
            (0..3).map(|k| back.slope(k)).collect::<Vec<_>>(),
            [2.0, 0.25, 1.0]
        );
        h.possible_mut()[2] = true;
        h.retain_by_slope(0.5, 5);
        assert_eq!(h.len(), 2);
        assert_eq!(h.locations()[1], [2.0, 0.0, 0.0]);
        assert_eq!(h.possible(), &[false, true]);
        assert_eq!(h.slope(1), 1.0);
        // Young hypotheses are kept whatever their slope.
        let young = Hypotheses::at_points(&model, &[1], &[Mat3::identity()], &[0.0, 0.0, 0.0], 3);
        h.append(young);
        h.retain_by_slope(0.5, 5);
        assert_eq!(h.len(), 3);
    }

    /// The selection equals the stable ascending sort's last `count / h` points, with
    /// many ties (quantised values, zeros) as in real feature evidence.
    #[test]
    fn burst_sampling_equals_the_stable_sort() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for n in [0, 1, 2, 7, 100, 2001] {
            let f: Vec<f64> = (0..n)
                .map(|_| match rng.gen_range(0..3) {
                    0 => 0.0,
                    1 => (rng.gen_range(0..8) as f64) / 8.0,
                    _ => rng.gen(),
                })
                .collect();
            for (frames, multiplier) in [(2, 0.4), (8, 0.4), (2, 1.0), (1, 2.0), (8, 0.01)] {
                let mut count = (n as f64 * f64::min(multiplier, frames as f64)).round() as usize;
                count -= count % frames;
                let nodes = (count / frames).min(n);
                let mut order: Vec<usize> = (0..n).collect();
                order.sort_by(|&a, &b| f[a].total_cmp(&f[b]));
                let expected = order.split_off(n - nodes);
                assert_eq!(burst_sample_points(&f, frames, multiplier), expected);
            }
        }
    }

    #[test]
    fn burst_samples_the_best_points() {
        let f = [0.1, 0.9, 0.5, 0.9, 0.0, 0.3, 0.7, 0.2, 0.6, 0.8];
        // N = 10, h = 2: count = 4, 2 nodes: the two 0.9s, in stable order.
        assert_eq!(burst_sample_points(&f, 2, 0.4), vec![1, 3]);
        // h = 8: count = round(4) - 4 % 8 = 0: nothing.
        assert!(burst_sample_points(&f, 8, 0.4).is_empty());
    }

    #[test]
    fn candidate_rotation_maps_sensed_frame_onto_stored_frame() {
        // A stored frame N in M and the same surface sensed after rotating the object by
        // body_from_model: the sensed rows are R_BM n. Then N^T S = R_MB.
        let body_from_model = from_euler_xyz_deg([30.0, 45.0, 60.0]);
        let n = Vec3::new(0.0, 0.6, 0.8);
        let d1 = Vec3::new(1.0, 0.0, 0.0);
        let stored = PoseVectors::new(n, d1, n.cross(&d1));
        let sensed = FeatureObservation {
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
            &FeatureObservation {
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

    /// Monty's `get_more_directions_in_plane`: the a = 0 umbilical candidate is
    /// `[n; d1; n x d1]`, not the sensed frame, whose d2 need not be `n x d1` (here it
    /// points the other way and is tilted, as a noisy or left-handed sensed frame can).
    #[test]
    fn first_umbilical_candidate_takes_n_cross_d1() {
        let n = Vec3::new(0.0, 0.6, 0.8);
        let d1 = Vec3::new(1.0, 0.0, 0.0);
        let d2 = -n.cross(&d1) + Vec3::new(0.0, 0.01, 0.0);
        let sensed = FeatureObservation {
            location: Vec3::zeros(),
            pose_vectors: PoseVectors::new(n, d1, d2),
            pose_fully_defined: false,
            hsv: None,
            principal_curvatures_log: None,
        };
        let frames = candidate_frames(&sensed, 8);
        let want = PoseVectors::new(n, d1, n.cross(&d1)).as_matrix();
        assert_eq!(frames[0], want);
        for (i, f) in frames.iter().enumerate() {
            let (n_i, d1_i, d2_i) = (
                f.row(0).transpose(),
                f.row(1).transpose(),
                f.row(2).transpose(),
            );
            assert!((n_i.cross(&d1_i) - d2_i).norm() < 1e-15, "candidate {i}");
        }
    }
}
