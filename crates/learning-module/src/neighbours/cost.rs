//! The operation count of one neighbour query as our index performs it (ALGORITHM.md
//! 8.10: "report its own operation count"), walked apart from the query itself so that
//! counting costs nothing when it is off.

use super::{NeighbourIndex, BLOCK, MARGIN};

/// The squared distance of one scanned slot: three differences, three squares, two sums.
const DISTANCE: u64 = 8;
/// One column gap of the main grid: the interval's ends (2), the two differences, the
/// slack's subtraction and the square.
const GAP: u64 = 6;

impl NeighbourIndex {
    /// The operations of [`Self::nearest_within`] (`halo = false`) or
    /// [`Self::nearest_within_cached`] (`halo = true`, through the halo lists when they
    /// are built for `radius`) for `query`: every squared distance the scan computes
    /// (whole blocks of the main grid, padding included, or the whole halo list: its
    /// candidates, not the masked-off lanes of the vector scan's last group) and the
    /// main grid's column gaps.
    pub(crate) fn query_flops(&self, query: &[f64; 3], radius: f64, halo: bool) -> u64 {
        if self.index.is_empty() {
            return 0;
        }
        if halo {
            if let Some(Some(h)) = self.halo.get() {
                if h.radius == radius {
                    // The cell coordinates (3 differences, 3 divisions) and the list.
                    return 6 + DISTANCE * h.list(query).map_or(0, |l| l.len() as u64);
                }
            }
        }
        let m = radius.abs() * (1.0 + MARGIN);
        let ranges = [0, 1, 2].map(|a| self.range(a, query[a], m));
        let [Some((x0, x1)), Some((y0, y1)), Some((z0, z1))] = ranges else {
            return 2;
        };
        // The gaps as the query computes them, to skip the same columns.
        let slack = self.gap_slack(query);
        let gap = |axis: usize, i: usize, q: f64| self.gap(axis, i, q, slack);
        let m2 = m * m;
        // The radius's and the margin's squares, the slack (3 abs, a sum, a product).
        let mut flops = 2 + 5;
        for ix in x0..=x1 {
            let gx = gap(0, ix, query[0]);
            flops += GAP;
            for iy in y0..=y1 {
                flops += GAP + 1;
                if gx + gap(1, iy, query[1]) > m2 {
                    continue;
                }
                let column = (ix * self.dims[1] + iy) * self.dims[2];
                let run = u64::from(self.starts[column + z1 + 1] - self.starts[column + z0]);
                flops += DISTANCE * run.div_ceil(BLOCK as u64) * BLOCK as u64;
            }
        }
        flops
    }
}
