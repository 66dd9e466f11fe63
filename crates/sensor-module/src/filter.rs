//! The feature-change filter (ALGORITHM.md 2.6, Monty's `FeatureChangeFilter`).

use cmp_messages::geometry::angle_between;
use cmp_messages::State;

use crate::config::DeltaThreshold;

/// Clears `process_features_in_lm` on percepts that have not changed enough since the
/// last processed one. Its state (a reference percept and a counter) is reset at the start
/// of each episode, not on jumps.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureChangeFilter {
    thresholds: Vec<DeltaThreshold>,
    reference: Option<State>,
    counter: u32,
}

impl FeatureChangeFilter {
    /// A filter trying `thresholds` in order.
    pub fn new(thresholds: Vec<DeltaThreshold>) -> Self {
        Self {
            thresholds,
            reference: None,
            counter: 0,
        }
    }

    /// Forgets the reference percept (start of an episode).
    pub fn reset(&mut self) {
        self.reference = None;
        self.counter = 0;
    }

    /// Unchanged percepts since the reference.
    pub fn counter(&self) -> u32 {
        self.counter
    }

    /// The last percept whose features were processed, if any this episode.
    pub fn reference(&self) -> Option<&State> {
        self.reference.as_ref()
    }

    /// ALGORITHM.md 2.6 `Filter(p)`.
    pub fn apply(&mut self, state: &mut State) {
        // Step 1: undelivered or location-only percepts pass untouched.
        if !state.pass_message || !state.process_features_in_lm {
            return;
        }
        let significant = match &self.reference {
            // Step 2: the first processed percept of the episode becomes the reference.
            None => true,
            Some(reference) => self.changed(state, reference),
        };
        state.process_features_in_lm = significant;
        if significant {
            self.reference = Some(state.clone());
            self.counter = 0;
        } else {
            self.counter += 1;
        }
    }

    /// ALGORITHM.md 2.6 `changed(p, ref)`: the first threshold that fires, in order.
    fn changed(&self, state: &State, reference: &State) -> bool {
        if !state.on_object() {
            return false;
        }
        self.thresholds
            .iter()
            .any(|threshold| self.fires(threshold, state, reference))
    }

