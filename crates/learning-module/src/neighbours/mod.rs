//! The radius-bounded k-nearest-neighbour query of the evidence update (ALGORITHM.md 3.8,
//! 4.3 step 3) on a uniform voxel grid, built once per model.
//!
//! Why not the k-d tree: 4.3 only uses neighbours closer than `max_match_distance`, so
//! the query is "the `k` nearest stored points among those with `|x_j - x_k|^2 < r^2`"
//! (the in-radius part of the unbounded k nearest of 3.8; see
//! [`crate::ObjectModel::nearest_within`]). A grid answers that with a few contiguous
//! scans and no allocation: points are stored sorted by voxel (x-major, z fastest), so
//! the candidates of a query are, per `(x, y)` column of voxels near the query, one run
//! of consecutive slots; the grid keeps the locations in x, y and z columns as well, so
//! the distances of a run are computed in whole vector lanes, and the in-radius ones
//! packed into the found buffer by a table permutation (AVX2 through `safe_arch`; a
//! portable loop elsewhere, tested to agree). For objects with many
//! queries in a step, *halo lists* (built on
//! first use, about 230 bytes per point) give per voxel of half the radius every point
//! that can be in radius of a query inside it, in one list: about half the candidates
//! of the 3 x 3 x 3 voxel block and no run bookkeeping. Their scan loads each
//! candidate's `[x, y, z, 0]` as one vector and transposes four of them into the
//! main grid's distance vector and packing append.
//!
//! Among the candidates in radius, the `k` nearest are selected by buckets of the
//! squared distances (the bucket is monotone in the distance, so only the boundary
//! bucket needs ordering), without sorting: the boundary bucket is found by a
//! branch-free binary search over byte-comparison lane masks, and the partition
//! follows the same masks. The caller only takes a maximum over them,
//! so their order does not matter.
//!
//! Exactness: the grid only chooses which points are *looked at*, always a superset of
//! the points within the radius (the query interval is widened by a relative 1e-6,
//! and points and interval ends are placed in voxels by one monotone map; the column
//! gap test keeps a slack of 1e-12 of the coordinates' magnitude, far above
//! rounding, so it holds for any radius and coordinate scale). Each candidate's
//! squared distance is computed exactly as kiddo
//! computes it (`(dx^2 + dy^2) + dz^2`, `d = p - q`) and tested with the same strict
//! `<`, and the `k` smallest are kept. So the result is the same set as the k-d tree's,
//! except for points at exactly equal distance at the `k`-th place, where kiddo keeps
//! whichever its tree visits first and this index keeps the lowest point index
//! (ALGORITHM.md 3.8: ties may come in any order). That order is a total order, so
//! results never depend on threads or on how the index was built.

use std::sync::OnceLock;

use crate::evidence::FeatureColumns;

mod cost;
mod halo;
mod select;

use halo::Halo;

/// Voxel edge used for models (m): the benchmark `max_match_distance` (0.01 m,
/// ALGORITHM.md 4), so a query scans 3 x 3 runs of 3 voxels. Any positive value gives
/// the same results.
pub(crate) const DEFAULT_CELL: f64 = 0.01;

/// Widening of the scanned ranges, relative to the radius.
const MARGIN: f64 = 1e-6;

/// Slack of the column gap test, relative to the coordinates' magnitude (rounding is
/// about 1e-16 of it).
const GAP_SLACK: f64 = 1e-12;

/// The slack the found buffer keeps past what a scan asks for (and its least growth
/// step).
const CHUNK: usize = 64;

/// Slots per block of the main grid's scan: the coordinate columns are padded by this
/// many entries so that every run is read in whole blocks (one vector of distances).
const BLOCK: usize = 4;

/// The index over one model's points; the per-point data the evidence update reads is
/// copied in slot order (grid order), so neighbours are close in memory.
#[derive(Debug, Clone, Default)]
pub(crate) struct NeighbourIndex {
    cell: f64,
    /// `1 / cell`: points and query ranges are placed in voxels through it.
    inverse_cell: f64,
    /// The largest `|origin| + dims * cell` over the axes, the magnitude the column
    /// gaps' rounding slack is relative to.
    extent: f64,
    origin: [f64; 3],
    /// Voxels along x, y and z.
    dims: [usize; 3],
    /// Voxel `(ix * dims[1] + iy) * dims[2] + iz` holds slots `starts[v]..starts[v + 1]`.
    starts: Vec<u32>,
    /// The locations in slot order by coordinate (x, y, z columns), each followed by
    /// `BLOCK` padding entries, for the main grid's vectorised scan and the evidence
    /// update (the halo lists keep their own `[x, y, z, 0]` copy).
    columns: [Vec<f64>; 3],
    /// The model's point index of each slot.
    index: Vec<u32>,
    normals: Vec<[f64; 3]>,
    dir1: Vec<[f64; 3]>,
    pose_fully_defined: Vec<bool>,
    /// Non-pose features, for the per-step feature evidence in slot order.
    features: FeatureColumns,
    /// The halo lists of the evidence update's radius, built on first use.
    halo: OnceLock<Option<Halo>>,
}

