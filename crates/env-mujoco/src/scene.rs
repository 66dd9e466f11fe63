//! One compiled MuJoCo scene: a single object on a mocap body plus the agent's mocap
//! body carrying the cameras, with its render state (MUJOCO.md sections 4 and 5).

use std::ffi::{c_char, c_int, CStr, CString};
use std::fmt::Write as _;
use std::path::Path;

use mujoco_sys as sys;
use object_assets::ObjectAsset;

use crate::{EnvConfig, EnvError};

unsafe extern "C" {
    fn tbs_make_data(
        m: *const sys::mjModel,
        out: *mut *mut sys::mjData,
        err: *mut c_char,
        size: c_int,
    ) -> c_int;
    fn tbs_make_scene(
        m: *const sys::mjModel,
        scn: *mut sys::mjvScene,
        maxgeom: c_int,
        err: *mut c_char,
        size: c_int,
    ) -> c_int;
    fn tbs_make_context(
        m: *const sys::mjModel,
        con: *mut sys::mjrContext,
        fontscale: c_int,
        err: *mut c_char,
        size: c_int,
    ) -> c_int;
    fn tbs_kinematics(
        m: *const sys::mjModel,
        d: *mut sys::mjData,
        err: *mut c_char,
        size: c_int,
    ) -> c_int;
    #[allow(clippy::too_many_arguments)]
    fn tbs_render_camera(
        m: *const sys::mjModel,
        d: *mut sys::mjData,
        opt: *const sys::mjvOption,
        pert: *const sys::mjvPerturb,
        cam: *mut sys::mjvCamera,
        scn: *mut sys::mjvScene,
        con: *const sys::mjrContext,
        update_scene: c_int,
        width: c_int,
        height: c_int,
        rgb: *mut u8,
        depth: *mut f32,
        err: *mut c_char,
        size: c_int,
    ) -> c_int;
}

const ERR_SIZE: usize = 1024;

fn error_text(buf: &[c_char]) -> String {
    // SAFETY: the buffer is zero-initialised and MuJoCo/snprintf write a terminated string.
    unsafe { CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .trim()
        .to_owned()
}

fn xml_escape(path: &Path) -> String {
    path.display()
        .to_string()
        .replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
}

/// The MJCF for one object and the agent's cameras. Paths are absolute, so the XML
/// compiles from wherever it is written.
pub(crate) fn scene_xml(config: &EnvConfig, asset: &ObjectAsset) -> String {
    let (offwidth, offheight) = config.offscreen_size();
    let mut xml = String::new();
    let l = &config.lighting;
    let _ = write!(
        xml,
        r#"<mujoco model="tbs-{name}">
  <compiler angle="radian"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <global offwidth="{offwidth}" offheight="{offheight}"/>
    <quality offsamples="0"/>
    <map znear="{znear}" zfar="{zfar}"/>
    <headlight ambient="{a} {a} {a}" diffuse="{d} {d} {d}" specular="0 0 0"/>
  </visual>
  <asset>
    <mesh name="object" file="{mesh}"/>
"#,
        name = asset.name,
        znear = config.znear_m,
        zfar = config.zfar_m,
        a = l.headlight_ambient,
        d = l.headlight_diffuse,
        mesh = xml_escape(&asset.mesh_obj),
    );
    let [r, g, b, alpha] = asset.rgba;
    match &asset.texture_png {
        Some(png) => {
            let _ = writeln!(
                xml,
                r#"    <texture name="texture" type="2d" file="{}"/>
    <material name="object" texture="texture" rgba="{r} {g} {b} {alpha}" specular="0" shininess="0"/>"#,
                xml_escape(png)
            );
        }
        None => {
            let _ = writeln!(
                xml,
                r#"    <material name="object" rgba="{r} {g} {b} {alpha}" specular="0" shininess="0"/>"#
            );
        }
    }
    xml.push_str("  </asset>\n  <worldbody>\n");
    if let Some(light) = &l.directional_light {
        let _ = writeln!(
            xml,
            r#"    <light directional="true" pos="{} {} {}" dir="{} {} {}" diffuse="{d} {d} {d}" specular="{s} {s} {s}" castshadow="false"/>"#,
            light.position[0],
            light.position[1],
            light.position[2],
            light.direction[0],
            light.direction[1],
            light.direction[2],
            d = light.diffuse,
            s = light.specular,
        );
    }
    xml.push_str(
        r#"    <body name="object" mocap="true">
      <geom type="mesh" mesh="object" material="object" contype="0" conaffinity="0"/>
    </body>
    <body name="agent" mocap="true">
"#,
    );
    for sensor in &config.sensors {
        let [x, y, z] = sensor.offset_m;
        let _ = writeln!(
            xml,
            r#"      <camera name="{}" pos="{x} {y} {z}" fovy="{}"/>"#,
            sensor.id,
            sensor.fovy_deg()
        );
    }
    xml.push_str("    </body>\n  </worldbody>\n</mujoco>\n");
    xml
}

/// Owned MuJoCo handles for one compiled scene. Freed in `Drop`; the GL context that
/// created `context` must be current then (the environment guarantees it).
pub(crate) struct LoadedScene {
    model: *mut sys::mjModel,
    data: *mut sys::mjData,
    scene: Box<sys::mjvScene>,
    context: Box<sys::mjrContext>,
    option: Box<sys::mjvOption>,
    perturb: Box<sys::mjvPerturb>,
    camera: Box<sys::mjvCamera>,
    agent_mocap: usize,
    object_mocap: usize,
}

impl std::fmt::Debug for LoadedScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedScene").finish_non_exhaustive()
    }
}

