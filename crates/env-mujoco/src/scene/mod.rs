//! One compiled MuJoCo scene: a single object on a mocap body plus the agent's mocap
//! body carrying the cameras, with its render state (MUJOCO.md sections 4 and 5).

use std::ffi::{c_int, CString};
use std::path::Path;

use mujoco_sys as sys;

use crate::chunks::{
    faces_away, facing_margin, Chunk, CullingStats, FacePlane, Frustum, MeshData, MeshFrustum,
};

mod compiled;
mod guard;
mod xml;

use crate::{EnvError, SensorSpec};
pub(crate) use compiled::{Compiled, GeomPose};
use guard::{
    guarded, tbs_kinematics, tbs_make_context, tbs_make_data, tbs_make_scene, tbs_render_camera,
    tbs_update_scene,
};
pub(crate) use xml::scene_xml;

/// Slack added to a sensor's `max_depth_m` before chunks beyond it are left out: far
/// above the depth buffer's resolution at the patch's working depths (well under a
/// micrometre at 5 cm), so a left-out chunk's pixels would all have read deeper than
/// `max_depth_m`.
pub(crate) const MAX_DEPTH_MARGIN_M: f64 = 0.001;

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
    /// For a chunked scene: the chunks' bounding boxes, culled per camera.
    culling: Option<Culling>,
}

/// Frustum culling of a chunked scene: chunk `i` is geom `i`.
#[derive(Debug)]
struct Culling {
    /// Each chunk's bounding box in the object geom's frame: its centre (also for the
    /// drawing order and the back-face test), half extents, and the radius around the
    /// centre that holds the chunk.
    centres: Vec<[f64; 3]>,
    halves: Vec<[f64; 3]>,
    radii: Vec<f64>,
    /// Each chunk's face planes, for the back-face test.
    planes: Vec<Vec<FacePlane>>,
    /// Scratch: (squared distance, index into `saved`) of the chunks drawn.
    order: Vec<(f64, usize)>,
    /// Chunks drawn, offered and left out as facing away over all renders (for
    /// [`LoadedScene::culling_stats`]).
    stats: CullingStats,
    /// The scene's geoms after the step's `mjv_updateScene`, before culling.
    saved: Vec<sys::mjvGeom>,
}