/// The per-slot data of a [`NeighbourIndex`] that the evidence update reads, as slices
/// of their own: a loop over neighbours then keeps their pointers and lengths in
/// registers (read through the index, they were reloaded at every neighbour).
#[derive(Debug, Clone, Copy)]
pub(crate) struct SlotData<'a> {
    columns: [&'a [f64]; 3],
    normals: &'a [[f64; 3]],
    dir1: &'a [[f64; 3]],
    pose_fully_defined: &'a [bool],
}

impl SlotData<'_> {
    /// Location of `slot`.
    #[inline]
    pub(crate) fn location(&self, slot: u32) -> [f64; 3] {
        let s = slot as usize;
        [self.columns[0][s], self.columns[1][s], self.columns[2][s]]
    }

    /// Normal of `slot`.
    #[inline]
    pub(crate) fn normal(&self, slot: u32) -> &[f64; 3] {
        &self.normals[slot as usize]
    }

    /// First curvature direction of `slot`.
    #[inline]
    pub(crate) fn dir1(&self, slot: u32) -> &[f64; 3] {
        &self.dir1[slot as usize]
    }

    /// `pose_fully_defined` of `slot`.
    #[inline]
    pub(crate) fn pose_fully_defined(&self, slot: u32) -> bool {
        self.pose_fully_defined[slot as usize]
    }
}

/// A model's per-point data, in point order, to build a [`NeighbourIndex`] from.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PointColumns<'a> {
    pub locations: &'a [[f64; 3]],
    pub normals: &'a [[f64; 3]],
    pub dir1: &'a [[f64; 3]],
    pub pose_fully_defined: &'a [bool],
    pub hsv: &'a [Option<[f64; 3]>],
    pub principal_curvatures_log: &'a [Option<[f64; 2]>],
}

/// Reusable buffers of [`NeighbourIndex::nearest_within`]: after a query, the found
/// neighbours, in no particular order.
#[derive(Debug, Clone, Default)]
pub(crate) struct Neighbours {
    /// Squared distances and slots of the found (two columns, so that a scan appends
    /// whole vectors); the first `len` are valid.
    distance_sq: Vec<f64>,
    slot: Vec<u32>,
    len: usize,
    /// The bucket of each found entry in [`Self::select`].
    buckets: Vec<u8>,
    /// The entries of the boundary bucket in [`Self::select`].
    boundary: Vec<(f64, u32)>,
}

/// One found neighbour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Neighbour {
    /// Squared Euclidean distance to the query.
    pub distance_sq: f64,
    /// Position in the index (for [`NeighbourIndex::location`] and friends).
    pub slot: u32,
}

