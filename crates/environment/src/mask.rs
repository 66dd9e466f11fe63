//! The on-object mask of a camera image (ALGORITHM.md 2.2): depth test, the surface agent's
//! clip, and the 8-bin depth-histogram split.

use crate::CameraImage;

/// `MissingToMaxDepth(max_depth = 1)` and the depth test `d < 1` (ALGORITHM.md 2.1, 2.2).
pub const MAX_DEPTH_M: f64 = 1.0;

/// The default split threshold `tau_0` away from the surface agent (ALGORITHM.md 2.2).
const DEFAULT_THRESHOLD_M: f64 = 1000.0;

/// Number of histogram bins of the depth-gap split.
const N_BINS: usize = 8;

/// The split is tried only when the depth range exceeds this, metres.
const MIN_DEPTH_RANGE_M: f64 = 0.01;

/// The on-object mask and the depth it was computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectMask {
    /// Per pixel (flat index), the depth the sensor module uses: missing values replaced by
    /// [`MAX_DEPTH_M`] and, for the surface agent, clipped at the clip value.
    pub depth_m: Vec<f64>,
    /// Per pixel, whether it is on the object.
    pub mask: Vec<bool>,
    /// The split threshold `tau` in metres: the left edge of the middle empty histogram
    /// bin, or `tau_0` when there is no depth gap.
    pub threshold_m: f64,
    /// True when the far side of the gap was kept.
    pub far_side: bool,
}

impl ObjectMask {
    /// Builds the mask of `image` (ALGORITHM.md 2.2). `clip_value_m` is `Some` for the
    /// surface agent's patch.
    pub fn new(image: &CameraImage, clip_value_m: Option<f64>) -> Self {
        // ALGORITHM.md 2.1: MissingToMaxDepth replaces every d <= 0 by 1; a non-finite
        // depth is treated as missing too, so no NaN enters the point cloud.
        let mut depth_m: Vec<f64> = image
            .depth_m
            .iter()
            .map(|&d| {
                let d = f64::from(d);
                if d.is_finite() && d > 0.0 {
                    d
                } else {
                    MAX_DEPTH_M
                }
            })
            .collect();
        // ALGORITHM.md 2.2 step 1: the depth test.
        let mut on_surface: Vec<bool> = depth_m.iter().map(|&d| d < MAX_DEPTH_M).collect();
        // Step 2: the surface agent's clip, in place, so the SM sees the clipped depth.
        let default_threshold_m = match clip_value_m {
            Some(clip) => {
                for (d, s) in depth_m.iter_mut().zip(&mut on_surface) {
                    if *d >= clip {
                        *s = false;
                    }
                    if *d > clip || *d == 0.0 {
                        *d = clip;
                    }
                }
                clip
            }
            None => DEFAULT_THRESHOLD_M,
        };
        let capped: Vec<f64> = depth_m.iter().map(|&d| d.min(MAX_DEPTH_M)).collect();
        let centre = image.index(image.height / 2, image.width / 2);
        // Step 3: all background.
        if capped.iter().all(|&d| d >= MAX_DEPTH_M) {
            let n = depth_m.len();
            return Self {
                depth_m,
                mask: vec![false; n],
                threshold_m: default_threshold_m,
                far_side: false,
            };
        }
        // Step 4: the depth gap.
        let (threshold_m, far_side) = match depth_gap_threshold(&capped) {
            Some(tau) => (tau, capped[centre] > tau && on_surface[centre]),
            None => (default_threshold_m, false),
        };
        // Step 5: keep the near side, or the far side when the centre is beyond tau and on
        // the object (Monty's rule).
        let mask = capped
            .iter()
            .zip(&on_surface)
            .map(|(&d, &s)| {
                s && if far_side {
                    d > threshold_m
                } else {
                    d < threshold_m
                }
            })
            .collect();
        Self {
            depth_m,
            mask,
            threshold_m,
            far_side,
        }
    }

    /// Number of on-object pixels.
    pub fn count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// `object_coverage`: the fraction of pixels on the mask.
    pub fn object_coverage(&self) -> f64 {
        self.count() as f64 / self.mask.len() as f64
    }

    /// `(min_depth, mean_depth)` over on-mask pixels; `None` for an empty mask.
    pub fn min_mean_depth_m(&self) -> Option<(f64, f64)> {
        let (mut min, mut sum, mut n) = (f64::INFINITY, 0.0, 0usize);
        for (&d, _) in self.depth_m.iter().zip(&self.mask).filter(|(_, &m)| m) {
            min = min.min(d);
            sum += d;
            n += 1;
        }
        (n > 0).then(|| (min, sum / n as f64))
    }
}

