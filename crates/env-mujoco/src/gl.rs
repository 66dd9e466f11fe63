//! Headless OpenGL through EGL's surfaceless Mesa platform (MUJOCO.md section 3) and,
//! for a second llvmpipe screen, Mesa's software EGL device.
//!
//! Each EGL display is initialised once and never terminated (terminating one would
//! invalidate every context on it). There is one context per environment, current on the
//! thread that created it.
//!
//! Mesa 22.3's llvmpipe is not safe for contexts of one display used from several
//! threads at once: mapping a resource (every `glReadPixels`) walks the scene lists of
//! *all* contexts of the display's screen (`llvmpipe_flush_resource`) without their
//! locks, while another thread may be appending to its own list or freeing it. Long
//! two-worker runs crashed there (`lp_scene_is_resource_referenced`). So there are two
//! displays, each with its own llvmpipe screen: the surfaceless platform and the
//! software device of `EGL_EXT_platform_device`. Each thread is given the one with the
//! fewest live threads on its first context, and every GL call sequence holds that
//! display's lock ([`GlContext::current`]): uncontended when each thread has a display
//! to itself (two workers), and serialising the threads that share one otherwise.

use std::cell::Cell;
use std::ffi::{c_char, c_void};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};

use crate::EnvError;

type EglDisplay = *mut c_void;
type EglConfig = *mut c_void;
type EglContext = *mut c_void;
type EglSurface = *mut c_void;
type EglBoolean = u32;

const EGL_PLATFORM_SURFACELESS_MESA: u32 = 0x31DD;
const EGL_PLATFORM_DEVICE_EXT: u32 = 0x313F;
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
const EGL_EXTENSIONS: i32 = 0x3055;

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
    fn eglGetProcAddress(name: *const c_char) -> *mut c_void;
    fn eglQueryString(display: EglDisplay, name: i32) -> *const c_char;
}

/// `eglQueryDevicesEXT` (EGL_EXT_device_enumeration).
type QueryDevices =
    unsafe extern "C" fn(max: i32, devices: *mut *mut c_void, count: *mut i32) -> EglBoolean;
/// `eglQueryDeviceStringEXT` (EGL_EXT_device_query).
type QueryDeviceString = unsafe extern "C" fn(device: *mut c_void, name: i32) -> *const c_char;

const INSTALL_HINT: &str = "install libegl1 libegl-mesa0 libgl1-mesa-dri \
    (EGL_LOG_LEVEL=debug shows the cause)";

/// An initialised EGL display with its config, and the lock its GL call sequences hold.
#[derive(Debug)]
struct Display {
    handle: usize,
    config: usize,
    lock: Mutex<()>,
    /// Live threads given this display.
    threads: AtomicUsize,
}

/// The displays: the surfaceless one (required), then the software device's (optional).
static DISPLAYS: OnceLock<Result<Vec<Display>, String>> = OnceLock::new();
/// A thread's display, once it has created a context; released when the thread ends.
struct Assignment(Cell<Option<usize>>);

impl Drop for Assignment {
    fn drop(&mut self) {
        if let (Some(i), Some(Ok(displays))) = (self.0.get(), DISPLAYS.get()) {
            displays[i].threads.fetch_sub(1, Ordering::Relaxed);
        }
    }
}

thread_local! {
    static THREAD_DISPLAY: Assignment = const { Assignment(Cell::new(None)) };
}

fn egl_error() -> i32 {
    // SAFETY: eglGetError has no preconditions.
    unsafe { eglGetError() }
}