impl LoadedScene {
    /// Compiles `xml_path` and creates its data, scene and render context. A GL context
    /// must be current on this thread.
    pub(crate) fn load(xml_path: &Path, camera_count: usize) -> Result<Self, EnvError> {
        let path_c =
            CString::new(xml_path.to_string_lossy().as_bytes()).map_err(|_| EnvError::Scene {
                path: xml_path.to_owned(),
                message: "path contains NUL".into(),
            })?;
        let mut err = [0 as c_char; ERR_SIZE];
        // SAFETY: path_c is a valid C string, no VFS, err is a writable buffer of the
        // given size. mj_loadXML reports failures through err, not mju_error.
        let model = unsafe {
            sys::mj_loadXML(
                path_c.as_ptr(),
                std::ptr::null(),
                err.as_mut_ptr(),
                ERR_SIZE as c_int,
            )
        };
        if model.is_null() {
            return Err(EnvError::Scene {
                path: xml_path.to_owned(),
                message: error_text(&err),
            });
        }
        let mut scene = LoadedScene {
            model,
            data: std::ptr::null_mut(),
            // SAFETY: these are plain C structs for which all-zero is a valid state;
            // each is initialised by its mj*_default* function below.
            scene: Box::new(unsafe { std::mem::zeroed() }),
            context: Box::new(unsafe { std::mem::zeroed() }),
            option: Box::new(unsafe { std::mem::zeroed() }),
            perturb: Box::new(unsafe { std::mem::zeroed() }),
            camera: Box::new(unsafe { std::mem::zeroed() }),
            agent_mocap: 0,
            object_mocap: 0,
        };
        // SAFETY: model is non-null and owned by `scene`, which frees it on error paths.
        let m = unsafe { &*model };
        if m.ncam as usize != camera_count || m.nmocap != 2 {
            return Err(EnvError::Scene {
                path: xml_path.to_owned(),
                message: format!(
                    "expected {camera_count} cameras and 2 mocap bodies, found {} and {}",
                    m.ncam, m.nmocap
                ),
            });
        }
        let body_id = |name: &str| -> Result<usize, EnvError> {
            let c = CString::new(name).expect("static name");
            // SAFETY: model is valid; mj_name2id only reads names.
            let id =
                unsafe { sys::mj_name2id(model, sys::mjtObj::mjOBJ_BODY as c_int, c.as_ptr()) };
            // SAFETY: body_mocapid has nbody entries and id < nbody when >= 0.
            let mocap = if id >= 0 {
                unsafe { *m.body_mocapid.add(id as usize) }
            } else {
                -1
            };
            usize::try_from(mocap).map_err(|_| EnvError::Scene {
                path: xml_path.to_owned(),
                message: format!("body '{name}' is missing or not a mocap body"),
            })
        };
        scene.agent_mocap = body_id("agent")?;
        scene.object_mocap = body_id("object")?;
        // SAFETY: model is valid; the guard turns MuJoCo errors into a return code.
        if unsafe { tbs_make_data(model, &mut scene.data, err.as_mut_ptr(), ERR_SIZE as c_int) }
            == 0
            || scene.data.is_null()
        {
            return Err(EnvError::MuJoCo(format!(
                "mj_makeData: {}",
                error_text(&err)
            )));
        }
        // SAFETY: the structs are boxed (stable addresses) and initialised by MuJoCo's
        // default functions before use; model is valid; a GL context is current (caller).
        unsafe {
            sys::mjv_defaultOption(&mut *scene.option);
            sys::mjv_defaultPerturb(&mut *scene.perturb);
            sys::mjv_defaultCamera(&mut *scene.camera);
            sys::mjv_defaultScene(&mut *scene.scene);
            sys::mjr_defaultContext(&mut *scene.context);
            if tbs_make_scene(
                model,
                &mut *scene.scene,
                100,
                err.as_mut_ptr(),
                ERR_SIZE as c_int,
            ) == 0
            {
                return Err(EnvError::MuJoCo(format!(
                    "mjv_makeScene: {}",
                    error_text(&err)
                )));
            }
            if tbs_make_context(
                model,
                &mut *scene.context,
                sys::mjtFontScale::mjFONTSCALE_100 as c_int,
                err.as_mut_ptr(),
                ERR_SIZE as c_int,
            ) == 0
            {
                return Err(EnvError::MuJoCo(format!(
                    "mjr_makeContext: {}",
                    error_text(&err)
                )));
            }
            sys::mjr_setBuffer(
                sys::mjtFramebuffer::mjFB_OFFSCREEN as c_int,
                &mut *scene.context,
            );
            if scene.context.currentBuffer != sys::mjtFramebuffer::mjFB_OFFSCREEN as c_int {
                return Err(EnvError::MuJoCo(
                    "the offscreen framebuffer could not be selected".into(),
                ));
            }
        }
        scene.camera.type_ = sys::mjtCamera::mjCAMERA_FIXED as c_int;
        Ok(scene)
    }

