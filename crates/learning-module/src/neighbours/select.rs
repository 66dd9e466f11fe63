//! The selection of the `k` nearest among the neighbours a query found, by buckets of
//! their squared distances (see the parent module): the boundary bucket by a
//! branch-free binary search over byte-comparison lane masks, the partition by the
//! same masks, and only the boundary bucket ordered.

use super::Neighbours;

/// Buckets of the squared distances that select the `k` nearest.
pub(super) const BUCKETS: usize = 32;

/// Bucket entries compared at once in [`Neighbours::select`], and the padding value
/// after the last entry (above every bucket).
pub(super) const MASK_LANES: usize = 32;
pub(super) const BUCKET_PAD: u8 = 127;

/// Without vector instructions, [`lanes_below`] is the portable loop.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
pub(super) use lanes_below_portable as lanes_below;

/// Bit `i` set when `chunk[i] < v` (buckets and `v` at most 127), without vector
/// instructions.
#[cfg(any(test, not(all(target_arch = "x86_64", target_feature = "avx2"))))]
#[inline]
pub(super) fn lanes_below_portable(chunk: &[u8; MASK_LANES], v: u8) -> u32 {
    let mut mask = 0;
    for (i, &b) in chunk.iter().enumerate() {
        mask |= u32::from(b < v) << i;
    }
    mask
}

/// Bit `i` set when `chunk[i] < v` (buckets and `v` at most 127, so the signed byte
/// comparison is the unsigned one).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline]
pub(super) fn lanes_below(chunk: &[u8; MASK_LANES], v: u8) -> u32 {
    use safe_arch::*;
    let lanes = m256i::from(*chunk);
    move_mask_i8_m256i(cmp_gt_mask_i8_m256i(set_splat_i8_m256i(v as i8), lanes)) as u32
}

/// Boundary buckets up to this size are ordered by selection, larger ones by
/// `select_nth_unstable_by`.
const SMALL_BOUNDARY: usize = 8;

impl Neighbours {
    /// Keeps the `k` smallest of the `len > k` found by (distance, point index), by
    /// buckets of the squared distances over `[0, r2)`: every neighbour in a bucket
    /// below the one that holds the k-th smallest is kept, and that bucket is
    /// selected exactly. Exact because the bucket is monotone in the distance. The
    /// boundary bucket is found by a binary search on counts of buckets below a value,
    /// each a byte comparison over 32 entries at a time.
    pub(super) fn select(&mut self, k: usize, r2: f64, index: &[u32]) {
        let n = self.len;
        let padded = n.div_ceil(MASK_LANES) * MASK_LANES;
        if self.buckets.len() < padded {
            self.buckets.resize(padded, 0);
            self.boundary.resize(padded, (0.0, 0));
        }
        let distances = &mut self.distance_sq[..n];
        let slots = &mut self.slot[..n];
        let buckets = &mut self.buckets[..padded];
        fill_buckets(buckets, distances, r2);
        let boundary = boundary_bucket(buckets, k);
        let candidates = &mut self.boundary[..padded];
        let (kept, tied) = partition_by_bucket(buckets, boundary, distances, slots, candidates);
        let need = k - kept;
        let candidates = &mut candidates[..tied];
        select_first(candidates, need, index);
        for (t, &(d2, slot)) in candidates[..need].iter().enumerate() {
            distances[kept + t] = d2;
            slots[kept + t] = slot;
        }
        self.len = k;
    }
}

/// The bucket of each of `distances` (squared, in `[0, r2)`) into the first entries of
/// `buckets`, [`BUCKET_PAD`] into the rest.
#[inline]
fn fill_buckets(buckets: &mut [u8], distances: &[f64], r2: f64) {
    let scale = BUCKETS as f64 / r2;
    // `d2 * scale` is in [0, BUCKETS]; adding 2^52 rounds it to an integer held in
    // the low mantissa bits. Both steps are monotone, which is all a bucket needs.
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    for (b, &d2) in buckets.iter_mut().zip(distances.iter()) {
        let i = (d2 * scale + TWO_52).to_bits() - TWO_52.to_bits();
        *b = i.min(BUCKETS as u64 - 1) as u8;
    }
    // Padding is above every bucket, so it is never counted below one.
    buckets[distances.len()..].fill(BUCKET_PAD);
}

/// `buckets` (a whole number of [`MASK_LANES`]) in chunks for [`lanes_below`].
#[inline]
fn lane_chunks(buckets: &[u8]) -> impl Iterator<Item = &[u8; MASK_LANES]> {
    buckets
        .chunks_exact(MASK_LANES)
        .map(|c| <&[u8; MASK_LANES]>::try_from(c).expect("whole chunk"))
}

/// The boundary: the largest bucket `v` with fewer than `k` entries below it (so at
/// least `k` up to it; bucket BUCKETS - 1 holds the rest, and more than `k` entries
/// are bucketed), by a branch-free binary search.
#[inline]
fn boundary_bucket(buckets: &[u8], k: usize) -> u8 {
    let below = |v: u8| -> usize {
        lane_chunks(buckets)
            .map(|c| lanes_below(c, v).count_ones() as usize)
            .sum()
    };
    let mut boundary = 0u8;
    let mut step = BUCKETS as u8 / 2;
    while step > 0 {
        boundary += step * u8::from(below(boundary + step) < k);
        step /= 2;
    }
    boundary
}

/// Partition by lane masks: per chunk, the entries in the `boundary` bucket are
/// collected into `candidates` first, then those below it are moved down in place in
/// `distances` and `slots` (to positions never above their own, and past every entry
/// still to be read). Returns how many were kept below and how many are candidates.
#[inline]
fn partition_by_bucket(
    buckets: &[u8],
    boundary: u8,
    distances: &mut [f64],
    slots: &mut [u32],
    candidates: &mut [(f64, u32)],
) -> (usize, usize) {
    let mut kept = 0;
    let mut tied = 0;
    for (c, chunk) in lane_chunks(buckets).enumerate() {
        let base = c * MASK_LANES;
        let below_boundary = lanes_below(chunk, boundary);
        let mut tie = lanes_below(chunk, boundary + 1) & !below_boundary;
        while tie != 0 {
            let i = base + tie.trailing_zeros() as usize;
            candidates[tied] = (distances[i], slots[i]);
            tied += 1;
            tie &= tie - 1;
        }
        let mut keep = below_boundary;
        while keep != 0 {
            let i = base + keep.trailing_zeros() as usize;
            distances[kept] = distances[i];
            slots[kept] = slots[i];
            kept += 1;
            keep &= keep - 1;
        }
    }
    (kept, tied)
}

/// Moves the `need` smallest `candidates` by (distance, point index through `index`)
/// to the front, in no particular order.
#[inline]
fn select_first(candidates: &mut [(f64, u32)], need: usize, index: &[u32]) {
    let tied = candidates.len();
    let order = |a: &(f64, u32), b: &(f64, u32)| {
        a.0.total_cmp(&b.0)
            .then(index[a.1 as usize].cmp(&index[b.1 as usize]))
    };
    if need < tied {
        if tied <= SMALL_BOUNDARY {
            // The first `need` by selection: the boundary bucket holds a few entries.
            for t in 0..need {
                let mut best = t;
                for u in t + 1..tied {
                    if order(&candidates[u], &candidates[best]).is_lt() {
                        best = u;
                    }
                }
                candidates.swap(t, best);
            }
        } else {
            candidates.select_nth_unstable_by(need - 1, order);
        }
    }
}