    fn fires(&self, threshold: &DeltaThreshold, state: &State, reference: &State) -> bool {
        let (f, f_ref) = (
            &state.non_morphological_features,
            &reference.non_morphological_features,
        );
        let (m, m_ref) = (
            &state.morphological_features,
            &reference.morphological_features,
        );
        match *threshold {
            DeltaThreshold::NSteps(n) => self.counter >= n,
            DeltaThreshold::Distance(max_m) => match (state.location, reference.location) {
                (Some(x), Some(x_ref)) => (x - x_ref).norm() > max_m,
                _ => false,
            },
            DeltaThreshold::Hsv([tau_h, tau_s, tau_v]) => match (f.hsv, f_ref.hsv) {
                (Some(hsv), Some(hsv_ref)) => {
                    let dh = (hsv[0] - hsv_ref[0]).abs();
                    // Hue lives on a circle.
                    dh.min(1.0 - dh) > tau_h
                        || (hsv[1] - hsv_ref[1]).abs() > tau_s
                        || (hsv[2] - hsv_ref[2]).abs() > tau_v
                }
                _ => false,
            },
            DeltaThreshold::PoseVectors([tau_normal_rad, _, _]) => {
                match (m.pose_vectors, m_ref.pose_vectors) {
                    // Only the normal is compared, and with >= (Monty).
                    (Some(p), Some(p_ref)) => {
                        angle_between(&p.normal, &p_ref.normal) >= tau_normal_rad
                    }
                    _ => false,
                }
            }
            DeltaThreshold::PrincipalCurvaturesLog(tau) => {
                match (f.principal_curvatures_log, f_ref.principal_curvatures_log) {
                    (Some(k), Some(k_ref)) => (0..2).any(|j| (k[j] - k_ref[j]).abs() > tau[j]),
                    _ => false,
                }
            }
            DeltaThreshold::OnObject(tau) => (m.on_object - m_ref.on_object).abs() > tau,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{head_base_delta_thresholds, paper_delta_thresholds};
    use cmp_messages::geometry::rot_x;
    use cmp_messages::{PoseVectors, Vec3};

    fn percept(x_m: f64) -> State {
        cmp_messages::testing::on_object_state(
            Vec3::new(x_m, 1.5, 0.05),
            PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
            [0.5, 0.5, 0.5],
            [1.0, -1.0],
        )
    }

    /// Runs `percepts` through a fresh filter; returns which were processed.
    fn run(thresholds: Vec<DeltaThreshold>, percepts: &[State]) -> Vec<bool> {
        let mut filter = FeatureChangeFilter::new(thresholds);
        percepts
            .iter()
            .map(|p| {
                let mut p = p.clone();
                filter.apply(&mut p);
                p.process_features_in_lm
            })
            .collect()
    }

    fn with(mut state: State, edit: impl FnOnce(&mut State)) -> State {
        edit(&mut state);
        state
    }

    #[test]
    fn paper_filter_processes_after_moving_more_than_1_cm_from_the_last_processed() {
        // Steps of 4 mm: processed at 0, then at 12 mm (> 1 cm from 0), then at 24 mm.
        let percepts: Vec<State> = (0..7).map(|i| percept(0.004 * f64::from(i))).collect();
        let processed = run(paper_delta_thresholds(), &percepts);
        assert_eq!(processed, [true, false, false, true, false, false, true]);
    }

    #[test]
    fn each_threshold_fires_on_its_own_feature() {
        let base = percept(0.0);
        let cases: Vec<(DeltaThreshold, State, bool)> = vec![
            (DeltaThreshold::Distance(0.01), percept(0.0101), true),
            (DeltaThreshold::Distance(0.01), percept(0.0099), false),
            // Hue is circular: 0.98 vs 0.02 differ by 0.04.
            (
                DeltaThreshold::Hsv([0.1, 0.1, 0.1]),
                with(base.clone(), |s| {
                    s.non_morphological_features.hsv = Some([0.98, 0.5, 0.5])
                }),
                true,
            ),
            (
                DeltaThreshold::Hsv([0.1, 0.1, 0.1]),
                with(base.clone(), |s| {
                    s.non_morphological_features.hsv = Some([0.45, 0.5, 0.65])
                }),
                true,
            ),
            (
                DeltaThreshold::Hsv([0.1, 0.1, 0.1]),
                with(base.clone(), |s| {
                    s.non_morphological_features.hsv = Some([0.55, 0.45, 0.55])
                }),
                false,
            ),
            (
                DeltaThreshold::PoseVectors([0.5, 0.0, 0.0]),
                with(base.clone(), |s| {
                    let p = s.morphological_features.pose_vectors.unwrap();
                    s.morphological_features.pose_vectors = Some(p.rotated(&rot_x(0.6)));
                }),
                true,
            ),
            (
                // Only the normal is compared: d1 and d2 turning about n does not fire.
                DeltaThreshold::PoseVectors([0.5, 0.0, 0.0]),
                with(base.clone(), |s| {
                    s.morphological_features.pose_vectors =
                        Some(PoseVectors::new(Vec3::z(), Vec3::y(), -Vec3::x()));
                }),
                false,
            ),
            (
                DeltaThreshold::PrincipalCurvaturesLog([2.0, 2.0]),
                with(base.clone(), |s| {
                    s.non_morphological_features.principal_curvatures_log = Some([1.0, 1.5])
                }),
                true,
            ),
            (
                DeltaThreshold::PrincipalCurvaturesLog([2.0, 2.0]),
                with(base.clone(), |s| {
                    s.non_morphological_features.principal_curvatures_log = Some([2.9, -2.9])
                }),
                false,
            ),
            // on_object with threshold 0 never fires between on-object percepts.
            (DeltaThreshold::OnObject(0.0), percept(0.5), false),
        ];
        for (threshold, second, expected) in cases {
            let processed = run(vec![threshold], &[base.clone(), second]);
            assert_eq!(processed, [true, expected], "{threshold:?}");
        }
    }

    #[test]
    fn n_steps_fires_after_n_unchanged_percepts() {
        let percepts = vec![percept(0.0); 8];
        let processed = run(vec![DeltaThreshold::NSteps(3)], &percepts);
        // counter 0,1,2 after the unchanged ones; the 4th unchanged sees counter 3.
        assert_eq!(
            processed,
            [true, false, false, false, true, false, false, false]
        );
    }

    #[test]
    fn location_only_and_undelivered_percepts_leave_the_filter_untouched() {
        let mut filter = FeatureChangeFilter::new(head_base_delta_thresholds());
        let mut first = percept(0.0);
        filter.apply(&mut first);
        assert!(first.process_features_in_lm);
        let mut unchanged = percept(0.001);
        filter.apply(&mut unchanged);
        assert!(!unchanged.process_features_in_lm);
        assert_eq!(filter.counter(), 1);
        let location_only = with(percept(0.5), |s| s.process_features_in_lm = false);
        let motor_only = with(percept(0.5), |s| s.pass_message = false);
        for state in [location_only, motor_only] {
            let mut copy = state.clone();
            filter.apply(&mut copy);
            assert_eq!(copy, state);
            assert_eq!(filter.counter(), 1);
            assert_eq!(
                filter.reference().unwrap().location,
                Some(Vec3::new(0.0, 1.5, 0.05))
            );
        }
        // The motor-only step moved nothing: 1 mm from the reference is still unchanged.
        let mut again = percept(0.002);
        filter.apply(&mut again);
        assert!(!again.process_features_in_lm);
        // An episode reset forgets the reference.
        filter.reset();
        let mut after_reset = percept(0.002);
        filter.apply(&mut after_reset);
        assert!(after_reset.process_features_in_lm);
        assert_eq!(filter.counter(), 0);
    }
}