    fn write_mocap(&mut self, index: usize, position: [f64; 3], quat_wxyz: [f64; 4]) {
        // SAFETY: data is valid and mocap_pos/mocap_quat hold nmocap (= 2) entries of 3
        // and 4 doubles; index is one of the two ids found at load.
        unsafe {
            let d = &mut *self.data;
            std::ptr::copy_nonoverlapping(position.as_ptr(), d.mocap_pos.add(3 * index), 3);
            std::ptr::copy_nonoverlapping(quat_wxyz.as_ptr(), d.mocap_quat.add(4 * index), 4);
        }
    }

    pub(crate) fn set_object_pose(&mut self, position: [f64; 3], quat_wxyz: [f64; 4]) {
        self.write_mocap(self.object_mocap, position, quat_wxyz);
    }

    pub(crate) fn set_agent_mount_pose(&mut self, position: [f64; 3], quat_wxyz: [f64; 4]) {
        self.write_mocap(self.agent_mocap, position, quat_wxyz);
    }

    /// Runs kinematics so that camera poses follow the mocap bodies.
    pub(crate) fn forward(&mut self) -> Result<(), EnvError> {
        let mut err = [0 as c_char; ERR_SIZE];
        // SAFETY: model and data are valid and belong together.
        if unsafe { tbs_kinematics(self.model, self.data, err.as_mut_ptr(), ERR_SIZE as c_int) }
            == 0
        {
            return Err(EnvError::MuJoCo(format!(
                "mj_kinematics: {}",
                error_text(&err)
            )));
        }
        Ok(())
    }

