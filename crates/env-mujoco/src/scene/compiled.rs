//! A compiled MuJoCo model before it gets its render state: loading the MJCF, and
//! reading the object mesh and geom pose back from the compiled model.

use std::ffi::{c_char, c_int, CString};
use std::path::Path;

use mujoco_sys as sys;

use super::guard::{error_text, ERR_SIZE};
use crate::chunks::{self, Chunk, MeshData};
use crate::EnvError;

/// A geom's pose in its body: position and quaternion (w, x, y, z), and how
/// kinematics places it: with `sameframe` set, MuJoCo copies its body's inertial frame
/// (`body_ipos`, `body_iquat`) instead of applying `pos` and `quat`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GeomPose {
    pub pos: [f64; 3],
    pub quat: [f64; 4],
    pub sameframe: u8,
    pub body_ipos: [f64; 3],
    pub body_iquat: [f64; 4],
}

/// A compiled model not yet given to a [`LoadedScene`]; deleted on drop.
pub(crate) struct Compiled(*mut sys::mjModel);

impl Drop for Compiled {
    fn drop(&mut self) {
        if !self.0.is_null() {
            // SAFETY: the model was created by mj_loadXML and is deleted once.
            unsafe { sys::mj_deleteModel(self.0) }
        }
    }
}

impl Compiled {
    /// Compiles `xml_path` (no GL needed).
    pub(crate) fn load(xml_path: &Path) -> Result<Self, EnvError> {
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
        Ok(Self(model))
    }

    pub(super) fn into_raw(mut self) -> *mut sys::mjModel {
        std::mem::replace(&mut self.0, std::ptr::null_mut())
    }

    pub(super) fn model(&self) -> &sys::mjModel {
        // SAFETY: non-null (checked at load) and owned by self.
        unsafe { &*self.0 }
    }

    /// Number of triangles of mesh 0 (0 without meshes).
    pub(crate) fn triangles(&self) -> usize {
        let m = self.model();
        if m.nmesh < 1 {
            return 0;
        }
        // SAFETY: mesh_facenum has nmesh >= 1 entries.
        unsafe { *m.mesh_facenum }.max(0) as usize
    }

    /// Mesh `id` as compiled (mesh frame), or `None` if there is no such mesh.
    pub(crate) fn mesh(&self, id: usize) -> Option<MeshData> {
        let m = self.model();
        if id >= m.nmesh.max(0) as usize {
            return None;
        }
        // SAFETY: id < nmesh; the per-mesh address and count arrays have nmesh entries
        // and index into mesh_vert/mesh_normal (3 floats per vertex), mesh_texcoord
        // (2 per vertex, address -1 when absent) and mesh_face (3 ints per face), as
        // laid out by the compiler.
        unsafe {
            let vadr = *m.mesh_vertadr.add(id) as usize;
            let vnum = *m.mesh_vertnum.add(id) as usize;
            let fadr = *m.mesh_faceadr.add(id) as usize;
            let fnum = *m.mesh_facenum.add(id) as usize;
            let tadr = *m.mesh_texcoordadr.add(id);
            let triples = |p: *const f32| {
                (0..vnum)
                    .map(|i| [0, 1, 2].map(|a| *p.add(3 * (vadr + i) + a)))
                    .collect::<Vec<_>>()
            };
            Some(MeshData {
                vert: triples(m.mesh_vert),
                normal: triples(m.mesh_normal),
                texcoord: (tadr >= 0).then(|| {
                    (0..vnum)
                        .map(|i| [0, 1].map(|a| *m.mesh_texcoord.add(2 * (tadr as usize + i) + a)))
                        .collect()
                }),
                face: (0..fnum)
                    .map(|f| [0, 1, 2].map(|a| *m.mesh_face.add(3 * (fadr + f) + a)))
                    .collect(),
            })
        }
    }

    /// The pose of geom `id` in its body (`None` if there is no such geom).
    pub(crate) fn geom_pose(&self, id: usize) -> Option<GeomPose> {
        let m = self.model();
        if id >= m.ngeom.max(0) as usize {
            return None;
        }
        // SAFETY: id < ngeom; geom_pos and geom_quat hold 3 and 4 doubles per geom,
        // geom_sameframe one byte and geom_bodyid one int (a body id < nbody, whose
        // body_ipos and body_iquat hold 3 and 4 doubles).
        unsafe {
            let body = *m.geom_bodyid.add(id) as usize;
            Some(GeomPose {
                pos: [0, 1, 2].map(|a| *m.geom_pos.add(3 * id + a)),
                quat: [0, 1, 2, 3].map(|a| *m.geom_quat.add(4 * id + a)),
                sameframe: *m.geom_sameframe.add(id),
                body_ipos: [0, 1, 2].map(|a| *m.body_ipos.add(3 * body + a)),
                body_iquat: [0, 1, 2, 3].map(|a| *m.body_iquat.add(4 * body + a)),
            })
        }
    }

    /// Gives mesh and geom `i` of this (chunked) model the data of chunk `i` of
    /// `whole` and the whole mesh's geom pose. Fails, naming what differs, when the
    /// compiled chunk meshes do not have the chunks' vertex and face counts and faces.
    pub(super) fn give_chunks(
        &mut self,
        whole: &MeshData,
        pose: GeomPose,
        chunks: &[Chunk],
    ) -> Result<(), String> {
        self.check_chunk_counts(chunks)?;
        for (i, chunk) in chunks.iter().enumerate() {
            self.check_chunk_mesh(i, chunk, whole)?;
        }
        for (i, chunk) in chunks.iter().enumerate() {
            // SAFETY: there are chunks.len() meshes and geoms and mesh i matches chunk i
            // (both checked above).
            unsafe { self.write_chunk(i, chunk, whole, pose) };
        }
        self.write_chunk_body_frame(pose);
        Ok(())
    }

