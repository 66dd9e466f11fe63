//! Halo lists: for models with many queries in a step, per voxel of half the radius
//! every point that can be within the radius of a query inside it, in one list (see the
//! parent module).

use std::ops::RangeInclusive;

use super::{voxel_starts, NeighbourIndex, Neighbours, CHUNK, GAP_SLACK, MARGIN};

/// Per voxel of a finer grid (edge `radius / 2`), every slot within `radius` plus the
/// voxel's half diagonal of the voxel centre, in ascending slot order: all points that
/// can be within `radius` of a query inside the voxel, in one list (a ball of about
/// 1.43 `radius` instead of the 3 x 3 x 3 voxels of the main grid).
#[derive(Debug, Clone)]
pub(super) struct Halo {
    /// The radius the lists are complete for.
    pub(super) radius: f64,
    pub(super) cell: f64,
    pub(super) origin: [f64; 3],
    pub(super) dims: [usize; 3],
    /// Voxel `(ix * dims[1] + iy) * dims[2] + iz` lists `slots[starts[v]..starts[v + 1]]`.
    pub(super) starts: Vec<u32>,
    pub(super) slots: Vec<u16>,
}

/// Halo lists are built only for models of at most this many points (slots are `u16`)
/// and grids of at most this many voxels per point.
const HALO_MAX_POINTS: usize = u16::MAX as usize;
const HALO_MAX_VOXELS_PER_POINT: usize = 128;

