//! Headless OpenGL through EGL's surfaceless Mesa platform (MUJOCO.md section 3).
//!
//! One EGL display per process (initialised once, never terminated: terminating it would
//! invalidate every other environment's context), one context per environment, current
//! on the thread that created it.

use std::ffi::c_void;
use std::sync::OnceLock;

use crate::EnvError;

type EglDisplay = *mut c_void;
type EglConfig = *mut c_void;
type EglContext = *mut c_void;
type EglSurface = *mut c_void;
type EglBoolean = u32;

const EGL_PLATFORM_SURFACELESS_MESA: u32 = 0x31DD;
const EGL_SURFACE_TYPE: i32 = 0x3033;
const EGL_RED_SIZE: i32 = 0x3024;
const EGL_GREEN_SIZE: i32 = 0x3023;
const EGL_BLUE_SIZE: i32 = 0x3022;
const EGL_ALPHA_SIZE: i32 = 0x3021;
const EGL_DEPTH_SIZE: i32 = 0x3025;
const EGL_STENCIL_SIZE: i32 = 0x3026;
const EGL_RENDERABLE_TYPE: i32 = 0x3040;
const EGL_OPENGL_BIT: i32 = 0x0008;
const EGL_NONE: i32 = 0x3038;
const EGL_OPENGL_API: u32 = 0x30A2;

#[link(name = "EGL")]
unsafe extern "C" {
    fn eglGetPlatformDisplay(
        platform: u32,
        native: *mut c_void,
        attribs: *const isize,
    ) -> EglDisplay;
    fn eglInitialize(display: EglDisplay, major: *mut i32, minor: *mut i32) -> EglBoolean;
    fn eglChooseConfig(
        display: EglDisplay,
        attribs: *const i32,
        configs: *mut EglConfig,
        size: i32,
        count: *mut i32,
    ) -> EglBoolean;
    fn eglBindAPI(api: u32) -> EglBoolean;
    fn eglCreateContext(
        display: EglDisplay,
        config: EglConfig,
        share: EglContext,
        attribs: *const i32,
    ) -> EglContext;
    fn eglMakeCurrent(
        display: EglDisplay,
        draw: EglSurface,
        read: EglSurface,
        context: EglContext,
    ) -> EglBoolean;
    fn eglGetCurrentContext() -> EglContext;
    fn eglDestroyContext(display: EglDisplay, context: EglContext) -> EglBoolean;
    fn eglGetError() -> i32;
}

const INSTALL_HINT: &str = "install libegl1 libegl-mesa0 libgl1-mesa-dri \
    (EGL_LOG_LEVEL=debug shows the cause)";

struct Display {
    handle: usize,
    config: usize,
}

static DISPLAY: OnceLock<Result<Display, String>> = OnceLock::new();