/// Initialises `handle` and picks an RGBA8, depth-24, desktop-OpenGL config on it.
fn initialise(handle: EglDisplay, platform: &str) -> Result<Display, String> {
    let (mut major, mut minor) = (0, 0);
    // SAFETY: handle is a display returned by eglGetPlatformDisplay; major/minor are
    // valid out-pointers.
    if unsafe { eglInitialize(handle, &mut major, &mut minor) } == 0 {
        return Err(format!(
            "headless OpenGL unavailable: eglInitialize({platform}) failed (EGL error {:#x}); \
             {INSTALL_HINT}",
            egl_error()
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
    // SAFETY: attribs is EGL_NONE-terminated; config/count are valid out-pointers for one
    // config.
    let ok = unsafe { eglChooseConfig(handle, attribs.as_ptr(), &mut config, 1, &mut count) };
    if ok == 0 || count < 1 {
        return Err(format!(
            "headless OpenGL unavailable: no EGL config with RGBA8, depth 24 and desktop \
             OpenGL on {platform}; {INSTALL_HINT}"
        ));
    }
    tracing::debug!(major, minor, platform, "EGL display initialised");
    Ok(Display {
        handle: handle as usize,
        config: config as usize,
        lock: Mutex::new(()),
        threads: AtomicUsize::new(0),
    })
}

/// The surfaceless display.
fn surfaceless() -> Result<Display, String> {
    // SAFETY: EGL_PLATFORM_SURFACELESS_MESA takes no native display and a null attribute
    // list; the call only returns a handle or EGL_NO_DISPLAY.
    let handle = unsafe {
        eglGetPlatformDisplay(
            EGL_PLATFORM_SURFACELESS_MESA,
            std::ptr::null_mut(),
            std::ptr::null(),
        )
    };
    if handle.is_null() {
        return Err(format!(
            "headless OpenGL unavailable: eglGetPlatformDisplay(EGL_PLATFORM_SURFACELESS_MESA) \
             failed (EGL error {:#x}); {INSTALL_HINT}",
            egl_error()
        ));
    }
    initialise(handle, "EGL_PLATFORM_SURFACELESS_MESA")
}

/// Whether the space-separated extension list `list` (a C string, or null) has `name`.
fn has_extension(list: *const c_char, name: &str) -> bool {
    if list.is_null() {
        return false;
    }
    // SAFETY: EGL returns NUL-terminated static strings.
    let list = unsafe { std::ffi::CStr::from_ptr(list) };
    list.to_string_lossy().split_whitespace().any(|e| e == name)
}

/// The display of Mesa's software EGL device, a second llvmpipe screen. Only when every
/// EGL device is the software one: with a GPU, the surfaceless display may render on it,
/// and images must not depend on which display a thread was given.
fn device() -> Result<Display, String> {
    // SAFETY: EGL_NO_DISPLAY with EGL_EXTENSIONS queries the client extensions.
    let client = unsafe { eglQueryString(std::ptr::null_mut(), EGL_EXTENSIONS) };
    for needed in ["EGL_EXT_device_enumeration", "EGL_EXT_platform_device"] {
        if !has_extension(client, needed) {
            return Err(format!("{needed} is not available"));
        }
    }
    // SAFETY: the names are NUL-terminated; the calls return the functions or null.
    let (query, query_string) = unsafe {
        (
            eglGetProcAddress(c"eglQueryDevicesEXT".as_ptr()),
            eglGetProcAddress(c"eglQueryDeviceStringEXT".as_ptr()),
        )
    };
    if query.is_null() || query_string.is_null() {
        return Err("eglQueryDevicesEXT or eglQueryDeviceStringEXT is missing".into());
    }
    // SAFETY: the client extensions above define these functions with these signatures.
    let (query, query_string): (QueryDevices, QueryDeviceString) = unsafe {
        (
            std::mem::transmute::<*mut c_void, QueryDevices>(query),
            std::mem::transmute::<*mut c_void, QueryDeviceString>(query_string),
        )
    };
    let mut devices = [std::ptr::null_mut(); 16];
    let mut count = 0;
    // SAFETY: devices holds 16 entries; count is a valid out-pointer.
    if unsafe { query(16, devices.as_mut_ptr(), &mut count) } == 0 {
        return Err(format!(
            "eglQueryDevicesEXT failed (EGL error {:#x})",
            egl_error()
        ));
    }
    let devices = &devices[..usize::try_from(count).unwrap_or(0).min(devices.len())];
    // SAFETY: each device comes from eglQueryDevicesEXT.
    let software: Vec<bool> = devices
        .iter()
        .map(|&d| {
            has_extension(
                unsafe { query_string(d, EGL_EXTENSIONS) },
                "EGL_MESA_device_software",
            )
        })
        .collect();
    let device = match software.iter().position(|&s| s) {
        Some(i) if software.iter().all(|&s| s) => devices[i],
        Some(_) => return Err("a GPU EGL device exists besides the software one".into()),
        None => return Err("no software EGL device".into()),
    };
    // SAFETY: device comes from eglQueryDevicesEXT; no attributes.
    let handle =
        unsafe { eglGetPlatformDisplay(EGL_PLATFORM_DEVICE_EXT, device, std::ptr::null()) };
    if handle.is_null() {
        return Err(format!(
            "eglGetPlatformDisplay(EGL_PLATFORM_DEVICE_EXT) failed (EGL error {:#x})",
            egl_error()
        ));
    }
    initialise(handle, "EGL_PLATFORM_DEVICE_EXT")
}

fn displays() -> Result<&'static [Display], EnvError> {
    let result = DISPLAYS.get_or_init(|| {
        let mut displays = vec![surfaceless()?];
        match device() {
            Ok(d) => displays.push(d),
            Err(reason) => tracing::debug!(
                %reason,
                "one EGL display only: environments on different threads render in turn"
            ),
        }
        Ok(displays)
    });
    result
        .as_deref()
        .map_err(|message| EnvError::Gl(message.clone()))
}

/// How many EGL displays (llvmpipe screens) environments render on: 2, or 1 where the
/// software device is unavailable.
pub fn display_count() -> Result<usize, EnvError> {
    displays().map(<[Display]>::len)
}

/// This thread's display and its index, assigning the least used one on the first call.
fn thread_display() -> Result<(usize, &'static Display), EnvError> {
    /// Choosing and counting in one step, so that threads starting together spread out.
    static CHOOSING: Mutex<()> = Mutex::new(());
    let displays = displays()?;
    let index = THREAD_DISPLAY.with(|assignment| match assignment.0.get() {
        Some(i) => i,
        None => {
            let _choosing = lock(&CHOOSING);
            let i = (0..displays.len())
                .min_by_key(|&i| displays[i].threads.load(Ordering::Relaxed))
                .unwrap_or(0);
            displays[i].threads.fetch_add(1, Ordering::Relaxed);
            assignment.0.set(Some(i));
            i
        }
    });
    Ok((index, &displays[index]))
}

/// Proof that this thread holds its display's lock with an environment's context
/// current: GL calls are safe while it lives.
#[must_use = "GL calls are only safe while the guard lives"]
pub(crate) struct GlCurrent {
    _lock: MutexGuard<'static, ()>,
}

/// An EGL context with desktop OpenGL (compatibility profile), made current on the
/// thread that created it.
#[derive(Debug)]
pub(crate) struct GlContext {
    display: &'static Display,
    index: usize,
    context: EglContext,
}

/// Takes `lock`. It guards no data, so a panic while holding it leaves nothing
/// inconsistent: a poisoned lock is taken all the same.
fn lock(lock: &'static Mutex<()>) -> MutexGuard<'static, ()> {
    lock.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl GlContext {
    /// Creates a context on this thread's display and makes it current.
    pub(crate) fn new() -> Result<Self, EnvError> {
        let (index, display) = thread_display()?;
        let handle = display.handle as EglDisplay;
        let guard = lock(&display.lock);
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
            return Err(EnvError::Gl(format!(
                "eglCreateContext failed (EGL error {:#x}); {INSTALL_HINT}",
                egl_error()
            )));
        }
        let gl = Self {
            display,
            index,
            context,
        };
        let current = gl.make_current();
        // Dropping `gl` on an error takes the lock again.
        drop(guard);
        current.map(|()| gl)
    }

    /// Which display (in [`display_count`]) the context is on.
    pub(crate) fn display_index(&self) -> usize {
        self.index
    }

    /// Takes this thread's display lock and makes this context current: hold the guard
    /// across every GL call sequence (see the module doc).
    pub(crate) fn current(&self) -> Result<GlCurrent, EnvError> {
        let guard = lock(&self.display.lock);
        self.make_current()?;
        Ok(GlCurrent { _lock: guard })
    }

    /// Makes this context current on the calling thread if it is not already.
    /// Rendering without it current silently does nothing (MUJOCO.md section 3).
    fn make_current(&self) -> Result<(), EnvError> {
        // SAFETY: eglGetCurrentContext has no preconditions.
        if unsafe { eglGetCurrentContext() } == self.context {
            return Ok(());
        }
        // SAFETY: display and context are valid; surfaceless contexts take no surfaces.
        let ok = unsafe {
            eglMakeCurrent(
                self.display.handle as EglDisplay,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                self.context,
            )
        };
        if ok == 0 {
            return Err(EnvError::Gl(format!(
                "eglMakeCurrent failed (EGL error {:#x})",
                egl_error()
            )));
        }
        Ok(())
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        let _lock = lock(&self.display.lock);
        let handle = self.display.handle as EglDisplay;
        // SAFETY: the context was created on this display; releasing and destroying it is
        // valid whether or not it is current. The display stays initialised for others.
        unsafe {
            if eglGetCurrentContext() == self.context {
                eglMakeCurrent(
                    handle,
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                );
            }
            eglDestroyContext(handle, self.context);
        }
    }
}
