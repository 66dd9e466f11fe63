//! Halo lists: for models with many queries in a step, per voxel of half the radius
//! every point that can be within the radius of a query inside it, in one list (see the
//! parent module).

use std::ops::RangeInclusive;

use super::{voxel_starts, NeighbourIndex, Neighbours, GAP_SLACK, MARGIN};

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
    /// The slots' coordinates, `[x, y, z, 0]` per slot: one vector load per candidate.
    pub(super) coordinates: Vec<[f64; 4]>,
}

/// Halo lists are built only for models of at most this many points (slots are `u16`)
/// and grids of at most this many voxels per point.
const HALO_MAX_POINTS: usize = u16::MAX as usize;
const HALO_MAX_VOXELS_PER_POINT: usize = 128;

impl Halo {
    /// The lists for `radius`, or `None` when the model is too large for them.
    pub(super) fn new(index: &NeighbourIndex, radius: f64) -> Option<Self> {
        let positions = index.slot_locations();
        let n = positions.len();
        if n == 0 || n > HALO_MAX_POINTS || !(radius > 0.0 && radius.is_finite()) {
            return None;
        }
        let cell = radius / 2.0;
        // Every query with a point within `radius` lies within `radius` of the points'
        // bounding box; the grid covers that box (queries outside find nothing).
        let (lo, hi) = widened_bounds(&positions, radius * 1.01)?;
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
            coordinates: positions.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect(),
        };
        let pairs = halo.voxel_slot_pairs(&positions, halo.reach(&hi));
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
        // Room for the whole list, and a group's four entries past the last found.
        out.reserve(0, list.len() + super::BLOCK);
        let found = scan(&self.coordinates, list, query, r2, out);
        out.len = found;
        if found > k {
            out.select(k, r2, &index.index);
        }
    }
}

/// Without vector instructions, [`scan`] is the portable loop.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
use scan_portable as scan;

/// The in-radius candidates of `list` for `query`, appended to `out` (reserved for the
/// list) in list order; returns how many. Each squared distance is `(dx^2 + dy^2) +
/// dz^2` (`d = p - q`), tested with `d2 < r2`, as in the main grid.
///
/// Portable version: a branch-free append, every candidate written, the count advanced
/// only for those in radius.
#[cfg(any(test, not(all(target_arch = "x86_64", target_feature = "avx2"))))]
#[inline]
fn scan_portable(
    coordinates: &[[f64; 4]],
    list: &[u16],
    query: &[f64; 3],
    r2: f64,
    out: &mut Neighbours,
) -> usize {
    let [qx, qy, qz] = *query;
    let distances = &mut out.distance_sq[..list.len()];
    let slots = &mut out.slot[..list.len()];
    let mut found = 0usize;
    for (t, &slot) in list.iter().enumerate() {
        let p = coordinates[usize::from(slot)];
        let dx = p[0] - qx;
        let dy = p[1] - qy;
        let dz = p[2] - qz;
        let d2 = dx * dx + dy * dy + dz * dz;
        // `found <= t`: the entry is written at the front, counted if in radius.
        distances[found.min(t)] = d2;
        slots[found.min(t)] = u32::from(slot);
        found += usize::from(d2 < r2);
    }
    found
}

/// [`scan_portable`]'s AVX2 version: per group of four candidates, each one's `[x, y,
/// z, 0]` in one vector load, their squared differences from the query transposed into
/// x, y and z vectors (moves only, so the sums are the portable loop's bits), and the
/// main grid's packing append. The last group repeats its last slot in lanes that are
/// masked off.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline]
fn scan(
    coordinates: &[[f64; 4]],
    list: &[u16],
    query: &[f64; 3],
    r2: f64,
    out: &mut Neighbours,
) -> usize {
    use super::BLOCK;
    let [qx, qy, qz] = *query;
    let q = safe_arch::m256d::from([qx, qy, qz, 0.0]);
    let r2 = safe_arch::set_splat_m256d(r2);
    // Every group writes BLOCK entries from the found count, at most the list's length.
    let room = list.len() + BLOCK;
    let (distances, slots) = (&mut out.distance_sq[..room], &mut out.slot[..room]);
    let groups = list.chunks_exact(BLOCK);
    let rest = groups.remainder();
    let mut found = 0usize;
    for g in groups {
        let block = block_at(distances, slots, found);
        found += append_group(coordinates, q, r2, [g[0], g[1], g[2], g[3]], BLOCK, block);
    }
    if let Some(&last) = rest.last() {
        let group = std::array::from_fn(|t| rest.get(t).copied().unwrap_or(last));
        let block = block_at(distances, slots, found);
        found += append_group(coordinates, q, r2, group, rest.len(), block);
    }
    found
}

