//! The noise model (ALGORITHM.md 2.7) and the "new colour" override.

use cmp_messages::geometry::from_euler_xyz_deg;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::config::NoiseParams;
use cmp_messages::State;

/// The hsv of the paper's "new colour" condition ([tbs] `ClampedColorSM`).
pub const NEW_COLOUR_HSV: [f64; 3] = [0.667, 1.0, 1.0];

/// Adds the configured noise to `state` (ALGORITHM.md 2.7, Monty's
/// `DefaultMessageNoise`). Feature noise only when the State's features are processed;
/// location noise always. A term that is not configured, or a feature absent from the
/// State, takes no draw.
///
/// Draw order: 3 normals for the pose vectors, 3 for hsv, 2 for the log-curvatures, one
/// uniform for the `pose_fully_defined` flip, then 3 normals for the location.
pub fn add_noise<R: Rng + ?Sized>(state: &mut State, params: &NoiseParams, rng: &mut R) {
    if state.process_features_in_lm {
        let morphological = &mut state.morphological_features;
        if let (Some(sigma_deg), Some(pose_vectors)) = (
            params.pose_vectors_sigma_deg,
            morphological.pose_vectors.as_mut(),
        ) {
            // One rotation Q = from_euler("xyz", (a, b, c) deg) applied to every row:
            // P <- P Q^T, so orthonormality and handedness are kept.
            let angles_deg = [0; 3].map(|_| sigma_deg * normal(rng));
            *pose_vectors = pose_vectors.rotated(&from_euler_xyz_deg(angles_deg));
        }
        let features = &mut state.non_morphological_features;
        if let (Some(sigma), Some(hsv)) = (params.hsv_sigma, features.hsv.as_mut()) {
            // Noise on all of h, s and v; only h is clipped, and it does not wrap.
            for component in hsv.iter_mut() {
                *component += sigma * normal(rng);
            }
            hsv[0] = hsv[0].clamp(0.0, 1.0);
        }
        if let (Some(sigma), Some(log_curvatures)) = (
            params.principal_curvatures_log_sigma,
            features.principal_curvatures_log.as_mut(),
        ) {
            for component in log_curvatures.iter_mut() {
                *component += sigma * normal(rng);
            }
        }
        if let (Some(p), Some(defined)) = (
            params.pose_fully_defined_flip_prob,
            morphological.pose_fully_defined.as_mut(),
        ) {
            if rng.gen::<f64>() < p {
                *defined = !*defined;
            }
        }
    }
    if let (Some(sigma), Some(location)) = (params.location_sigma_m, state.location.as_mut()) {
        for component in location.iter_mut() {
            *component += sigma * normal(rng);
        }
    }
}

/// The paper's "new colour" override, applied after noise and filter: a processed,
/// delivered State that carries hsv gets exactly [`NEW_COLOUR_HSV`].
pub fn apply_new_colour(state: &mut State) {
    if state.pass_message && state.process_features_in_lm {
        if let Some(hsv) = state.non_morphological_features.hsv.as_mut() {
            *hsv = NEW_COLOUR_HSV;
        }
    }
}

fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    rng.sample(StandardNormal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::{to_euler_xyz_deg, Rot3};
    use cmp_messages::{PoseVectors, Vec3};
    use nalgebra::Matrix3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn processed_state() -> State {
        // Hue 0.5: far from the clip at 0 and 1 (ALGORITHM.md 2.7 caveat).
        cmp_messages::testing::on_object_state(
            Vec3::new(0.0, 1.5, 0.05),
            PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
            [0.5, 0.5, 0.5],
            [1.0, -2.0],
        )
    }

    fn sd(values: &[f64]) -> f64 {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    }

    /// Asserts a sample standard deviation within 5 % of `sigma`. With 10,000 draws the
    /// sample sd has a relative spread of 1/sqrt(2n) = 0.7 %, so 5 % is 7 spreads.
    fn check_sd(name: &str, values: &[f64], sigma: f64) {
        let got = sd(values);
        assert!(
            (got / sigma - 1.0).abs() < 0.05,
            "{name}: sd {got}, configured {sigma}"
        );
    }

    #[test]
    fn empirical_noise_matches_the_configured_sigmas() {
        let params = NoiseParams::paper();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let clean = processed_state();
        let p0 = clean
            .morphological_features
            .pose_vectors
            .unwrap()
            .as_matrix();
        let n = 10_000;
        let mut columns: Vec<Vec<f64>> = (0..11).map(|_| Vec::with_capacity(n)).collect();
        let mut flips = 0usize;
        for _ in 0..n {
            let mut state = clean.clone();
            add_noise(&mut state, &params, &mut rng);
            let location = state.location.unwrap() - clean.location.unwrap();
            let f = &state.non_morphological_features;
            let hsv = f.hsv.unwrap();
            let pcl = f.principal_curvatures_log.unwrap();
            // P' = P Q^T, so Q = (P^-1 P')^T; its Euler angles are the three draws.
            let p = state
                .morphological_features
                .pose_vectors
                .unwrap()
                .as_matrix();
            let q = Rot3::from_matrix_unchecked((p0.transpose() * p).transpose());
            let euler = to_euler_xyz_deg(&q);
            let row = [
                location.x, location.y, location.z, hsv[0], hsv[1], hsv[2], pcl[0], pcl[1],
            ];
            for (column, value) in columns.iter_mut().zip(row.into_iter().chain(euler)) {
                column.push(value);
            }
            if state.morphological_features.pose_fully_defined != Some(true) {
                flips += 1;
            }
        }
        let names = [
            "x", "y", "z", "h", "s", "v", "log k1", "log k2", "alpha", "beta", "gamma",
        ];
        let sigmas = [0.002, 0.002, 0.002, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0, 2.0, 2.0];
        for ((name, column), sigma) in names.iter().zip(&columns).zip(sigmas) {
            check_sd(name, column, sigma);
        }
        // The flip rate: binomial sd sqrt(0.01 * 0.99 / 1e4) = 0.1 pp; 0.3 pp is 3 sd.
        let rate = flips as f64 / n as f64;
        assert!((rate - 0.01).abs() < 0.003, "flip rate {rate}");
    }

    #[test]
    fn draws_come_in_the_documented_order() {
        let params = NoiseParams::paper();
        let mut state = processed_state();
        add_noise(&mut state, &params, &mut ChaCha8Rng::seed_from_u64(5));
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut draws = |k: usize| (0..k).map(|_| normal(&mut rng)).collect::<Vec<f64>>();
        let pose = draws(3);
        let hsv = draws(3);
        let pcl = draws(2);
        let _flip: f64 = rng.gen();
        let location: Vec<f64> = (0..3).map(|_| normal(&mut rng)).collect();
        let clean = processed_state();
        let expected_location =
            clean.location.unwrap() + Vec3::from_column_slice(&location) * 0.002;
        assert!((state.location.unwrap() - expected_location).norm() < 1e-15);
        let q = from_euler_xyz_deg([pose[0] * 2.0, pose[1] * 2.0, pose[2] * 2.0]);
        let expected_normal = q * Vec3::z();
        assert!(
            (state.morphological_features.pose_vectors.unwrap().normal - expected_normal).norm()
                < 1e-15
        );
        assert!(
            (state.non_morphological_features.hsv.unwrap()[1] - (0.5 + 0.1 * hsv[1])).abs() < 1e-15
        );
        assert!(
            (state
                .non_morphological_features
                .principal_curvatures_log
                .unwrap()[1]
                - (-2.0 + 0.1 * pcl[1]))
                .abs()
                < 1e-15
        );

        // A location-only State takes only the 3 location draws.
        let mut location_only = processed_state();
        location_only.process_features_in_lm = false;
        add_noise(
            &mut location_only,
            &params,
            &mut ChaCha8Rng::seed_from_u64(5),
        );
        let expected = clean.location.unwrap() + Vec3::from_column_slice(&pose) * 0.002;
        assert!((location_only.location.unwrap() - expected).norm() < 1e-15);
        assert_eq!(
            location_only.non_morphological_features,
            clean.non_morphological_features
        );
        assert_eq!(
            location_only.morphological_features,
            clean.morphological_features
        );
    }

    #[test]
    fn pose_noise_keeps_the_frame_and_hue_is_clipped_not_wrapped() {
        let params = NoiseParams {
            hsv_sigma: Some(0.5),
            ..NoiseParams::paper()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut unclipped_s = false;
        for _ in 0..200 {
            let mut state = processed_state();
            state.non_morphological_features.hsv = Some([0.02, 0.9, 0.9]);
            add_noise(&mut state, &params, &mut rng);
            let p = state
                .morphological_features
                .pose_vectors
                .unwrap()
                .as_matrix();
            assert!((p * p.transpose() - Matrix3::identity()).norm() < 1e-12);
            assert!((p.determinant() - 1.0).abs() < 1e-12);
            let hsv = state.non_morphological_features.hsv.unwrap();
            assert!((0.0..=1.0).contains(&hsv[0]));
            unclipped_s |= hsv[1] > 1.0 || hsv[2] > 1.0;
        }
        assert!(unclipped_s, "s and v are not clipped (ALGORITHM.md 2.7)");
    }

    #[test]
    fn new_colour_overrides_only_processed_delivered_states() {
        let mut state = processed_state();
        apply_new_colour(&mut state);
        assert_eq!(state.non_morphological_features.hsv, Some(NEW_COLOUR_HSV));
        for (pass, process) in [(false, true), (true, false)] {
            let mut state = processed_state();
            state.pass_message = pass;
            state.process_features_in_lm = process;
            apply_new_colour(&mut state);
            assert_eq!(state.non_morphological_features.hsv, Some([0.5, 0.5, 0.5]));
        }
    }
}