impl Neighbours {
    /// The neighbours found by the last query.
    #[inline]
    pub(crate) fn iter(&self) -> impl Iterator<Item = Neighbour> + '_ {
        self.distance_sq[..self.len]
            .iter()
            .zip(&self.slot[..self.len])
            .map(|(&distance_sq, &slot)| Neighbour { distance_sq, slot })
    }

    /// Makes room for `extra` more entries after the first `found`, plus `CHUNK` of
    /// slack.
    #[inline]
    fn reserve(&mut self, found: usize, extra: usize) {
        let need = found + extra + CHUNK;
        if self.distance_sq.len() < need {
            let len = need.max(2 * self.distance_sq.len());
            self.distance_sq.resize(len, 0.0);
            self.slot.resize(len, 0);
        }
    }

    /// Number found by the last query.
    #[cfg(any(test, feature = "bench-internals"))]
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// True when the last query found nothing.
    pub(crate) fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl NeighbourIndex {
    /// An index over `locations` (with the evidence-update data of each point) with
    /// voxels of about `cell` m; the voxel grows when the model's extent would need
    /// more than `max(32768, 16 N)` voxels.
    pub(crate) fn new(points: PointColumns<'_>, cell: f64) -> Self {
        let n = points.locations.len();
        assert!(
            n < u32::MAX as usize,
            "too many points for the neighbour index"
        );
        let cell = if cell > 0.0 && cell.is_finite() {
            cell
        } else {
            1.0
        };
        if n == 0 {
            return Self {
                cell,
                inverse_cell: 1.0 / cell,
                starts: vec![0],
                ..Self::default()
            };
        }
        let (lo, hi) = finite_bounds(points.locations);
        let (cell, dims) = grid_dims(&lo, &hi, cell, (16 * n).max(1 << 15));
        let mut grid = Self {
            cell,
            inverse_cell: 1.0 / cell,
            origin: lo,
            dims,
            extent: (0..3)
                .map(|a| lo[a].abs() + dims[a] as f64 * cell)
                .fold(0.0, f64::max),
            ..Self::default()
        };
        let voxels: Vec<usize> = points.locations.iter().map(|p| grid.voxel(p)).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by_key(|&i| (voxels[i as usize], i));
        grid.starts = voxel_starts(dims[0] * dims[1] * dims[2], voxels.iter().copied());
        grid.fill_slots(&points, order);
        grid
    }

    /// The locations in slot order, from the columns.
    fn slot_locations(&self) -> Vec<[f64; 3]> {
        let [xs, ys, zs] = &self.columns;
        (0..self.index.len())
            .map(|s| [xs[s], ys[s], zs[s]])
            .collect()
    }

    /// The voxel of a point (a coordinate that is not finite counts as 0), clamped to
    /// the grid.
    fn voxel(&self, p: &[f64; 3]) -> usize {
        let dims = self.dims;
        let [ix, iy, iz] =
            [0, 1, 2].map(|a| self.axis_cell(a, finite_or_zero(p[a])).min(dims[a] - 1));
        (ix * dims[1] + iy) * dims[2] + iz
    }

    /// Copies the per-point data of `points` into the slots, slot `s` holding point
    /// `order[s]`, and pads the coordinate columns by [`BLOCK`] entries.
    fn fill_slots(&mut self, points: &PointColumns<'_>, order: Vec<u32>) {
        for &i in &order {
            let i = i as usize;
            for (column, v) in self.columns.iter_mut().zip(points.locations[i]) {
                column.push(v);
            }
            self.normals.push(points.normals[i]);
            self.dir1.push(points.dir1[i]);
            self.pose_fully_defined.push(points.pose_fully_defined[i]);
        }
        for column in &mut self.columns {
            column.extend([0.0; BLOCK]);
        }
        self.features = FeatureColumns::new(order.iter().map(|&i| {
            (
                points.hsv[i as usize].as_ref(),
                points.principal_curvatures_log[i as usize].as_ref(),
            )
        }));
        self.index = order;
    }

    /// The voxel coordinate of `v` along `axis`, truncated toward zero (so at least 0
    /// for points of the model). Points and query ranges go through this one map,
    /// `(v - origin) * inverse_cell` rounded, which is monotone in `v`: a point
    /// between the rounded ends of a query's interval lies in the voxel range of those
    /// ends, whatever the coordinates' magnitude.
    #[inline]
    fn axis_cell(&self, axis: usize, v: f64) -> usize {
        self.axis_position(axis, v) as usize
    }

    /// `(v - origin) * inverse_cell`, the unrounded voxel coordinate of [`Self::axis_cell`].
    #[inline]
    fn axis_position(&self, axis: usize, v: f64) -> f64 {
        (v - self.origin[axis]) * self.inverse_cell
    }

    /// The per-slot data the evidence update reads (location, normal, edge direction,
    /// whether the pose is fully defined), as slices.
    #[inline]
    pub(crate) fn slot_data(&self) -> SlotData<'_> {
        SlotData {
            columns: self.columns.each_ref().map(Vec::as_slice),
            normals: &self.normals,
            dir1: &self.dir1,
            pose_fully_defined: &self.pose_fully_defined,
        }
    }

    /// The model's point index of each slot.
    pub(crate) fn slot_index(&self) -> &[u32] {
        &self.index
    }

    /// The stored non-pose features in slot order.
    pub(crate) fn features(&self) -> &FeatureColumns {
        &self.features
    }

    /// The voxel range along `axis` that holds every point within `m` of `q`
    /// (inclusive), or `None` when it misses the grid.
    #[inline]
    fn range(&self, axis: usize, q: f64, m: f64) -> Option<(usize, usize)> {
        let last = self.dims[axis] - 1;
        // Casts saturate: below the grid gives 0, so only an upper end below the
        // origin (or NaN) misses; the lower end is clamped by the cast itself.
        // The same map as the points' voxels (see `axis_cell`), at the rounded ends
        // `q - m` and `q + m`, between which every point within the radius lies.
        let hi_raw = self.axis_position(axis, q + m);
        if hi_raw.is_nan() || hi_raw < 0.0 {
            return None;
        }
        let lo = self.axis_cell(axis, q - m);
        let hi = (hi_raw as usize).min(last);
        (lo <= hi).then_some((lo, hi))
    }

    /// [`Self::nearest_within`] through the halo lists of `radius` (built on the first
    /// call; a model too large for them, or another radius, uses the main grid). The
    /// same neighbours either way. Inlined: the evidence update calls it once per
    /// tested hypothesis.
    #[inline]
    pub(crate) fn nearest_within_cached(
        &self,
        query: &[f64; 3],
        k: usize,
        radius: f64,
        out: &mut Neighbours,
    ) {
        match self.halo.get_or_init(|| Halo::new(self, radius)) {
            Some(halo) if halo.radius == radius => halo.nearest_within(self, query, k, out),
            _ => self.nearest_within(query, k, radius, out),
        }
    }

    /// The slack of [`Self::gap`] for `query`: far above the rounding of the voxel
    /// intervals' ends and of the points' voxels, relative to the coordinates'
    /// magnitude.
    #[inline(always)]
    fn gap_slack(&self, query: &[f64; 3]) -> f64 {
        let [qx, qy, qz] = *query;
        GAP_SLACK * (qx.abs().max(qy.abs()).max(qz.abs()) + self.extent)
    }

    /// Squared distance from `q` to voxel `i`'s interval along `axis`, less `slack`
    /// ([`Self::gap_slack`]), so that a column is skipped only when no point in it can
    /// be within the radius. (A NaN gap is not skipped; voxel indices are below 2^63,
    /// where the signed conversion is exact.)
    #[inline(always)]
    fn gap(&self, axis: usize, i: usize, q: f64, slack: f64) -> f64 {
        let lo = self.origin[axis] + i as i64 as f64 * self.cell;
        let (below, above) = (lo - q, q - (lo + self.cell));
        let g = if below > above { below } else { above } - slack;
        let g = if g > 0.0 { g } else { 0.0 };
        g * g
    }

    /// The `k` nearest points with `|p - query|^2 < radius^2` (strict) under the order
    /// (squared distance, point index), into `out` in no particular order.
    pub(crate) fn nearest_within(
        &self,
        query: &[f64; 3],
        k: usize,
        radius: f64,
        out: &mut Neighbours,
    ) {
        out.len = 0;
        if k == 0 || self.index.is_empty() {
            return;
        }
        let r2 = radius * radius;
        // Conservative ranges: every point within `radius` lies in them.
        let m = radius.abs() * (1.0 + MARGIN);
        let [qx, qy, qz] = *query;
        let (Some((x0, x1)), Some((y0, y1)), Some((z0, z1))) = (
            self.range(0, qx, m),
            self.range(1, qy, m),
            self.range(2, qz, m),
        ) else {
            return;
        };
        let slack = self.gap_slack(query);
        let gap = |axis: usize, i: usize, q: f64| self.gap(axis, i, q, slack);
        let m2 = m * m;
        let [xs, ys, zs] = &self.columns;
        let scan = BlockScan::new(query, r2);
        let mut found = 0usize;
        for ix in x0..=x1 {
            let gx = gap(0, ix, qx);
            for iy in y0..=y1 {
                // Columns whose xy distance alone exceeds the radius hold nothing.
                if gx + gap(1, iy, qy) > m2 {
                    continue;
                }
                let column = (ix * self.dims[1] + iy) * self.dims[2];
                let a = self.starts[column + z0] as usize;
                let b = self.starts[column + z1 + 1] as usize;
                out.reserve(found, b - a);
                // Whole blocks of BLOCK slots over the padded columns, so that every
                // loop but the one over blocks has a fixed trip count (runs are short
                // and of varying length; data-dependent loop exits cost more than the
                // distances past the run, which are computed and not counted).
                let mut j = a;
                while j < b {
                    let block = Block {
                        xyz: [xs, ys, zs].map(|c| {
                            <[f64; BLOCK]>::try_from(&c[j..j + BLOCK]).expect("padded column")
                        }),
                        first: j,
                        valid: b - j,
                    };
                    found += append_block(&scan, &block, out.block_at(found));
                    j += BLOCK;
                }
            }
        }
        out.len = found;
        if found > k {
            out.select(k, r2, &self.index);
        }
    }
}