/// The four entries of `distances` and `slots` from `found`, as one group's output
/// (`Neighbours::block_at` on local slices, whose lengths then stay in registers).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn block_at<'a>(
    distances: &'a mut [f64],
    slots: &'a mut [u32],
    found: usize,
) -> super::BlockOut<'a> {
    use super::BLOCK;
    super::BlockOut {
        distance_sq: (&mut distances[found..found + BLOCK])
            .try_into()
            .expect("room"),
        slot: (&mut slots[found..found + BLOCK]).try_into().expect("room"),
    }
}

/// One group of [`scan`]: the squared distances of the four `slots` from `q` (their
/// fourth lanes are 0 - 0), and the first `valid` of them in radius appended to `out`.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn append_group(
    coordinates: &[[f64; 4]],
    q: safe_arch::m256d,
    r2: safe_arch::m256d,
    slots: [u16; super::BLOCK],
    valid: usize,
    out: super::BlockOut<'_>,
) -> usize {
    use safe_arch::*;
    let squares = |slot: u16| {
        let d = sub_m256d(load_unaligned_m256d(&coordinates[usize::from(slot)]), q);
        mul_m256d(d, d)
    };
    let (a, b, c, d) = (
        squares(slots[0]),
        squares(slots[1]),
        squares(slots[2]),
        squares(slots[3]),
    );
    // (ax bx az bz), (ay by 0 0), (cx dx cz dz), (cy dy 0 0).
    let (ab_xz, ab_y) = (unpack_lo_m256d(a, b), unpack_hi_m256d(a, b));
    let (cd_xz, cd_y) = (unpack_lo_m256d(c, d), unpack_hi_m256d(c, d));
    let x = permute2z_m256d::<0x20>(ab_xz, cd_xz);
    let y = permute2z_m256d::<0x20>(ab_y, cd_y);
    let z = permute2z_m256d::<0x31>(ab_xz, cd_xz);
    let d2 = add_m256d(add_m256d(x, y), z);
    let slots = m128i::from([
        i32::from(slots[0]),
        i32::from(slots[1]),
        i32::from(slots[2]),
        i32::from(slots[3]),
    ]);
    super::append_in_radius(d2, r2, slots, valid, out)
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

#[cfg(test)]
mod tests {
    use super::super::BLOCK;
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The halo scan (the vector version in an AVX2 build) finds the same entries, in
    /// the same order and with the same bits, as the portable loop: lattice coordinates
    /// (squared distances equal to r2 exactly), NaN coordinates and queries, repeated
    /// slots, and every list length of a group.
    #[test]
    fn the_scan_equals_the_portable_loop() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        // Lattice values (exact sums, ties at r2 = 1) and arbitrary ones (where a
        // different order of the sums would show in the bits).
        let value = |rng: &mut ChaCha8Rng| match rng.gen_range(0..16) {
            0 => f64::NAN,
            v @ 1..=11 => f64::from(v - 6) * 0.25,
            _ => rng.gen_range(-1.3..1.3),
        };
        let points = 40;
        let coordinates: Vec<[f64; 4]> = (0..points)
            .map(|_| [value(&mut rng), value(&mut rng), value(&mut rng), 0.0])
            .collect();
        let (mut out, mut portable) = (Neighbours::default(), Neighbours::default());
        for trial in 0..20_000 {
            let query = [0, 1, 2].map(|_| value(&mut rng));
            let len = rng.gen_range(0..=13);
            let list: Vec<u16> = (0..len).map(|_| rng.gen_range(0..points as u16)).collect();
            out.reserve(0, list.len() + BLOCK);
            portable.reserve(0, list.len() + BLOCK);
            let n = scan(&coordinates, &list, &query, 1.0, &mut out);
            let np = scan_portable(&coordinates, &list, &query, 1.0, &mut portable);
            assert_eq!(n, np, "trial {trial}");
            let bits = |d: &[f64]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&out.distance_sq[..n]),
                bits(&portable.distance_sq[..n]),
                "trial {trial}"
            );
            assert_eq!(out.slot[..n], portable.slot[..n], "trial {trial}");
        }
    }
}
