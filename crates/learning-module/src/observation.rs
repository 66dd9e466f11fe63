//! What the LM takes from a CMP State: the location and the features used for learning
//! and matching (ALGORITHM.md 3.3, 4.3 "Query features").

use cmp_messages::{PoseVectors, State, Vec3};
use serde::{Deserialize, Serialize};

use crate::LmError;

/// One feature observation, the LM's input (the spec's term; distinct from the
/// environment's `Observation`, the rendered images): location in the body frame, pose
/// vectors and the matching features. Models hold the same record in the model frame (3.6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FeatureObservation {
    /// Location (body frame for a percept, model frame for a stored point), metres.
    pub location: Vec3,
    /// Rows `n`, `d1`, `d2`.
    pub pose_vectors: PoseVectors,
    /// Whether `d1`/`d2` are meaningful (`|k1 - k2| >= 10`).
    pub pose_fully_defined: bool,
    /// Hue, saturation, value.
    pub hsv: Option<[f64; 3]>,
    /// `sign(k) ln(1 + |k|)` of `(k1, k2)`.
    pub principal_curvatures_log: Option<[f64; 2]>,
}

impl FeatureObservation {
    /// The observation a State carries when it processes features; `Ok(None)` for a
    /// location-only State. A processed State must validate (cmp-messages) and have a
    /// location.
    pub fn from_state(state: &State) -> Result<Option<Self>, LmError> {
        if !state.process_features_in_lm {
            return Ok(None);
        }
        state.validate()?;
        let location = state.location.ok_or_else(|| LmError::MissingLocation {
            sender: state.sender_id.clone(),
        })?;
        // validate() guarantees both when features are processed.
        let Some((pose_vectors, pose_fully_defined)) = state.pose() else {
            return Err(cmp_messages::MessageError::MissingFeature {
                sender: state.sender_id.clone(),
                missing: "pose_vectors",
            }
            .into());
        };
        let f = &state.non_morphological_features;
        Ok(Some(Self {
            location,
            pose_vectors,
            pose_fully_defined,
            hsv: f.hsv,
            principal_curvatures_log: f.principal_curvatures_log,
        }))
    }
}
