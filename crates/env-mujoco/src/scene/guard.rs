//! The Rust side of the C error guard (csrc/guard.c, MUJOCO.md section 6): its entry
//! points, and [`guarded`], which runs one of them and turns a MuJoCo error into an
//! [`EnvError`].

use std::ffi::{c_char, c_int, CStr};

use mujoco_sys as sys;

use crate::EnvError;

pub(super) const ERR_SIZE: usize = 1024;

/// Declares the guard's entry points. Each takes its MuJoCo arguments followed by an
/// error buffer and that buffer's size, and returns 0 when MuJoCo raised an error
/// (whose message it then wrote into the buffer), 1 otherwise.
macro_rules! guarded_entry_points {
    ($($(#[$meta:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?);)*) => {
        unsafe extern "C" {
            $(
                $(#[$meta])*
                pub(super) fn $name($($arg: $ty,)* err: *mut c_char, size: c_int) -> c_int;
            )*
        }
    };
}

guarded_entry_points! {
    fn tbs_make_data(m: *const sys::mjModel, out: *mut *mut sys::mjData);
    fn tbs_make_scene(m: *const sys::mjModel, scn: *mut sys::mjvScene, maxgeom: c_int);
    fn tbs_make_context(m: *const sys::mjModel, con: *mut sys::mjrContext, fontscale: c_int);
    fn tbs_kinematics(m: *const sys::mjModel, d: *mut sys::mjData);
    #[allow(clippy::too_many_arguments)]
    fn tbs_update_scene(
        m: *const sys::mjModel, d: *mut sys::mjData, opt: *const sys::mjvOption,
        pert: *const sys::mjvPerturb, cam: *mut sys::mjvCamera, scn: *mut sys::mjvScene,
    );
    #[allow(clippy::too_many_arguments)]
    fn tbs_render_camera(
        m: *const sys::mjModel, d: *mut sys::mjData, opt: *const sys::mjvOption,
        pert: *const sys::mjvPerturb, cam: *mut sys::mjvCamera, scn: *mut sys::mjvScene,
        con: *const sys::mjrContext, update_scene: c_int, width: c_int, height: c_int,
        rgb: *mut u8, depth: *mut f32,
    );
}

/// The message MuJoCo (or the guard) wrote into an error buffer, trimmed.
pub(super) fn error_text(buf: &[c_char]) -> String {
    // SAFETY: the buffer is zero-initialised and MuJoCo/snprintf write a terminated string.
    unsafe { CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .trim()
        .to_owned()
}

/// Runs one guarded call with a fresh error buffer: `call` gets the buffer and its size
/// and says whether it succeeded. A failure becomes [`EnvError::MuJoCo`] with the text
/// `"{what}: {message}"`.
pub(super) fn guarded(
    what: &str,
    call: impl FnOnce(*mut c_char, c_int) -> bool,
) -> Result<(), EnvError> {
    let mut err = [0 as c_char; ERR_SIZE];
    if call(err.as_mut_ptr(), ERR_SIZE as c_int) {
        Ok(())
    } else {
        Err(EnvError::MuJoCo(format!("{what}: {}", error_text(&err))))
    }
}