/// `v`, or 0 when it is not finite (how the grid places such coordinates).
#[inline]
fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// The bounding box of `locations`, coordinates that are not finite counted as 0.
fn finite_bounds(locations: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in locations {
        for a in 0..3 {
            lo[a] = lo[a].min(finite_or_zero(p[a]));
            hi[a] = hi[a].max(finite_or_zero(p[a]));
        }
    }
    (lo, hi)
}

/// The voxel edge and the voxels along x, y and z of a grid over `lo..=hi`: `cell`,
/// doubled until the grid has at most `max_voxels` voxels.
fn grid_dims(lo: &[f64; 3], hi: &[f64; 3], mut cell: f64, max_voxels: usize) -> (f64, [usize; 3]) {
    loop {
        // (Casts saturate; a span beyond usize doubles the voxel until it fits.)
        let d = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell) as usize).saturating_add(1));
        if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= max_voxels {
            return (cell, d);
        }
        cell *= 2.0;
    }
}

/// The first entry of each of `total` voxels in a list sorted by voxel, of entries in
/// the voxels `voxels` (the prefix sums of a counting sort): voxel `v` holds entries
/// `starts[v]..starts[v + 1]`.
fn voxel_starts(total: usize, voxels: impl Iterator<Item = usize>) -> Vec<u32> {
    let mut starts = vec![0u32; total + 1];
    for v in voxels {
        starts[v + 1] += 1;
    }
    for v in 0..total {
        starts[v + 1] += starts[v];
    }
    starts
}

/// A query of the main grid's scan: the point and the squared radius that
/// [`append_block`] tests each block against.
#[derive(Debug, Clone, Copy)]
struct BlockScan {
    query: [f64; 3],
    r2: f64,
}