/// Raw pointers to a scene's model, data, option, perturbation, camera and scene, in
/// the order the guard's view entry points take them (see [`LoadedScene::view_handles`]).
struct ViewHandles {
    m: *const sys::mjModel,
    d: *mut sys::mjData,
    opt: *const sys::mjvOption,
    pert: *const sys::mjvPerturb,
    cam: *mut sys::mjvCamera,
    scn: *mut sys::mjvScene,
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
        Self::from_model(Compiled::load(xml_path)?, xml_path, camera_count, None)
    }

    /// [`Self::load`] for a chunked scene (see [`crate::chunks`]): `chunked_xml` has one
    /// mesh geom per chunk of `chunks`, in order; `whole` and `pose` are the whole mesh
    /// and its geom pose as MuJoCo compiled them, which the chunks are given.
    pub(crate) fn load_chunked(
        chunked_xml: &Path,
        camera_count: usize,
        whole: &MeshData,
        pose: GeomPose,
        chunks: &[Chunk],
    ) -> Result<Self, EnvError> {
        let mut compiled = Compiled::load(chunked_xml)?;
        compiled
            .give_chunks(whole, pose, chunks)
            .map_err(|message| EnvError::Scene {
                path: chunked_xml.to_owned(),
                message,
            })?;
        let culling = Culling {
            centres: chunks.iter().map(|c| c.centre).collect(),
            halves: chunks.iter().map(|c| c.half_extents()).collect(),
            radii: chunks.iter().map(|c| c.radius).collect(),
            planes: chunks.iter().map(|c| c.planes.clone()).collect(),
            order: Vec::new(),
            stats: CullingStats::default(),
            saved: Vec::new(),
        };
        Self::from_model(compiled, chunked_xml, camera_count, Some(culling))
    }

    /// [`Self::load`] from a model already compiled from `xml_path`.
    pub(crate) fn from_compiled(
        compiled: Compiled,
        xml_path: &Path,
        camera_count: usize,
    ) -> Result<Self, EnvError> {
        Self::from_model(compiled, xml_path, camera_count, None)
    }

    /// Gives `compiled` (compiled from `xml_path`) its data and render state, and finds
    /// its two mocap bodies; `culling` is for a chunked scene.
    fn from_model(
        compiled: Compiled,
        xml_path: &Path,
        camera_count: usize,
        culling: Option<Culling>,
    ) -> Result<Self, EnvError> {
        let mut scene = LoadedScene {
            model: compiled.into_raw(),
            data: std::ptr::null_mut(),
            // SAFETY: these are plain C structs for which all-zero is a valid state;
            // each is initialised by its mj*_default* function in `make_render_state`.
            scene: Box::new(unsafe { std::mem::zeroed() }),
            context: Box::new(unsafe { std::mem::zeroed() }),
            option: Box::new(unsafe { std::mem::zeroed() }),
            perturb: Box::new(unsafe { std::mem::zeroed() }),
            camera: Box::new(unsafe { std::mem::zeroed() }),
            agent_mocap: 0,
            object_mocap: 0,
            culling,
        };
        scene.check_counts(xml_path, camera_count)?;
        scene.agent_mocap = scene.mocap_id("agent", xml_path)?;
        scene.object_mocap = scene.mocap_id("object", xml_path)?;
        scene.make_data()?;
        scene.make_render_state()?;
        scene.camera.type_ = sys::mjtCamera::mjCAMERA_FIXED as c_int;
        Ok(scene)
    }

    /// The compiled model.
    fn model(&self) -> &sys::mjModel {
        // SAFETY: model is non-null and owned by `self`, which frees it only on drop.
        unsafe { &*self.model }
    }

    /// Checks that the model has `camera_count` cameras and two mocap bodies (the
    /// agent's and the object's).
    fn check_counts(&self, xml_path: &Path, camera_count: usize) -> Result<(), EnvError> {
        let m = self.model();
        if m.ncam as usize != camera_count || m.nmocap != 2 {
            return Err(EnvError::Scene {
                path: xml_path.to_owned(),
                message: format!(
                    "expected {camera_count} cameras and 2 mocap bodies, found {} and {}",
                    m.ncam, m.nmocap
                ),
            });
        }
        Ok(())
    }

    /// The mocap index of body `name`; an error naming it when the model has no such
    /// body or it is not a mocap body.
    fn mocap_id(&self, name: &str, xml_path: &Path) -> Result<usize, EnvError> {
        let m = self.model();
        let c = CString::new(name).expect("static name");
        // SAFETY: model is valid; mj_name2id only reads names.
        let id = unsafe { sys::mj_name2id(m, sys::mjtObj::mjOBJ_BODY as c_int, c.as_ptr()) };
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
    }

    /// Creates the model's `mjData`.
    fn make_data(&mut self) -> Result<(), EnvError> {
        guarded("mj_makeData", |err, size| {
            // SAFETY: model is valid; the guard turns MuJoCo errors into a return code.
            let ok = unsafe { tbs_make_data(self.model, &mut self.data, err, size) };
            ok != 0 && !self.data.is_null()
        })
    }

    /// Sets the option, perturbation, camera, scene and render context to MuJoCo's
    /// defaults, then makes the scene and the render context and selects the offscreen
    /// framebuffer. A GL context must be current on this thread.
    fn make_render_state(&mut self) -> Result<(), EnvError> {
        // SAFETY: the structs are boxed (stable addresses) and the default functions
        // initialise them before any other use.
        unsafe {
            sys::mjv_defaultOption(&mut *self.option);
            sys::mjv_defaultPerturb(&mut *self.perturb);
            sys::mjv_defaultCamera(&mut *self.camera);
            sys::mjv_defaultScene(&mut *self.scene);
            sys::mjr_defaultContext(&mut *self.context);
        }
        let maxgeom = 100.max(self.model().ngeom + 16);
        guarded("mjv_makeScene", |err, size| {
            // SAFETY: model is valid; the scene is boxed and was initialised above.
            let ok = unsafe { tbs_make_scene(self.model, &mut *self.scene, maxgeom, err, size) };
            ok != 0
        })?;
        guarded("mjr_makeContext", |err, size| {
            let fontscale = sys::mjtFontScale::mjFONTSCALE_100 as c_int;
            // SAFETY: model is valid; the context is boxed and was initialised above; a
            // GL context is current (caller).
            let ok =
                unsafe { tbs_make_context(self.model, &mut *self.context, fontscale, err, size) };
            ok != 0
        })?;
        self.select_offscreen();
        if self.context.currentBuffer != sys::mjtFramebuffer::mjFB_OFFSCREEN as c_int {
            return Err(EnvError::MuJoCo(
                "the offscreen framebuffer could not be selected".into(),
            ));
        }
        Ok(())
    }

    /// Binds this scene's offscreen framebuffer. Its GL context must be current.
    fn select_offscreen(&mut self) {
        // SAFETY: the render context belongs to this scene and was made in the GL
        // context the caller made current; mjr_setBuffer only binds its offscreen
        // framebuffer.
        unsafe {
            sys::mjr_setBuffer(
                sys::mjtFramebuffer::mjFB_OFFSCREEN as c_int,
                &mut *self.context,
            );
        }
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
        guarded("mj_kinematics", |err, size| {
            // SAFETY: model and data are valid and belong together.
            let ok = unsafe { tbs_kinematics(self.model, self.data, err, size) };
            ok != 0
        })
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

    /// Renders camera `index`, the one of `sensor`, into `rgb` (3 bytes per pixel) and
    /// `depth` (raw [0, 1] depth buffer), bottom row first. `update_scene` must be true
    /// for the first camera of a step. With the sensor's `max_depth_m`, a chunked scene
    /// leaves out the chunks lying wholly farther than that (plus
    /// [`MAX_DEPTH_MARGIN_M`]) along the view axis.
    pub(crate) fn render(
        &mut self,
        index: usize,
        sensor: &SensorSpec,
        update_scene: bool,
        rgb: &mut [u8],
        depth: &mut [f32],
    ) -> Result<(), EnvError> {
        let (width, height) = (sensor.width, sensor.height);
        assert!(rgb.len() >= 3 * width * height && depth.len() >= width * height);
        self.camera.fixedcamid = index as c_int;
        if update_scene {
            // The bound framebuffer is GL state shared by every scene in this context:
            // after another scene was loaded or rendered, this scene's first render would
            // draw into that scene's buffer and read back stale pixels from its own.
            self.select_offscreen();
        }
        let mut update_scene = update_scene;
        if self.culling.is_some() {
            if update_scene {
                self.update_and_save_geoms()?;
                update_scene = false;
            }
            self.cull_for_camera(index, width as f64 / height as f64, sensor.max_depth_m);
        }
        let v = self.view_handles();
        let con: *const sys::mjrContext = &*self.context;
        let (w, h, update) = (width as c_int, height as c_int, c_int::from(update_scene));
        let (rgb, depth) = (rgb.as_mut_ptr(), depth.as_mut_ptr());
        guarded("render", |err, size| {
            // SAFETY: all handles are valid and belong to this scene, the buffers are
            // large enough for the viewport (asserted), the viewport fits the offscreen
            // buffer (sized from the same sensor list), and the caller made the GL
            // context current.
            let ok = unsafe {
                tbs_render_camera(
                    v.m, v.d, v.opt, v.pert, v.cam, v.scn, con, update, w, h, rgb, depth, err, size,
                )
            };
            ok != 0
        })
    }

    /// The handles a scene update reads and writes, for the guard's entry points.
    fn view_handles(&mut self) -> ViewHandles {
        ViewHandles {
            m: self.model,
            d: self.data,
            opt: &*self.option,
            pert: &*self.perturb,
            cam: &mut *self.camera,
            scn: &mut *self.scene,
        }
    }

    /// For a chunked scene at a step's first render: runs `mjv_updateScene` and saves the
    /// geoms it made, before culling; [`Self::cull_for_camera`] then puts back each
    /// camera's share of them.
    fn update_and_save_geoms(&mut self) -> Result<(), EnvError> {
        let v = self.view_handles();
        guarded("mjv_updateScene", |err, size| {
            // SAFETY: all handles are valid and belong to this scene (option, perturbation,
            // camera and scene boxed and initialised at load), and the caller made the GL
            // context current.
            let ok = unsafe { tbs_update_scene(v.m, v.d, v.opt, v.pert, v.cam, v.scn, err, size) };
            ok != 0
        })?;
        let scn = &*self.scene;
        let culling = self.culling.as_mut().expect("a chunked scene");
        culling.saved.clear();
        // SAFETY: mjv_updateScene filled geoms[0..ngeom] (ngeom <= maxgeom).
        culling.saved.extend_from_slice(unsafe {
            std::slice::from_raw_parts(scn.geoms, scn.ngeom.max(0) as usize)
        });
        Ok(())
    }
}