impl Halo {
    /// The lists for `radius`, or `None` when the model is too large for them.
    pub(super) fn new(index: &NeighbourIndex, radius: f64) -> Option<Self> {
        let n = index.positions.len();
        if n == 0 || n > HALO_MAX_POINTS || !(radius > 0.0 && radius.is_finite()) {
            return None;
        }
        let cell = radius / 2.0;
        // Every query with a point within `radius` lies within `radius` of the points'
        // bounding box; the grid covers that box (queries outside find nothing).
        let (lo, hi) = widened_bounds(&index.positions, radius * 1.01)?;
        let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / cell) as usize + 1);
        let total = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        if total > n.saturating_mul(HALO_MAX_VOXELS_PER_POINT).max(1 << 16) {
            return None;
        }
        let mut halo = Self {
            radius,
            cell,
            origin: lo,
            dims,
            starts: Vec::new(),
            slots: Vec::new(),
        };
        let pairs = halo.voxel_slot_pairs(&index.positions, halo.reach(&hi));
        // Counting sort by voxel; slots stay in ascending order within a voxel.
        let starts = voxel_starts(total, pairs.iter().map(|&(v, _)| v as usize));
        let mut slots = vec![0u16; pairs.len()];
        let mut next: Vec<u32> = starts[..total].to_vec();
        for &(v, slot) in &pairs {
            slots[next[v as usize] as usize] = slot;
            next[v as usize] += 1;
        }
        halo.starts = starts;
        halo.slots = slots;
        Some(halo)
    }

    /// How far from a voxel centre a point within `radius` of a query in the voxel can
    /// be, for the grid from `origin` to `hi`. A query in voxel v is within the half
    /// diagonal of its centre (up to rounding, covered by the relative margins and by a
    /// slack relative to the coordinates' magnitude, as in the main grid's gap test), so
    /// a point within `radius` of the query is within `reach` of the centre.
    fn reach(&self, hi: &[f64; 3]) -> f64 {
        let lo = self.origin;
        let magnitude = (0..3)
            .map(|a| lo[a].abs().max(hi[a].abs()))
            .fold(0.0, f64::max);
        self.radius * (1.0 + MARGIN)
            + self.cell * 3f64.sqrt() / 2.0 * (1.0 + 1e-9)
            + GAP_SLACK * magnitude
    }

    /// Voxel indices along `axis` whose centre is within `h` of `v` (floor and ceil of
    /// the bounds, clamped: casts of non-negative values truncate, i.e. floor).
    #[inline]
    fn centres(&self, axis: usize, v: f64, h: f64) -> RangeInclusive<usize> {
        let (lo, cell) = (self.origin, self.cell);
        let lower = ((v - h - lo[axis]) / cell - 0.5).max(0.0);
        let upper = ((v + h - lo[axis]) / cell - 0.5).max(0.0);
        let first = lower as usize;
        let last = (upper as usize + usize::from((upper as usize as f64) < upper))
            .min(self.dims[axis] - 1);
        first..=last
    }

    /// The offset from `v` to the centre of voxel `i` along `axis`.
    #[inline]
    fn centre(&self, axis: usize, i: usize, v: f64) -> f64 {
        self.origin[axis] + (i as f64 + 0.5) * self.cell - v
    }

    /// Every (voxel, slot) with the voxel's centre within `reach` of the slot's
    /// position, by slot, then by voxel. Visits the voxels whose centre is within
    /// `reach` of each point (each range is widened to whole voxels from the remaining
    /// reach, then each voxel is checked).
    fn voxel_slot_pairs(&self, positions: &[[f64; 3]], reach: f64) -> Vec<(u32, u16)> {
        let reach2 = reach * reach;
        let dims = self.dims;
        let mut pairs: Vec<(u32, u16)> = Vec::with_capacity(positions.len() * 100);
        let mut visit = |v: usize, slot: usize| pairs.push((v as u32, slot as u16));
        for (slot, p) in positions.iter().enumerate() {
            for x in self.centres(0, p[0], reach) {
                let cx = self.centre(0, x, p[0]);
                let rest_x = reach2 - cx * cx;
                if rest_x < 0.0 {
                    continue;
                }
                for y in self.centres(1, p[1], rest_x.sqrt()) {
                    let cy = self.centre(1, y, p[1]);
                    let rest = rest_x - cy * cy;
                    if rest < 0.0 {
                        continue;
                    }
                    let column = (x * dims[1] + y) * dims[2];
                    for z in self.centres(2, p[2], rest.sqrt()) {
                        let cz = self.centre(2, z, p[2]);
                        if cx * cx + cy * cy + cz * cz <= reach2 {
                            visit(column + z, slot);
                        }
                    }
                }
            }
        }
        pairs
    }

    /// The list of the voxel that holds `query`; `None` outside the grid (or NaN), where
    /// no point is within the radius.
    #[inline(always)]
    pub(super) fn list(&self, query: &[f64; 3]) -> Option<&[u16]> {
        let c = [0, 1, 2].map(|a| (query[a] - self.origin[a]) / self.cell);
        if (0..3).any(|a| !(c[a] >= 0.0 && c[a] < self.dims[a] as f64)) {
            return None;
        }
        let v = (c[0] as usize * self.dims[1] + c[1] as usize) * self.dims[2] + c[2] as usize;
        Some(&self.slots[self.starts[v] as usize..self.starts[v + 1] as usize])
    }

    /// [`NeighbourIndex::nearest_within`] for this halo's radius.
    pub(super) fn nearest_within(
        &self,
        index: &NeighbourIndex,
        query: &[f64; 3],
        k: usize,
        out: &mut Neighbours,
    ) {
        out.len = 0;
        if k == 0 {
            return;
        }
        let Some(list) = self.list(query) else {
            return;
        };
        let r2 = self.radius * self.radius;
        let [qx, qy, qz] = *query;
        // A slice of its own, so that its pointer and length stay in registers (read
        // through `index`, they were reloaded after every store into `out`).
        let positions: &[[f64; 3]] = &index.positions;
        let mut found = 0usize;
        for chunk in list.chunks(CHUNK) {
            out.reserve(found, CHUNK);
            let d: &mut [f64; CHUNK] = (&mut out.distance_sq[found..found + CHUNK])
                .try_into()
                .expect("reserved");
            let s: &mut [u32; CHUNK] = (&mut out.slot[found..found + CHUNK])
                .try_into()
                .expect("reserved");
            // As in the main grid: the same distance arithmetic, branch-free append.
            let mut n = 0;
            for &slot in chunk {
                let p = positions[usize::from(slot)];
                let dx = p[0] - qx;
                let dy = p[1] - qy;
                let dz = p[2] - qz;
                let d2 = dx * dx + dy * dy + dz * dz;
                d[n % CHUNK] = d2;
                s[n % CHUNK] = u32::from(slot);
                n += usize::from(d2 < r2);
            }
            found += n;
        }
        out.len = found;
        if found > k {
            out.select(k, r2, &index.index);
        }
    }
}

/// The bounding box of `positions` widened by `margin` on every side, or `None` when a
/// coordinate is not finite.
fn widened_bounds(positions: &[[f64; 3]], margin: f64) -> Option<([f64; 3], [f64; 3])> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        for a in 0..3 {
            lo[a] = lo[a].min(p[a] - margin);
            hi[a] = hi[a].max(p[a] + margin);
        }
    }
    Some((lo, hi))
}