impl BlockScan {
    fn new(query: &[f64; 3], r2: f64) -> Self {
        Self { query: *query, r2 }
    }
}

/// One block of the main grid's scan: the x, y and z coordinates of [`BLOCK`]
/// consecutive slots from slot `first`, of which the first `valid` lie in the run.
#[derive(Debug, Clone, Copy)]
struct Block {
    xyz: [[f64; BLOCK]; 3],
    first: usize,
    valid: usize,
}

/// Where [`append_block`] writes one block's found entries: [`BLOCK`] squared distances
/// and slots from the first free entry of the found buffer.
#[derive(Debug)]
struct BlockOut<'a> {
    distance_sq: &'a mut [f64; BLOCK],
    slot: &'a mut [u32; BLOCK],
}

impl Neighbours {
    /// The [`BLOCK`] entries of the found buffer from `found` (reserved beforehand).
    #[inline]
    fn block_at(&mut self, found: usize) -> BlockOut<'_> {
        BlockOut {
            distance_sq: (&mut self.distance_sq[found..found + BLOCK])
                .try_into()
                .expect("reserved"),
            slot: (&mut self.slot[found..found + BLOCK])
                .try_into()
                .expect("reserved"),
        }
    }
}

/// Without vector instructions, [`append_block`] is the portable loop.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
use append_block_portable as append_block;

/// The distance test and append of one `block` of the main grid for `scan`:
/// `(dx^2 + dy^2) + dz^2` for each slot (`d = p - q`, as everywhere), and the slots
/// with `d2 < r2` among the first `valid` moved to the front of `out`. Returns how
/// many. Entries past the count are overwritten scratch.
///
/// Portable version: a branch-free append, every candidate written, the count
/// advanced only for those in radius and in the run (`n <= t < BLOCK`).
#[cfg(any(test, not(all(target_arch = "x86_64", target_feature = "avx2"))))]
#[inline]
fn append_block_portable(scan: &BlockScan, block: &Block, out: BlockOut<'_>) -> usize {
    let [qx, qy, qz] = scan.query;
    let [x, y, z] = &block.xyz;
    let mut n = 0;
    for t in 0..BLOCK {
        let dx = x[t] - qx;
        let dy = y[t] - qy;
        let dz = z[t] - qz;
        let d2 = dx * dx + dy * dy + dz * dz;
        out.distance_sq[n % BLOCK] = d2;
        out.slot[n % BLOCK] = (block.first + t) as u32;
        n += usize::from((d2 < scan.r2) & (t < block.valid));
    }
    n
}

/// [`append_block_portable`]'s AVX2 version: the four distances in one vector (the
/// same operations, so the same bits), the in-radius mask, and a table permutation
/// that packs the selected distances and slots to the front of one vector store each.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline]
fn append_block(scan: &BlockScan, block: &Block, out: BlockOut<'_>) -> usize {
    use safe_arch::*;
    let [qx, qy, qz] = scan.query;
    let [x, y, z] = &block.xyz;
    let dx = sub_m256d(load_unaligned_m256d(x), set_splat_m256d(qx));
    let dy = sub_m256d(load_unaligned_m256d(y), set_splat_m256d(qy));
    let dz = sub_m256d(load_unaligned_m256d(z), set_splat_m256d(qz));
    let d2 = add_m256d(
        add_m256d(mul_m256d(dx, dx), mul_m256d(dy, dy)),
        mul_m256d(dz, dz),
    );
    // Slots as 32-bit lanes: the same bits for any slot below 2^32.
    let slots = add_i32_m128i(
        set_splat_i32_m128i(block.first as i32),
        m128i::from([0i32, 1, 2, 3]),
    );
    append_in_radius(d2, set_splat_m256d(scan.r2), slots, block.valid, out)
}

/// The lanes of `d2` below `r2` among the first `valid`, with their `slots`, moved to the
/// front of `out` by a table permutation (one vector store each); returns how many.
/// Shared by the main grid's blocks and the halo lists' groups.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn append_in_radius(
    d2: safe_arch::m256d,
    r2: safe_arch::m256d,
    slots: safe_arch::m128i,
    valid: usize,
    out: BlockOut<'_>,
) -> usize {
    use safe_arch::*;
    // Ordered, non-signalling `<`: NaN is never in radius, as with `d2 < r2`.
    let inside = cmp_op_mask_m256d::<{ cmp_op!(LessThanOrdered) }>(d2, r2);
    let mask = (move_mask_m256d(inside) as usize) & VALID_LANES[valid.min(BLOCK)];
    let packed = shuffle_av_i32_all_m256(cast_to_m256_from_m256d(d2), m256i::from(PACK_F64[mask]));
    store_unaligned_m256d(out.distance_sq, cast_to_m256d_from_m256(packed));
    let packed =
        shuffle_av_f32_all_m128(cast_to_m128_from_m128i(slots), m128i::from(PACK_U32[mask]));
    *out.slot = <[u32; BLOCK]>::from(cast_to_m128i_from_m128(packed));
    mask.count_ones() as usize
}