/// One chunk pose `(p, m)` (the object's) as [`LoadedScene::cull_for_camera`] uses it:
/// the frustum in its frame and the camera position in it.
#[derive(Debug, Clone, Copy)]
struct MeshView {
    /// The pose as the geom holds it.
    pos: [f32; 3],
    mat: [f32; 9],
    p: [f64; 3],
    m: [f64; 9],
    frustum: MeshFrustum,
    /// The camera in the mesh frame: `m^T (camera - p)`.
    camera: [f64; 3],
}

impl MeshView {
    fn new(frustum: &Frustum, pos: &[f32; 3], mat: &[f32; 9]) -> Self {
        let p = pos.map(f64::from);
        let m = mat.map(f64::from);
        let e = [0, 1, 2].map(|a| frustum.position[a] - p[a]);
        let camera = [0, 1, 2].map(|a| m[a] * e[0] + m[3 + a] * e[1] + m[6 + a] * e[2]);
        Self {
            pos: *pos,
            mat: *mat,
            p,
            m,
            frustum: frustum.in_mesh_frame(&p, &m),
            camera,
        }
    }
}

impl LoadedScene {
    /// Puts into the scene the saved geoms that camera `index` (with this aspect ratio)
    /// may see: first every geom that is not a chunk, in MuJoCo's order, then the chunks
    /// whose bounding box meets the camera's frustum, nearest first (the depth test
    /// then rejects hidden fragments before they are shaded; see [`crate::chunks`] on
    /// the rare exact depth ties, the only pixels the order can change).
    fn cull_for_camera(&mut self, index: usize, aspect: f64, max_depth_m: Option<f64>) {
        let (position, rotation) = self.camera_pose(index);
        // SAFETY: model is valid and index < ncam (checked at load); cam_fovy holds one
        // double per camera.
        let fovy_deg = unsafe { *(*self.model).cam_fovy.add(index) };
        let tan_half_y = (fovy_deg.to_radians() / 2.0).tan();
        let frustum = Frustum {
            position,
            rotation,
            tan_half_x: tan_half_y * aspect,
            tan_half_y,
            far: max_depth_m.map_or(f64::INFINITY, |d| d + MAX_DEPTH_MARGIN_M),
        };
        let culling = self.culling.as_mut().expect("a chunked scene");
        let geom_type = sys::mjtObj::mjOBJ_GEOM as c_int;
        let mut others = Vec::new();
        let mut mesh_view: Option<MeshView> = None;
        culling.order.clear();
        for (k, g) in culling.saved.iter().enumerate() {
            let chunk = usize::try_from(g.objid)
                .ok()
                .filter(|&i| g.objtype == geom_type && i < culling.halves.len());
            let Some(i) = chunk else {
                others.push(k);
                continue;
            };
            // Every chunk has the object's pose, so the frustum is taken into the mesh
            // frame once per pose, not each chunk's corners into the world.
            let view = match mesh_view {
                Some(view) if view.pos == g.pos && view.mat == g.mat => view,
                _ => *mesh_view.insert(MeshView::new(&frustum, &g.pos, &g.mat)),
            };
            if !view
                .frustum
                .may_see_box(&culling.centres[i], &culling.halves[i])
            {
                continue;
            }
            let (p, m) = (view.p, view.m);
            let c = &culling.centres[i];
            let centre = [0, 1, 2]
                .map(|a| p[a] + m[3 * a] * c[0] + m[3 * a + 1] * c[1] + m[3 * a + 2] * c[2]);
            let d = [0, 1, 2].map(|a| centre[a] - position[a]);
            let distance_sq = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let camera = view.camera;
            let margin = facing_margin(
                distance_sq.sqrt() + culling.radii[i],
                frustum.tan_half_x,
                frustum.tan_half_y,
            );
            if faces_away(&culling.planes[i], &camera, margin) {
                culling.stats.facing_away += 1;
                continue;
            }
            culling.order.push((distance_sq, k));
        }
        // Ties by geom order, so the order is total.
        culling
            .order
            .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let scn = &mut *self.scene;
        let kept = others
            .into_iter()
            .chain(culling.order.iter().map(|&(_, k)| k));
        let mut n = 0usize;
        for k in kept {
            // SAFETY: n < saved.len() = the ngeom that mjv_updateScene wrote, which is
            // at most maxgeom, the capacity of geoms.
            unsafe { *scn.geoms.add(n) = culling.saved[k] };
            n += 1;
        }
        scn.ngeom = n as c_int;
        culling.stats.drawn += culling.order.len() as u64;
        culling.stats.offered += culling.halves.len() as u64;
    }

    /// For a chunked scene, the chunks drawn, offered and left out as facing away,
    /// summed over every camera rendered so far.
    pub(crate) fn culling_stats(&self) -> Option<CullingStats> {
        self.culling.as_ref().map(|c| c.stats)
    }

    /// `(znear, zfar)` in metres: `vis.map.{znear,zfar} * stat.extent`.
    pub(crate) fn clip_planes_m(&self) -> (f64, f64) {
        let m = self.model();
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