    /// The world pose of camera `index` as MuJoCo computed it: position and row-major
    /// rotation matrix.
    pub(crate) fn camera_pose(&self, index: usize) -> ([f64; 3], [f64; 9]) {
        let mut position = [0.0; 3];
        let mut matrix = [0.0; 9];
        // SAFETY: data is valid; cam_xpos/cam_xmat hold ncam entries of 3 and 9 doubles
        // and index < ncam (checked at load).
        unsafe {
            let d = &*self.data;
            std::ptr::copy_nonoverlapping(d.cam_xpos.add(3 * index), position.as_mut_ptr(), 3);
            std::ptr::copy_nonoverlapping(d.cam_xmat.add(9 * index), matrix.as_mut_ptr(), 9);
        }
        (position, matrix)
    }

    /// Renders camera `index` into `rgb` (3 bytes per pixel) and `depth` (raw [0, 1]
    /// depth buffer), bottom row first. `update_scene` must be true for the first camera
    /// of a step.
    pub(crate) fn render(
        &mut self,
        index: usize,
        update_scene: bool,
        width: usize,
        height: usize,
        rgb: &mut [u8],
        depth: &mut [f32],
    ) -> Result<(), EnvError> {
        assert!(rgb.len() >= 3 * width * height && depth.len() >= width * height);
        self.camera.fixedcamid = index as c_int;
        if update_scene {
            // The bound framebuffer is GL state shared by every scene in this context:
            // after another scene was loaded or rendered, this scene's first render would
            // draw into that scene's buffer and read back stale pixels from its own.
            // SAFETY: the context belongs to this scene and was made current by the
            // caller; mjr_setBuffer only binds its offscreen framebuffer.
            unsafe {
                sys::mjr_setBuffer(
                    sys::mjtFramebuffer::mjFB_OFFSCREEN as c_int,
                    &mut *self.context,
                );
            }
        }
        let mut err = [0 as c_char; ERR_SIZE];
        // SAFETY: all handles are valid and belong to this scene, the buffers are large
        // enough for the viewport (asserted), the viewport fits the offscreen buffer
        // (sized from the same sensor list), and the caller made the GL context current.
        let ok = unsafe {
            tbs_render_camera(
                self.model,
                self.data,
                &*self.option,
                &*self.perturb,
                &mut *self.camera,
                &mut *self.scene,
                &*self.context,
                c_int::from(update_scene),
                width as c_int,
                height as c_int,
                rgb.as_mut_ptr(),
                depth.as_mut_ptr(),
                err.as_mut_ptr(),
                ERR_SIZE as c_int,
            )
        };
        if ok == 0 {
            return Err(EnvError::MuJoCo(format!("render: {}", error_text(&err))));
        }
        Ok(())
    }

    /// `(znear, zfar)` in metres: `vis.map.{znear,zfar} * stat.extent`.
    pub(crate) fn clip_planes_m(&self) -> (f64, f64) {
        // SAFETY: model is valid.
        let m = unsafe { &*self.model };
        let extent = m.stat.extent;
        (
            f64::from(m.vis.map.znear) * extent,
            f64::from(m.vis.map.zfar) * extent,
        )
    }
}

impl Drop for LoadedScene {
    fn drop(&mut self) {
        // SAFETY: each handle was created by MuJoCo for this scene and is freed once;
        // the environment makes its GL context current before dropping scenes.
        unsafe {
            sys::mjr_freeContext(&mut *self.context);
            sys::mjv_freeScene(&mut *self.scene);
            if !self.data.is_null() {
                sys::mj_deleteData(self.data);
            }
            sys::mj_deleteModel(self.model);
        }
    }
}