/// The lanes of a block that lie in the run (or of a halo list's last group that hold
/// its candidates), by the number that do (1 to 4).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const VALID_LANES: [usize; BLOCK + 1] = [0b0000, 0b0001, 0b0011, 0b0111, 0b1111];

/// For each 4-bit lane mask, the 32-bit source lanes that move the selected f64 lanes
/// to the front, in order (pairs of halves), and the same for 32-bit lanes.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const PACK_F64: [[i32; 8]; 16] = pack_tables().0;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const PACK_U32: [[i32; 4]; 16] = pack_tables().1;

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const fn pack_tables() -> ([[i32; 8]; 16], [[i32; 4]; 16]) {
    let mut f64s = [[0i32; 8]; 16];
    let mut u32s = [[0i32; 4]; 16];
    let mut mask = 0usize;
    while mask < 16 {
        let mut out = 0;
        let mut lane = 0i32;
        while lane < 4 {
            if mask & (1 << lane) != 0 {
                f64s[mask][2 * out] = 2 * lane;
                f64s[mask][2 * out + 1] = 2 * lane + 1;
                u32s[mask][out] = lane;
                out += 1;
            }
            lane += 1;
        }
        mask += 1;
    }
    (f64s, u32s)
}

#[cfg(test)]
mod tests {
    use super::bench_internals::{cloud, test_index};
    use super::select::{lanes_below, lanes_below_portable, BUCKETS, BUCKET_PAD, MASK_LANES};
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The sort key of a candidate: by squared distance, then point index. Squared
    /// distances are finite and `>= +0` here, so their bit patterns order like the values.
    fn key(distance_sq: f64, index: u32, slot: u32) -> u128 {
        (u128::from(distance_sq.to_bits()) << 64) | (u128::from(index) << 32) | u128::from(slot)
    }