/// ALGORITHM.md 2.2 step 4: if the depth range exceeds 1 cm and the 8-bin histogram has
/// empty bins, the left edge of the middle empty bin.
fn depth_gap_threshold(capped: &[f64]) -> Option<f64> {
    let (min, max) = capped
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &d| {
            (lo.min(d), hi.max(d))
        });
    if max - min <= MIN_DEPTH_RANGE_M {
        return None;
    }
    let counts = histogram(capped, min, max);
    let empty: Vec<usize> = (0..N_BINS).filter(|&b| counts[b] == 0).collect();
    let middle = *empty.get(empty.len() / 2)?;
    Some(min + middle as f64 * ((max - min) / N_BINS as f64))
}

/// `numpy.histogram(values, bins=8)` over `[min, max]`: half-open bins, the last closed,
/// with numpy's edge corrections so a value on an edge lands where numpy puts it.
fn histogram(values: &[f64], min: f64, max: f64) -> [usize; N_BINS] {
    let step = (max - min) / N_BINS as f64;
    let edge = |i: usize| {
        if i == N_BINS {
            max
        } else {
            i as f64 * step + min
        }
    };
    let norm = N_BINS as f64 / (max - min);
    let mut counts = [0usize; N_BINS];
    for &x in values {
        let mut i = (((x - min) * norm) as usize).min(N_BINS - 1);
        if x < edge(i) {
            i -= 1;
        } else if i != N_BINS - 1 && x >= edge(i + 1) {
            i += 1;
        }
        counts[i] += 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::Transform;

    fn image(depth_m: Vec<f32>) -> CameraImage {
        CameraImage {
            sensor_id: "patch".into(),
            width: 64,
            height: 64,
            tan_half_fov: 0.1,
            rgb: vec![0; 64 * 64 * 3],
            depth_m,
            body_from_camera: Transform::identity(),
        }
    }

    #[test]
    fn histogram_matches_numpy_on_edges() {
        // numpy.histogram([0, 1, 2, ..., 8], bins=8) -> [1, 1, 1, 1, 1, 1, 1, 2].
        let values: Vec<f64> = (0..=8).map(f64::from).collect();
        assert_eq!(histogram(&values, 0.0, 8.0), [1, 1, 1, 1, 1, 1, 1, 2]);
        // numpy.histogram([0, 0.1, 0.2, 0.3], bins=8): edges 0, .0375, ..., .3; 0.1 is in
        // bin 2 ([.075, .1125)), 0.2 in bin 5 ([.1875, .225)).
        assert_eq!(
            histogram(&[0.0, 0.1, 0.2, 0.3], 0.0, 0.3),
            [1, 0, 1, 0, 0, 1, 0, 1]
        );
    }

    #[test]
    fn gap_threshold_is_the_left_edge_of_the_middle_empty_bin() {
        // Depths 0.1 and 0.3 only: bins 1..=6 empty, the middle (index 3) is bin 4, whose
        // left edge is 0.1 + 4 * 0.025 = 0.2.
        let tau = depth_gap_threshold(&[0.1, 0.3, 0.3]).unwrap();
        assert!((tau - 0.2).abs() < 1e-15, "{tau}");
        // A range of 1 cm or less never splits.
        assert_eq!(depth_gap_threshold(&[0.1, 0.11]), None);
        // No empty bin: no split.
        let ramp: Vec<f64> = (0..64).map(|i| 0.1 + 0.001 * f64::from(i)).collect();
        assert_eq!(depth_gap_threshold(&ramp), None);
    }

    #[test]
    fn missing_depth_is_background_and_surface_clip_applies() {
        let mut depth = vec![0.03f32; 64 * 64];
        depth[0] = 0.0;
        depth[1] = f32::NAN;
        depth[2] = 0.2;
        let distant = ObjectMask::new(&image(depth.clone()), None);
        assert_eq!(distant.count(), 4096 - 2);
        assert_eq!(distant.depth_m[0], 1.0);
        assert_eq!(distant.depth_m[1], 1.0);
        let surface = ObjectMask::new(&image(depth), Some(0.05));
        assert_eq!(surface.count(), 4096 - 3);
        assert_eq!(surface.depth_m[..3], [0.05, 0.05, 0.05]);
        let (min, mean) = surface.min_mean_depth_m().unwrap();
        assert!((min - 0.03).abs() < 1e-8 && (mean - 0.03).abs() < 1e-8);
    }

    #[test]
    fn all_background_gives_an_empty_mask() {
        let mask = ObjectMask::new(&image(vec![1000.0; 4096]), None);
        assert_eq!(mask.count(), 0);
        assert_eq!(mask.object_coverage(), 0.0);
        assert_eq!(mask.min_mean_depth_m(), None);
    }
}
