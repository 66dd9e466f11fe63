//! The LM's operation count (ALGORITHM.md 8.10), switched on per LM by
//! [`LearningModule::count_flops`]: each step adds the counts of its parts, computed
//! beside the arithmetic (the evidence update's before it, from the same inputs), so
//! that an LM that does not count does no counting work.

use cmp_messages::flops::{self, Flops};

use super::LearningModule;
use crate::hypotheses::{feature_flops, Query, UpdateFlops, DISPLACE};

/// Per hypothesis of initialisation (4.1): `R_k = N_i^T C`, a 3 x 3 product.
const INITIALISE: u64 = flops::matmul(1, 3, 3, 3);
/// One candidate frame around the normal: the angle (2), its cos and sin, `d1'` (9),
/// `n x d1'`.
const UMBILICAL_FRAME: u64 = 2 + 2 * flops::TRIG + 9 + flops::CROSS;
/// The MLH of a step (4.4): the confidence's division, SciPy's orthonormalisation (a
/// quaternion from the matrix: a root, a division, about 12 sums and products; its
/// normalisation, 9; the matrix back, about 30) and its inverse (0: a transpose).
const MLH: u64 = 1 + 1 + 1 + 12 + 9 + 30;
/// Per object of the possible-match test (4.4): its share of the threshold.
const POSSIBLE_MATCH: u64 = 2;
/// Per slope record of burst sampling (4.6): `(newest - oldest) / (n - 1)`.
const SLOPE: u64 = 2;

impl LearningModule {
    /// Counts this LM's operations from now on (8.10); [`Self::flops`] reads them.
    pub fn count_flops(&mut self) {
        self.flops.get_or_insert_with(Flops::default);
    }

    /// The operations counted since [`Self::count_flops`] (only `lm`, `lm_search_*` and
    /// `voting` are an LM's), or `None` when not counting.
    pub fn flops(&self) -> Option<&Flops> {
        self.flops.as_ref()
    }

    /// Adds `n` voting operations (5.1 to 5.3; counted by `crate::voting`).
    pub fn add_voting_flops(&mut self, n: u64) {
        if let Some(f) = &mut self.flops {
            f.voting += n;
        }
    }

    /// Adds `n` operations of the LM's own arithmetic.
    pub(super) fn add_lm_flops(&mut self, n: u64) {
        if let Some(f) = &mut self.flops {
            f.lm += n;
        }
    }

    /// Adds the evidence updates' counts (summed over the objects).
    pub(super) fn add_update_flops(&mut self, u: UpdateFlops) {
        if let Some(f) = &mut self.flops {
            f.lm += u.lm;
            f.lm_search_grid += u.search_grid;
            f.lm_search_kd_tree += u.search_kd_tree;
        }
    }

    /// A location-only step's displacement of every hypothesis (4.2), counted when it
    /// is queued: the next evidence pass applies it with the same arithmetic.
    pub(super) fn count_displacement(&mut self) {
        if self.flops.is_some() {
            let n: u64 = self.hypotheses.iter().map(|h| h.len() as u64).sum();
            self.add_lm_flops(n * DISPLACE);
        }
    }

    /// Initialisation (4.1): the candidate frames, every object's feature evidence at
    /// every point, and `R_k` of every hypothesis.
    pub(super) fn count_initialise(&mut self, query: &Query, frames: usize, umbilical: bool) {
        if self.flops.is_none() {
            return;
        }
        let points: u64 = self.store.models().iter().map(|m| m.len() as u64).sum();
        let frames = frames as u64;
        let candidates = if umbilical {
            frames * UMBILICAL_FRAME
        } else {
            6
        };
        self.add_lm_flops(
            candidates + points * feature_flops(query) + points * frames * INITIALISE,
        );
    }

    /// A burst-sampling step's own parts (4.6): during a burst (`sampling`) the feature
    /// evidence of every stored point, `R_k` of each of the `new` hypotheses, and every
    /// slope record.
    pub(super) fn count_burst(&mut self, query: &Query, sampling: bool, new: usize) {
        if self.flops.is_none() {
            return;
        }
        let points: u64 = match sampling {
            true => self.store.models().iter().map(|m| m.len() as u64).sum(),
            false => 0,
        };
        let recorded: u64 = self.hypotheses.iter().map(|h| h.len() as u64).sum();
        self.add_lm_flops(
            points * feature_flops(query) + new as u64 * INITIALISE + recorded * SLOPE,
        );
    }

    /// The end of a processed step: the MLH and the possible matches.
    pub(super) fn count_step_end(&mut self) {
        let objects = self.store.len() as u64;
        self.add_lm_flops(MLH + objects * POSSIBLE_MATCH + 2);
    }
}