fn display() -> Result<&'static Display, EnvError> {
    let result = DISPLAY.get_or_init(|| {
        // SAFETY: EGL_PLATFORM_SURFACELESS_MESA takes no native display and a null
        // attribute list; the call only returns a handle or EGL_NO_DISPLAY.
        let handle = unsafe {
            eglGetPlatformDisplay(
                EGL_PLATFORM_SURFACELESS_MESA,
                std::ptr::null_mut(),
                std::ptr::null(),
            )
        };
        if handle.is_null() {
            // SAFETY: eglGetError has no preconditions.
            let code = unsafe { eglGetError() };
            return Err(format!(
                "headless OpenGL unavailable: eglGetPlatformDisplay(EGL_PLATFORM_SURFACELESS_MESA) \
                 failed (EGL error {code:#x}); {INSTALL_HINT}"
            ));
        }
        let (mut major, mut minor) = (0, 0);
        // SAFETY: handle is a valid display; major/minor are valid out-pointers.
        if unsafe { eglInitialize(handle, &mut major, &mut minor) } == 0 {
            // SAFETY: eglGetError has no preconditions.
            let code = unsafe { eglGetError() };
            return Err(format!(
                "headless OpenGL unavailable: eglInitialize(EGL_PLATFORM_SURFACELESS_MESA) \
                 failed (EGL error {code:#x}); {INSTALL_HINT}"
            ));
        }
        let attribs = [
            EGL_SURFACE_TYPE,
            0,
            EGL_RED_SIZE,
            8,
            EGL_GREEN_SIZE,
            8,
            EGL_BLUE_SIZE,
            8,
            EGL_ALPHA_SIZE,
            8,
            EGL_DEPTH_SIZE,
            24,
            EGL_STENCIL_SIZE,
            8,
            EGL_RENDERABLE_TYPE,
            EGL_OPENGL_BIT,
            EGL_NONE,
        ];
        let mut config: EglConfig = std::ptr::null_mut();
        let mut count = 0;
        // SAFETY: attribs is EGL_NONE-terminated; config/count are valid out-pointers
        // for one config.
        let ok = unsafe { eglChooseConfig(handle, attribs.as_ptr(), &mut config, 1, &mut count) };
        if ok == 0 || count < 1 {
            return Err(format!(
                "headless OpenGL unavailable: no EGL config with RGBA8, depth 24 and desktop \
                 OpenGL; {INSTALL_HINT}"
            ));
        }
        tracing::debug!(major, minor, "EGL surfaceless display initialised");
        Ok(Display {
            handle: handle as usize,
            config: config as usize,
        })
    });
    result
        .as_ref()
        .map_err(|message| EnvError::Gl(message.clone()))
}

/// An EGL context with desktop OpenGL (compatibility profile), made current on the
/// thread that created it.
#[derive(Debug)]
pub(crate) struct GlContext {
    display: EglDisplay,
    context: EglContext,
}

impl GlContext {
    /// Creates a context and makes it current on this thread.
    pub(crate) fn new() -> Result<Self, EnvError> {
        let display = display()?;
        let handle = display.handle as EglDisplay;
        // SAFETY: eglBindAPI only selects the API for this thread.
        if unsafe { eglBindAPI(EGL_OPENGL_API) } == 0 {
            return Err(EnvError::Gl(format!(
                "eglBindAPI(EGL_OPENGL_API) failed: desktop OpenGL is not available; {INSTALL_HINT}"
            )));
        }
        // SAFETY: display and config come from a successful initialisation; no share
        // context and no attributes, which gives the compatibility profile MuJoCo needs.
        let context = unsafe {
            eglCreateContext(
                handle,
                display.config as EglConfig,
                std::ptr::null_mut(),
                std::ptr::null(),
            )
        };
        if context.is_null() {
            // SAFETY: eglGetError has no preconditions.
            let code = unsafe { eglGetError() };
            return Err(EnvError::Gl(format!(
                "eglCreateContext failed (EGL error {code:#x}); {INSTALL_HINT}"
            )));
        }
        let gl = Self {
            display: handle,
            context,
        };
        gl.make_current()?;
        Ok(gl)
    }

    /// Makes this context current on the calling thread if it is not already.
    /// Rendering without it current silently does nothing (MUJOCO.md section 3).
    pub(crate) fn make_current(&self) -> Result<(), EnvError> {
        // SAFETY: eglGetCurrentContext has no preconditions.
        if unsafe { eglGetCurrentContext() } == self.context {
            return Ok(());
        }
        // SAFETY: display and context are valid; surfaceless contexts take no surfaces.
        let ok = unsafe {
            eglMakeCurrent(
                self.display,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                self.context,
            )
        };
        if ok == 0 {
            // SAFETY: eglGetError has no preconditions.
            let code = unsafe { eglGetError() };
            return Err(EnvError::Gl(format!(
                "eglMakeCurrent failed (EGL error {code:#x})"
            )));
        }
        Ok(())
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        // SAFETY: the context was created on this display; releasing and destroying it is
        // valid whether or not it is current. The display stays initialised for others.
        unsafe {
            if eglGetCurrentContext() == self.context {
                eglMakeCurrent(
                    self.display,
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                );
            }
            eglDestroyContext(self.display, self.context);
        }
    }
}
