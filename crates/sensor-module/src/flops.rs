//! The sensor module's operation count (ALGORITHM.md 8.10): the arithmetic of one step
//! of [`crate::SensorModule`] at the costs of `cmp_messages::flops`, from the sizes the
//! step recorded ([`ExtractionWork`]) and its configuration.
//!
//! Counted as our code computes it: the mask's depth statistics, the back-projection of
//! every on-mask pixel, the normal's moment matrix and 3 x 3 eigen-decomposition, the
//! quadric fit's weighted moments, 6 x 6 eigenvalues and solve and the 2 x 2 shape
//! operator, the centre colour, the State's features, the noise and the filter. The
//! random draws themselves are not arithmetic of the algorithm and are not counted.

use cmp_messages::flops::{
    dot, eigen, inverse, l2_norm, matmul, solve, ARCTAN2, CROSS, EXP, MOD, SQRT, TRIG,
};

use crate::config::{DeltaThreshold, SensorModuleConfig};
use crate::percept::ExtractionWork;

/// The mask's depth statistics: the sum of the on-mask depths, the coverage and mean
/// divisions.
fn mask(work: &ExtractionWork) -> u64 {
    work.cloud_points as u64 + 2
}

/// Back-projection (2.1): the centre point (pinhole 4, pose 15 + 3), the unit-depth
/// mapping per row and column (3 each), and per on-mask point `d x`, `d y` (2), the
/// offset from the centre (3), its rotation (15) and the pixel radius (2 squares, 1 sum,
/// 1 root).
fn back_projection(work: &ExtractionWork) -> u64 {
    let rows = (work.pixels / work.width.max(1)) as u64;
    let per_point = 2 + 3 + matmul(1, 3, 3, 1) + 3 + SQRT;
    22 + 3 * (work.width as u64 + rows) + per_point * work.cloud_points as u64
}

/// The normal (2.3): per summed point the outer product (9 products, 9 sums) and the
/// sum (3); then the mean (1 + 3), the moment matrix (9 + 9 + 9), the 3 x 3
/// eigen-decomposition, the orientation test (5) and the normalisation (7 + 3).
fn normal(work: &ExtractionWork) -> u64 {
    let sums = 21 * work.normal_points as u64;
    if !work.normal_decomposed {
        return sums;
    }
    sums + 4 + 27 + eigen(3) + dot(3) + l2_norm(3) + 3
}

/// The curvature fit (2.4): the tangent basis (2 + two normalisations + a cross
/// product); the Gaussian table, 24 per entry (2 products, a division, a negation,
/// `exp`); per point the weight (1), three dots (15), the monomials (12), the moments
/// (30 + 1 + 12); the 6 x 6 eigenvalues and the condition number (1). Past the
/// condition test: the scaling (6 roots, 6 divisions, 72 products), the solve, the
/// forms (7), the 2 x 2 Cholesky inverse, two 2 x 2 products, the 2 x 2
/// eigen-decomposition, two directions (22 each), the handedness test (a cross, two
/// dots, `arctan2`), and `|k1 - k2|`.
fn curvature(work: &ExtractionWork) -> u64 {
    let fit = &work.fit;
    if fit.points == 0 {
        return 0;
    }
    let basis = 2 + 2 * (l2_norm(3) + 3) + CROSS;
    let table = fit.table as u64 * (4 + EXP);
    let per_point = 1 + 3 * dot(3) + 12 + 30 + 1 + 12;
    let tested = eigen(6) + 1;
    let solved = 12
        + 72
        + solve(6, 1)
        + 12
        + 7
        + inverse(2)
        + 2 * matmul(1, 2, 2, 2)
        + eigen(2)
        + 2 * 22
        + CROSS
        + 2 * dot(3)
        + ARCTAN2
        + 2;
    basis + table + per_point * fit.points as u64 + tested + if fit.solved { solved } else { 0 }
}

/// The centre colour (2.5): three divisions, the spread, the sector's difference and
/// division and offset, the sixth and its remainder, the saturation.
const HSV: u64 = 3 + 1 + 3 + 1 + MOD + 1;

