//! The environment backends of this build: ray casting (`env-raycast`) always, MuJoCo
//! (`env-mujoco`) with the default `mujoco` feature. The runner does not pick one
//! itself: callers pass theirs in `RunPaths` (this is where they get them).

use std::sync::Arc;

use environment::Backend;

use crate::config::BackendKind;
use crate::setup::RunError;

/// The backend of `kind`, or an error when this build does not have it.
pub fn backend(kind: BackendKind) -> Result<Arc<dyn Backend>, RunError> {
    match kind {
        BackendKind::Raycast => Ok(Arc::new(env_raycast::RaycastBackend)),
        BackendKind::Mujoco => mujoco(),
    }
}

/// The backends this build has, by config name.
pub fn available() -> Vec<&'static str> {
    (BackendKind::ALL.iter())
        .filter(|(_, kind)| backend(*kind).is_ok())
        .map(|(name, _)| *name)
        .collect()
}

#[cfg(feature = "mujoco")]
fn mujoco() -> Result<Arc<dyn Backend>, RunError> {
    Ok(Arc::new(env_mujoco::MujocoBackend))
}

#[cfg(not(feature = "mujoco"))]
fn mujoco() -> Result<Arc<dyn Backend>, RunError> {
    Err(RunError::Backend(
        "this build has no MuJoCo backend (it was built without the `mujoco` feature): \
         set [environment] backend = \"raycast\" (or pass --backend raycast), or build \
         with the default features"
            .to_owned(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_build_has_raycast_and_mujoco_with_its_feature() {
        let names = available();
        assert!(names.contains(&"raycast"));
        assert_eq!(names.contains(&"mujoco"), cfg!(feature = "mujoco"));
        match backend(BackendKind::Mujoco) {
            Ok(b) => assert_eq!(b.name(), "mujoco"),
            Err(e) => assert!(e.to_string().contains("`mujoco` feature"), "{e}"),
        }
    }
}