    /// The keys of a query's result in [`brute`]'s form, sorted, after checking that
    /// each squared distance is the one brute force computes.
    fn found_keys(index: &NeighbourIndex, out: &Neighbours, query: &[f64; 3]) -> Vec<u128> {
        let mut keys: Vec<u128> = out
            .iter()
            .map(|n| {
                let p = index.slot_data().location(n.slot);
                let d = [p[0] - query[0], p[1] - query[1], p[2] - query[2]];
                assert_eq!(n.distance_sq, d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
                key(n.distance_sq, index.slot_index()[n.slot as usize], 0)
            })
            .collect();
        keys.sort_unstable();
        keys
    }

    fn brute(points: &[[f64; 3]], q: &[f64; 3], k: usize, radius: f64) -> Vec<u128> {
        let mut keys: Vec<u128> = points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                (d2 < radius * radius).then_some((d2, i as u32))
            })
            .map(|(d2, i)| key(d2, i, 0))
            .collect();
        keys.sort_unstable();
        keys.truncate(k);
        keys
    }

    /// The grid query equals a brute-force search under the (distance, index) order,
    /// for every voxel size (including coarse and degenerate ones), with ties.
    #[test]
    fn grid_query_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut points = cloud(&mut rng, 1500);
        // Exact duplicates and a lattice: ties at the k-th place.
        let copies: Vec<[f64; 3]> = points.iter().take(100).copied().collect();
        points.extend(copies);
        for i in 0..5 {
            for j in 0..5 {
                points.push([0.002 * i as f64, 1.5 + 0.002 * j as f64, 0.035]);
            }
        }
        let mut out = Neighbours::default();
        for cell in [0.01, 0.004, 0.037, 1e-9, 5.0] {
            let index = test_index(&points, cell);
            for q in 0..2000 {
                let query = if q % 4 == 0 {
                    points[rng.gen_range(0..points.len())]
                } else {
                    let p = points[rng.gen_range(0..points.len())];
                    p.map(|v| v + rng.gen_range(-0.015..0.015))
                };
                for (k, r) in [(10, 0.01), (1, 0.004), (40, 0.02), (3, 0.0), (10, 0.01)] {
                    for cached in [false, true] {
                        // The halo lists are built for the first radius (0.01); the others
                        // use the main grid.
                        if cached {
                            index.nearest_within_cached(&query, k, r, &mut out);
                        } else {
                            index.nearest_within(&query, k, r, &mut out);
                        }
                        let got = found_keys(&index, &out, &query);
                        assert_eq!(got, brute(&points, &query, k, r), "cell {cell} k {k} r {r}");
                    }
                }
            }
        }
    }

    /// The grid query equals brute force at extreme scales: radii far below the
    /// coordinates' rounding (where an inconsistent voxel map or an unslacked column
    /// gap would skip a point at distance 0), coordinates near voxel edges, large
    /// offsets, NaN queries and an empty model.
    #[test]
    fn grid_query_is_exact_at_extreme_scales() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut out = Neighbours::default();
        for offset in [0.0, 1e3, 1e8, -1e10] {
            // Coordinates on and next to the edges of 1 cm and 3.7 cm voxels.
            let mut points: Vec<[f64; 3]> = Vec::new();
            for i in 0..400 {
                let edge = f64::from(i / 4) * if i % 4 < 2 { 0.01 } else { 0.037 };
                let v = if i % 2 == 0 {
                    edge
                } else {
                    edge * (1.0 - f64::EPSILON)
                };
                let c = [
                    v,
                    0.35 + rng.gen_range(-0.02..0.02),
                    0.399_999_999_999_999_97,
                ];
                points.push(c.map(|x| x + offset));
            }
            for cell in [0.01, 0.037] {
                let index = test_index(&points, cell);
                for q in 0..points.len() {
                    let query = if q % 5 == 4 {
                        [f64::NAN, points[q][1], points[q][2]]
                    } else {
                        points[q]
                    };
                    for (k, r, cached) in [
                        (3, 1e-17, false),
                        (3, 1e-12, false),
                        (10, 1e-3, false),
                        (10, 0.02, false),
                        (10, 0.02, true),
                    ] {
                        // The halo lists are built for (and used at) 0.02.
                        if cached {
                            index.nearest_within_cached(&query, k, r, &mut out);
                        } else {
                            index.nearest_within(&query, k, r, &mut out);
                        }
                        let got = found_keys(&index, &out, &query);
                        let expected = brute(&points, &query, k, r);
                        assert_eq!(
                            got, expected,
                            "offset {offset} cell {cell} r {r} halo {cached} q {q}"
                        );
                    }
                }
            }
        }
        // A span far beyond usize voxels (the voxel doubles until the grid fits).
        let far = [
            [0.0, 0.0, 0.0],
            [1e300, 0.0, 0.0],
            [-1e300, 1.0, 2.0],
            [0.005, 0.0, 0.0],
        ];
        let index = test_index(&far, 0.01);
        for query in far {
            index.nearest_within(&query, 10, 0.01, &mut out);
            let got = found_keys(&index, &out, &query);
            assert_eq!(got, brute(&far, &query, 10, 0.01));
        }
        let empty = test_index(&[], 0.01);
        empty.nearest_within(&[0.0; 3], 10, 0.01, &mut out);
        assert!(out.is_empty());
    }

    /// The block append and the lane masks (vector versions in an AVX2 build) agree
    /// with their portable versions, with exact ties at the radius, NaN coordinates
    /// and every run length of a block.
    #[test]
    fn vector_paths_equal_the_portable_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        // Coordinates on a coarse lattice, so that squared distances equal r2 exactly.
        let value = |rng: &mut ChaCha8Rng| match rng.gen_range(0..12) {
            0 => f64::NAN,
            v => f64::from(v - 6) * 0.25,
        };
        for trial in 0..20_000 {
            let query = [0, 1, 2].map(|_| value(&mut rng));
            let scan = BlockScan::new(&query, 1.0);
            let block = Block {
                xyz: [0, 1, 2].map(|_| [0, 1, 2, 3].map(|_| value(&mut rng))),
                first: rng.gen_range(0..1usize << 33) & (u32::MAX as usize),
                valid: rng.gen_range(1..=BLOCK + 2),
            };
            let (mut d, mut s) = ([0.0; BLOCK], [0u32; BLOCK]);
            let (mut dp, mut sp) = ([0.0; BLOCK], [0u32; BLOCK]);
            let out = BlockOut {
                distance_sq: &mut d,
                slot: &mut s,
            };
            let n = append_block(&scan, &block, out);
            let portable_out = BlockOut {
                distance_sq: &mut dp,
                slot: &mut sp,
            };
            let np = append_block_portable(&scan, &block, portable_out);
            assert_eq!(n, np, "trial {trial}");
            let bits = |d: &[f64]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&d[..n]), bits(&dp[..n]), "trial {trial}");
            assert_eq!(s[..n], sp[..n], "trial {trial}");
        }
        for _ in 0..2_000 {
            // Buckets and the padding after the last entry.
            let chunk: [u8; MASK_LANES] = std::array::from_fn(|_| match rng.gen_range(0..8) {
                0 => BUCKET_PAD,
                _ => rng.gen_range(0..=BUCKETS as u8),
            });
            let v = rng.gen_range(0..=BUCKETS as u8 + 1);
            assert_eq!(lanes_below(&chunk, v), lanes_below_portable(&chunk, v));
        }
    }

    /// The boundary bucket is ordered by (distance, point index) whether it holds a few
    /// entries (selection) or many (`select_nth_unstable_by`), with exact ties.
    #[test]
    fn select_orders_the_boundary_bucket_by_distance_then_index() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for (n, k, distinct) in [
            (30, 10, 3),
            (30, 10, 30),
            // About 4 equal distances per value: small boundary buckets with exact ties.
            (16, 10, 4),
            (20, 10, 6),
            (12, 10, 1),
            (64, 10, 2),
            (200, 10, 5),
        ] {
            // Point index of slot s: a shuffled permutation, so slot and index orders differ.
            let mut index: Vec<u32> = (0..n as u32).collect();
            for i in (1..n).rev() {
                index.swap(i, rng.gen_range(0..=i));
            }
            let r2 = 1.0;
            let values: Vec<f64> = (0..distinct).map(|_| rng.gen_range(0.0..r2)).collect();
            let mut out = Neighbours {
                distance_sq: (0..n).map(|_| values[rng.gen_range(0..distinct)]).collect(),
                slot: (0..n as u32).collect(),
                len: n,
                ..Neighbours::default()
            };
            let mut expected: Vec<u128> = out
                .iter()
                .map(|nb| key(nb.distance_sq, index[nb.slot as usize], nb.slot))
                .collect();
            expected.sort_unstable();
            expected.truncate(k);
            out.select(k, r2, &index);
            let mut got: Vec<u128> = out
                .iter()
                .map(|nb| key(nb.distance_sq, index[nb.slot as usize], nb.slot))
                .collect();
            got.sort_unstable();
            assert_eq!(got, expected, "n {n} k {k} distinct {distinct}");
        }
    }
}