/// The State's curvature features: `log_sign` of each curvature (abs, log, sign), and
/// the Gaussian and mean curvatures (product; sum and half).
const STATE_FEATURES: u64 = 2 * (1 + EXP + 1) + 1 + 2;

/// The noise of 2.7 on a processed State: the pose rotation (three scaled draws, the
/// Euler matrix: 6 trig functions and two 3 x 3 products, and the rotation of the three
/// rows), hsv (3 + 3), log curvatures (2 + 2), location (3 + 3); the location alone on
/// a location-only State.
fn noise(config: &SensorModuleConfig, processed: bool) -> u64 {
    let p = &config.noise_params;
    let mut n = 0;
    if processed {
        if p.pose_vectors_sigma_deg.is_some() {
            n += 3 + 6 * TRIG + 2 * matmul(1, 3, 3, 3) + matmul(1, 3, 3, 3);
        }
        if p.hsv_sigma.is_some() {
            n += 6;
        }
        if p.principal_curvatures_log_sigma.is_some() {
            n += 4;
        }
    }
    if p.location_sigma_m.is_some() {
        n += 6;
    }
    n
}

/// The feature-change filter (2.6) against its reference, each threshold's test: a
/// distance (3 + 7), hue on the circle and two more differences (7), the normal's angle
/// (a dot, two norms, a division, arccos: 5 + 14 + 1 + 26), two log-curvature
/// differences (4), the on-object difference (2).
fn filter(config: &SensorModuleConfig) -> u64 {
    let Some(thresholds) = &config.delta_thresholds else {
        return 0;
    };
    thresholds
        .iter()
        .map(|t| match t {
            DeltaThreshold::NSteps(_) => 0,
            DeltaThreshold::Distance(_) => 3 + l2_norm(3),
            DeltaThreshold::Hsv(_) => 7,
            DeltaThreshold::PoseVectors(_) => dot(3) + 2 * l2_norm(3) + 1 + 26,
            DeltaThreshold::PrincipalCurvaturesLog(_) => 4,
            DeltaThreshold::OnObject(_) => 2,
        })
        .sum()
}

/// The operations of one step that extracted `work`; `surface` when the surface features
/// were extracted, `processed` when the State carries features to the LM.
pub fn step(
    work: &ExtractionWork,
    config: &SensorModuleConfig,
    surface: bool,
    processed: bool,
) -> u64 {
    let mut n = mask(work) + back_projection(work);
    if surface {
        n += normal(work) + curvature(work) + HSV + STATE_FEATURES;
    }
    n + noise(config, processed) + filter(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_adds_its_parts() {
        let fit = crate::curvature::FitWork {
            points: 1000,
            table: 20,
            solved: true,
        };
        let work = ExtractionWork {
            pixels: 64 * 64,
            width: 64,
            cloud_points: 1000,
            normal_points: 100,
            normal_decomposed: true,
            fit,
        };
        let config = SensorModuleConfig::default();
        let bare = step(&work, &config, false, false);
        // Mask and back-projection only: 1002 + 22 + 3 * 128 + 24 * 1000.
        assert_eq!(bare, 1002 + 22 + 384 + 24_000);
        let full = step(&work, &config, true, true);
        let normal = 2100 + 4 + 27 + 810 + 5 + 7 + 3;
        assert_eq!(normal, super::normal(&work));
        assert!(full > bare + normal + 71 * 1000);
        // The fit's per-point part grows linearly.
        let more = ExtractionWork {
            fit: crate::curvature::FitWork {
                points: 2000,
                ..fit
            },
            ..work
        };
        assert_eq!(curvature(&more) - curvature(&work), 71 * 1000);
        // A fit stopped by the condition test, a normal with too few points.
        let unsolved = ExtractionWork {
            fit: crate::curvature::FitWork {
                solved: false,
                ..fit
            },
            normal_decomposed: false,
            ..work
        };
        // Past the condition test: 84 + 216 + 12 + 7 + 13 + 24 + 240 + 44 + 9 + 10 + 40 + 2.
        assert_eq!(curvature(&work) - curvature(&unsolved), 701);
        assert_eq!(super::normal(&unsolved), 2100);
    }
}
