//! The distant agent's episode-start positioning, Monty's `GetGoodView`
//! (ALGORITHM.md 7.3): approach until the view finder sees enough of the object, then
//! turn the centre pixel onto the object, first with the view finder, then with the
//! patch. These environment steps reach no sensor or learning module.

use cmp_messages::Action;
use environment::mask::ObjectMask;
use environment::{CameraImage, Observation};
use nalgebra::Point3;

use crate::{MotorConfig, MotorError};

/// What the positioning procedure wants next.
#[derive(Debug, Clone, PartialEq)]
pub enum Positioning {
    /// Execute these actions (in one environment step) and call again.
    Act(Vec<Action>),
    /// The patch centre is on the object.
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Approach,
    OrientViewFinder { attempts: usize },
    OrientPatch { attempts: usize },
}

/// The `GetGoodView` state machine.
#[derive(Debug, Clone)]
pub struct GetGoodView {
    agent_id: String,
    patch_id: String,
    view_finder_id: String,
    config: MotorConfig,
    phase: Phase,
}

impl GetGoodView {
    /// Positioning for `agent_id`, orienting `patch_id` after the view finder.
    pub fn new(agent_id: &str, patch_id: &str, view_finder_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            patch_id: patch_id.into(),
            view_finder_id: view_finder_id.into(),
            config: config.clone(),
            phase: Phase::Approach,
        }
    }

    fn image<'a>(&self, obs: &'a Observation, id: &str) -> Result<&'a CameraImage, MotorError> {
        obs.image(id)
            .ok_or_else(|| MotorError::Positioning(format!("no image from sensor '{id}'")))
    }

    /// The next step given the latest observation.
    pub fn next(&mut self, obs: &Observation) -> Result<Positioning, MotorError> {
        loop {
            match self.phase {
                Phase::Approach => {
                    let image = self.image(obs, &self.view_finder_id)?;
                    let mask = ObjectMask::new(image, None);
                    let Some((min_depth, _)) = mask.min_mean_depth_m() else {
                        return Err(MotorError::Positioning(format!(
                            "sensor '{}' sees no object to approach",
                            self.view_finder_id
                        )));
                    };
                    if mask.object_coverage() < self.config.good_view_percentage
                        && min_depth > self.config.good_view_distance
                    {
                        return Ok(Positioning::Act(vec![Action::MoveForward {
                            agent_id: self.agent_id.clone(),
                            distance: self.config.positioning_step,
                        }]));
                    }
                    self.phase = Phase::OrientViewFinder { attempts: 0 };
                }
                Phase::OrientViewFinder { attempts } => {
                    let image = self.image(obs, &self.view_finder_id)?;
                    let mask = ObjectMask::new(image, None);
                    if centre_on_object(image, &mask)
                        || attempts == self.config.max_orientations_view_finder
                    {
                        self.phase = Phase::OrientPatch { attempts: 0 };
                        continue;
                    }
                    self.phase = Phase::OrientViewFinder {
                        attempts: attempts + 1,
                    };
                    return self.orient(image, &mask).map(Positioning::Act);
                }
                Phase::OrientPatch { attempts } => {
                    let image = self.image(obs, &self.patch_id)?;
                    let mask = ObjectMask::new(image, None);
                    if centre_on_object(image, &mask) {
                        return Ok(Positioning::Done);
                    }
                    if attempts == self.config.max_orientations_patch {
                        return Err(MotorError::Positioning(format!(
                            "the centre of '{}' is still off the object after {attempts} orientations",
                            self.patch_id
                        )));
                    }
                    self.phase = Phase::OrientPatch {
                        attempts: attempts + 1,
                    };
                    return self.orient(image, &mask).map(Positioning::Act);
                }
            }
        }
    }

    /// `[LookDown(down), TurnLeft(left)]` that turn the camera towards the on-object
    /// pixel maximising the smoothed mask times the mask.
    fn orient(&self, image: &CameraImage, mask: &ObjectMask) -> Result<Vec<Action>, MotorError> {
        let (row, col) =
            smoothed_mask_peak(image.width, image.height, &mask.mask).ok_or_else(|| {
                MotorError::Positioning(format!("sensor '{}' sees no object", image.sensor_id))
            })?;
        let target = image.point_in_body(row, col);
        // Camera-frame direction to the target (the camera's own position is used:
        // Monty's unrotated sensor offset is the same for the zero offsets it uses).
        let camera_from_body = image.body_from_camera.inverse();
        let u = (camera_from_body * Point3::from(target)).coords;
        let left = -u.x.atan2(-u.z).to_degrees();
        let down = -u.y.atan2(u.x.hypot(u.z)).to_degrees();
        Ok(vec![
            Action::LookDown {
                agent_id: self.agent_id.clone(),
                rotation_degrees: down,
                constraint_degrees: self.config.constraint_degrees,
            },
            Action::TurnLeft {
                agent_id: self.agent_id.clone(),
                rotation_degrees: left,
            },
        ])
    }
}

fn centre_on_object(image: &CameraImage, mask: &ObjectMask) -> bool {
    mask.mask[image.index(image.height / 2, image.width / 2)]
}

/// Argmax (first in row-major order) of `gauss(mask) * mask`, with sigma = width / 16
/// pixels, zero padding and the kernel truncated at 4 sigma (SciPy's `gaussian_filter`
/// defaults). `None` for an empty mask.
pub fn smoothed_mask_peak(width: usize, height: usize, mask: &[bool]) -> Option<(usize, usize)> {
    let sigma = (width / 16).max(1) as f64;
    let radius = (4.0 * sigma + 0.5) as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / total).collect();
    let value = |r: usize, c: usize| if mask[r * width + c] { 1.0 } else { 0.0 };
    let mut rows = vec![0.0; width * height];
    for r in 0..height {
        for c in 0..width {
            let mut acc = 0.0;
            for (k, w) in kernel.iter().enumerate() {
                let cc = c as isize + k as isize - radius;
                if (0..width as isize).contains(&cc) {
                    acc += w * value(r, cc as usize);
                }
            }
            rows[r * width + c] = acc;
        }
    }
    let mut best: Option<((usize, usize), f64)> = None;
    for r in 0..height {
        for c in 0..width {
            if !mask[r * width + c] {
                continue;
            }
            let mut acc = 0.0;
            for (k, w) in kernel.iter().enumerate() {
                let rr = r as isize + k as isize - radius;
                if (0..height as isize).contains(&rr) {
                    acc += w * rows[rr as usize * width + c];
                }
            }
            if best.is_none_or(|(_, v)| acc > v) {
                best = Some(((r, c), acc));
            }
        }
    }
    best.map(|(p, _)| p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_is_inside_the_largest_blob() {
        let (w, h) = (64, 64);
        let mut mask = vec![false; w * h];
        // A large square blob in the top-left and a single stray pixel bottom-right.
        for r in 5..25 {
            for c in 8..30 {
                mask[r * w + c] = true;
            }
        }
        mask[60 * w + 60] = true;
        let (r, c) = smoothed_mask_peak(w, h, &mask).unwrap();
        assert!(
            (13..=16).contains(&r) && (17..=20).contains(&c),
            "peak at {r},{c}"
        );
        assert!(smoothed_mask_peak(w, h, &vec![false; w * h]).is_none());
    }
}