    /// Checks that there is at least one chunk and one mesh and one geom per chunk.
    fn check_chunk_counts(&self, chunks: &[Chunk]) -> Result<(), String> {
        let m = self.model();
        if chunks.is_empty() {
            return Err("no chunks".into());
        }
        if m.nmesh.max(0) as usize != chunks.len() || m.ngeom.max(0) as usize != chunks.len() {
            return Err(format!(
                "expected {} chunk meshes and geoms, found {} and {}",
                chunks.len(),
                m.nmesh,
                m.ngeom
            ));
        }
        Ok(())
    }

    /// Checks that compiled mesh `i` (which must exist) is `chunk` plus the
    /// tetrahedron of [`chunks::TETRA_VERTICES`]: its vertex and face counts, its own
    /// faces, and texture coordinates exactly when `whole` has them.
    fn check_chunk_mesh(&self, i: usize, chunk: &Chunk, whole: &MeshData) -> Result<(), String> {
        let extra = chunks::TETRA_VERTICES.len();
        let compiled = self.mesh(i).expect("i < nmesh");
        let own = chunk.faces.len();
        if compiled.vert.len() != chunk.vertices.len() + extra
            || compiled.face.len() != own + extra
            || compiled.face[..own] != chunk.faces[..]
            || compiled.texcoord.is_some() != whole.texcoord.is_some()
        {
            return Err(format!(
                "chunk {i}: MuJoCo compiled {} vertices and {} faces (expected {} and {}, \
                 the same faces, texture coordinates {})",
                compiled.vert.len(),
                compiled.face.len(),
                chunk.vertices.len() + extra,
                own + extra,
                if whole.texcoord.is_some() {
                    "present"
                } else {
                    "absent"
                }
            ));
        }
        Ok(())
    }

    /// Writes chunk `chunk`'s vertices, normals and texture coordinates from `whole`
    /// into mesh `i`, makes the mesh's tetrahedron degenerate, and gives geom `i` the
    /// whole mesh's geom pose.
    ///
    /// # Safety
    ///
    /// Mesh and geom `i` must exist, and mesh `i` must have passed
    /// [`Self::check_chunk_mesh`] for `chunk` and `whole`.
    unsafe fn write_chunk(&mut self, i: usize, chunk: &Chunk, whole: &MeshData, pose: GeomPose) {
        let extra = chunks::TETRA_VERTICES.len();
        // SAFETY: the model is valid and exclusively borrowed through &mut self; i <
        // nmesh = ngeom (caller); the mesh's vertex range has chunk.vertices.len() +
        // extra entries (caller) in mesh_vert, mesh_normal and, when present,
        // mesh_texcoord, and its face range own + extra faces of 3 ints;
        // geom_pos/geom_quat hold 3 and 4 doubles and geom_sameframe one byte per geom.
        unsafe {
            let m = &mut *self.0;
            let vadr = *m.mesh_vertadr.add(i) as usize;
            let tadr = *m.mesh_texcoordadr.add(i);
            let fadr = *m.mesh_faceadr.add(i) as usize;
            // The tetrahedron's faces become degenerate (all on the chunk's first
            // vertex, so they cover no pixel) and its vertices copies of that one.
            for f in chunk.faces.len()..chunk.faces.len() + extra {
                for a in 0..3 {
                    *m.mesh_face.add(3 * (fadr + f) + a) = 0;
                }
            }
            let first = chunk.vertices[0];
            let all = chunk
                .vertices
                .iter()
                .copied()
                .chain(std::iter::repeat_n(first, extra));
            for (j, v) in all.enumerate() {
                let v = v as usize;
                for a in 0..3 {
                    *m.mesh_vert.add(3 * (vadr + j) + a) = whole.vert[v][a];
                    *m.mesh_normal.add(3 * (vadr + j) + a) = whole.normal[v][a];
                }
                if let (Some(tex), true) = (&whole.texcoord, tadr >= 0) {
                    for (a, &t) in tex[v].iter().enumerate() {
                        *m.mesh_texcoord.add(2 * (tadr as usize + j) + a) = t;
                    }
                }
            }
            for a in 0..3 {
                *m.geom_pos.add(3 * i + a) = pose.pos[a];
            }
            for a in 0..4 {
                *m.geom_quat.add(4 * i + a) = pose.quat[a];
            }
            // Kinematics must place every chunk exactly as it placed the whole
            // mesh, with the same arithmetic: when the whole mesh's geom copied its
            // body's inertial frame, the chunks do too, from that frame's values
            // (written by `write_chunk_body_frame`; the chunks share the whole mesh's
            // body).
            *m.geom_sameframe.add(i) = pose.sameframe;
        }
    }

    /// Gives the chunks' body (the body of geom 0) the inertial frame of the whole
    /// mesh's body.
    fn write_chunk_body_frame(&mut self, pose: GeomPose) {
        let m = self.model();
        assert!(m.ngeom > 0, "a chunked model has chunk geoms");
        // SAFETY: the model is valid and exclusively borrowed through &mut self; there
        // is at least one geom (asserted), geom_bodyid holds a body id < nbody, and
        // body_ipos/body_iquat hold 3 and 4 doubles per body.
        unsafe {
            let m = &mut *self.0;
            let body = *m.geom_bodyid as usize;
            for a in 0..3 {
                *m.body_ipos.add(3 * body + a) = pose.body_ipos[a];
            }
            for a in 0..4 {
                *m.body_iquat.add(4 * body + a) = pose.body_iquat[a];
            }
        }
    }
}