/// The unit tests' mug-like cloud and index builder, and handles on an index for the
/// `neighbour_query` benchmark (`benches/neighbour_query.rs`). Compiled only for the
/// unit tests and with the non-default `bench-internals` feature (which re-exports it
/// from the crate root): nothing here is public in a normal build. It follows the unit
/// tests because it is test and benchmark code (outside the size limits of `cargo xtask
/// tidy`).
#[cfg(any(test, feature = "bench-internals"))]
#[doc(hidden)]
pub mod bench_internals {
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    use super::{halo::Halo, NeighbourIndex, Neighbours, PointColumns};

    /// A mug-like cloud: cylinder side (radius 3.5 cm, height 9 cm) and two discs.
    pub fn cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f64; 3]> {
        let (r, h) = (0.035, 0.09);
        let tau = std::f64::consts::TAU;
        let side = tau * r * h;
        let disc = std::f64::consts::PI * r * r;
        (0..n)
            .map(|_| {
                let pick = rng.gen::<f64>() * (side + 2.0 * disc);
                if pick < side {
                    let t = rng.gen::<f64>() * tau;
                    [
                        r * t.cos(),
                        1.5 + rng.gen_range(-h / 2.0..h / 2.0),
                        r * t.sin(),
                    ]
                } else {
                    let (rr, t) = (r * rng.gen::<f64>().sqrt(), rng.gen::<f64>() * tau);
                    let y = if pick < side + disc {
                        -h / 2.0
                    } else {
                        h / 2.0
                    };
                    [rr * t.cos(), 1.5 + y, rr * t.sin()]
                }
            })
            .collect()
    }

    /// An index over `points` with the same normal, edge direction and (no) features at
    /// every point.
    pub(crate) fn test_index(points: &[[f64; 3]], cell: f64) -> NeighbourIndex {
        let n = points.len();
        NeighbourIndex::new(
            PointColumns {
                locations: points,
                normals: &vec![[0.0, 0.0, 1.0]; n],
                dir1: &vec![[1.0, 0.0, 0.0]; n],
                pose_fully_defined: &vec![true; n],
                hsv: &vec![None; n],
                principal_curvatures_log: &vec![None; n],
            },
            cell,
        )
    }

    /// A `NeighbourIndex` built by `test_index`, for the benchmark.
    #[derive(Debug)]
    pub struct Index(NeighbourIndex);

    impl Index {
        /// `test_index` over `points` with voxels of about `cell` m.
        pub fn new(points: &[[f64; 3]], cell: f64) -> Self {
            Self(test_index(points, cell))
        }

        /// The main grid's query (`NeighbourIndex::nearest_within`).
        #[inline]
        pub fn nearest_within(&self, query: &[f64; 3], k: usize, radius: f64, out: &mut Found) {
            self.0.nearest_within(query, k, radius, &mut out.0);
        }

        /// The halo lists' query (`NeighbourIndex::nearest_within_cached`).
        #[inline]
        pub fn nearest_within_cached(
            &self,
            query: &[f64; 3],
            k: usize,
            radius: f64,
            out: &mut Found,
        ) {
            self.0.nearest_within_cached(query, k, radius, &mut out.0);
        }

        /// The sizes of halo lists of `radius` built afresh: (slots, voxels), or `None`
        /// when the model is too large for them.
        pub fn halo_sizes(&self, radius: f64) -> Option<(usize, usize)> {
            Halo::new(&self.0, radius).map(|halo| (halo.slots.len(), halo.starts.len() - 1))
        }
    }

    /// The reusable found buffer of [`Index`]'s queries.
    #[derive(Debug, Default)]
    pub struct Found(Neighbours);

    impl Found {
        /// Number found by the last query.
        #[inline]
        pub fn len(&self) -> usize {
            self.0.len()
        }

        /// True when the last query found nothing.
        #[inline]
        pub fn is_empty(&self) -> bool {
            self.0.is_empty()
        }
    }
}
