//! MuJoCo's error and warning callbacks, routed to `tracing` (MUJOCO.md section 6).
//! The C guard (csrc/guard.c) turns errors inside guarded calls into return codes.

use std::ffi::{c_char, c_int, CStr};
use std::sync::Once;

unsafe extern "C" {
    fn tbs_install_handlers(logger: unsafe extern "C" fn(c_int, *const c_char));
}

unsafe extern "C" fn log_message(level: c_int, message: *const c_char) {
    // SAFETY: MuJoCo passes a NUL-terminated message that lives for the call.
    let text = unsafe { CStr::from_ptr(message) }.to_string_lossy();
    if level >= 2 {
        tracing::error!(target: "mujoco", "{text}");
    } else {
        tracing::warn!(target: "mujoco", "{text}");
    }
}

static INSTALL: Once = Once::new();

/// Installs the handlers once per process, before any other MuJoCo call.
pub(crate) fn install() {
    INSTALL.call_once(|| {
        // SAFETY: sets MuJoCo's global callback pointers to the C guard's handlers; done
        // once, before any environment makes MuJoCo calls.
        unsafe { tbs_install_handlers(log_message) };
    });
}
