//! Chunked meshes and frustum culling. Rendering cost scales with the triangles drawn
//! (MUJOCO.md section 8: about 1 ms per 64x64 camera for a 16k-triangle scan).
//!
//! A patch camera sees a few centimetres of an object, yet every triangle of the mesh
//! goes through llvmpipe's vertex stage. So the object mesh is split into chunks (its
//! triangles binned by centroid on a grid of `cell` metres), each chunk a mesh geom of
//! its own, and before each camera renders, the chunks whose bounding box lies
//! outside the camera's view frustum are left out of the scene; for a sensor with a
//! `max_depth_m` (`crate::SensorSpec`), also those lying wholly beyond that depth, and
//! the chunks whose every triangle faces away from the camera. The frustum test runs in
//! the mesh frame ([`MeshFrustum`]): the frustum's planes are taken into it once per
//! camera, and each chunk's box is tested there, without moving its corners into the
//! world (with 1 cm chunks a scan has hundreds of them, and the world-frame test was a
//! fifth of a training episode).
//!
//! Exactness: the chunk geoms carry the very vertex, normal and texture data MuJoCo
//! compiled for the whole mesh (copied into the chunk model after compilation), and
//! kinematics places them with the whole mesh's pose by the same arithmetic, so every
//! triangle is rasterised from the same numbers as before. A chunk culled by the side
//! or camera planes has no point inside the frustum, so it would have produced no
//! fragment; one culled by `max_depth_m` could only have drawn pixels deeper than that
//! (it may have been visible there). One culled as facing away holds only triangles
//! that MuJoCo's renderer would have discarded before rasterising them (it culls back
//! faces: `mjRND_CULL_FACE`, on in every scene `mjv_makeScene` makes), by a margin that
//! covers the single-precision arithmetic of the GL pipeline ([`FacePlane`]). What can
//! change otherwise is the
//! order in which triangles are drawn, which decides a pixel only where two overlapping
//! triangles (a scan's self-intersections) reach exactly the same depth value: in the
//! tests, one pixel in tens of thousands of images (`tests/chunked_rendering.rs`
//! compares thousands of images pixel for pixel, all equal; the `quick` benchmark and a
//! 10-object surface-agent training plus evaluation reproduce bit for bit).

use std::collections::BTreeMap;
use std::path::Path;

use crate::EnvError;

/// Meshes with fewer triangles are not split: a 64x64 camera draws a few thousand
/// triangles in well under the fixed cost of a render (MUJOCO.md section 8: a box renders
/// in 0.07 ms, 16k triangles in about 1 ms), so culling cannot save much on them.
pub(crate) const MIN_TRIANGLES: usize = 2048;

/// A compiled mesh as MuJoCo holds it (its mesh frame), for one mesh id.
#[derive(Debug, Clone, Default)]
pub(crate) struct MeshData {
    pub vert: Vec<[f32; 3]>,
    pub normal: Vec<[f32; 3]>,
    /// Per vertex, when the mesh has texture coordinates.
    pub texcoord: Option<Vec<[f32; 2]>>,
    pub face: Vec<[i32; 3]>,
}

/// One chunk: its vertices (indices into the whole mesh, in first-use order), its faces
/// in local indices, and its bounding box in the mesh frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Chunk {
    pub vertices: Vec<u32>,
    pub faces: Vec<[i32; 3]>,
    /// The centre of the bounding box (and of `corners`).
    pub centre: [f64; 3],
    /// The corners of the chunk's bounding box (mesh frame), widened by 1e-6 m.
    pub corners: [[f64; 3]; 8],
    /// Half the diagonal of that box: every vertex is within it of `centre`.
    pub radius: f64,
    /// The plane of each face (in `faces` order), for the back-face test; empty when a
    /// face has no plane (zero area), so that the chunk is never culled as facing away.
    pub planes: Vec<FacePlane>,
}

impl Chunk {
    /// The half extents of `corners` (the widened box, whose centre is `centre`).
    pub(crate) fn half_extents(&self) -> [f64; 3] {
        let (lo, hi) = (self.corners[0], self.corners[7]);
        [0, 1, 2].map(|a| 0.5 * (hi[a] - lo[a]))
    }
}

/// The plane of one triangle `(p, q, r)` in the mesh frame, oriented by its winding (the
/// side from which it is counter-clockwise, the side the renderer draws).
///
/// The renderer decides a triangle's facing from the sign of its area after projection,
/// in single precision. From a camera at `c`, the triangle faces away when
/// `s = normal . (c - p) < 0`; its projected area is about `f^2 |n| s / (2 z^3)` (focal
/// length `f` in normalised device units, depth `z`, `|n|` twice its area), and a
/// rounding error `e` of each projected vertex changes it by at most about
/// `e f (|pq| + |qr| + |rp|) / z`. So the sign is certain when
/// `-s > 2 e z^2 shape / f` with `shape = (|pq| + |qr| + |rp|) / |n|`: the test of
/// [`faces_away`] with `e` = [`PROJECTION_ERROR`], far above single-precision rounding,
/// plus [`FACING_SLACK`] for the camera position's own rounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FacePlane {
    /// The unit normal `n / |n|`, `n = (q - p) x (r - p)`.
    pub normal: [f64; 3],
    /// `normal . p`.
    pub offset: f64,
    /// `(|pq| + |qr| + |rp|) / |n|`: large for slivers, whose facing rounding can flip.
    pub shape: f64,
}

/// Chunk counts of a chunked scene over its renders.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CullingStats {
    /// Chunks drawn.
    pub drawn: u64,
    /// Chunks offered (every chunk, at every render).
    pub offered: u64,
    /// Chunks in the view frustum left out because all their triangles face away.
    pub facing_away: u64,
}

/// Bound on the rounding error of a projected vertex in normalised device units (the
/// renderer's single precision gives about 1e-7 of the coordinates; this is 1000 times
/// that).
pub(crate) const PROJECTION_ERROR: f64 = 1e-4;

/// Distance (m) by which the camera must be behind each face's plane besides the
/// projection margin: the single-precision camera and object poses are about 1e-7 m
/// off at the scene's coordinates (the frustum test's slack too).
pub(crate) const FACING_SLACK: f64 = 1e-5;

/// `a - b`.
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The Euclidean length of `v`.
fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// `(q - p) x (r - p)`: the normal of triangle `p, q, r` by its winding, as long as
/// twice its area.
fn doubled_area_normal(p: [f64; 3], q: [f64; 3], r: [f64; 3]) -> [f64; 3] {
    let (u, v) = (sub(q, p), sub(r, p));
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

impl FacePlane {
    /// The plane of triangle `p, q, r`, or `None` when it has no area.
    fn new(p: [f64; 3], q: [f64; 3], r: [f64; 3]) -> Option<Self> {
        let (u, v) = (sub(q, p), sub(r, p));
        let n = doubled_area_normal(p, q, r);
        let length = norm(n);
        if !(length > 0.0 && length.is_finite()) {
            return None;
        }
        let normal = n.map(|x| x / length);
        Some(Self {
            normal,
            offset: normal[0] * p[0] + normal[1] * p[1] + normal[2] * p[2],
            shape: (norm(u) + norm(v) + norm(sub(r, q))) / length,
        })
    }
}

/// The projection margin of [`faces_away`] for a chunk whose points are all within
/// `distance` (m) of the camera, for a camera with these half-angle tangents:
/// `2 e z^2 / f` at the largest depth `z <= distance` and the smallest focal length
/// `f = 1 / max(tan_half_x, tan_half_y)`.
pub(crate) fn facing_margin(distance: f64, tan_half_x: f64, tan_half_y: f64) -> f64 {
    2.0 * PROJECTION_ERROR * distance * distance * tan_half_x.max(tan_half_y)
}

/// True when every one of `planes` faces away from a camera at `camera` (mesh frame) by
/// more than the rounding margins ([`FacePlane`], [`facing_margin`] and
/// [`FACING_SLACK`]). False for an empty list (a chunk with a face of no area).
pub(crate) fn faces_away(planes: &[FacePlane], camera: &[f64; 3], margin: f64) -> bool {
    !planes.is_empty()
        && planes.iter().all(|p| {
            let s = p.normal[0] * camera[0] + p.normal[1] * camera[1] + p.normal[2] * camera[2]
                - p.offset;
            s < -(margin * p.shape + FACING_SLACK)
        })
}

/// Splits `mesh` into chunks of triangles whose centroids share a grid cell of edge
/// `cell` (m), in cell order (deterministic). Every face is in exactly one chunk.
pub(crate) fn partition(mesh: &MeshData, cell: f64) -> Vec<Chunk> {
    let point = |i: i32| mesh.vert[i as usize].map(f64::from);
    let mut lo = [f64::INFINITY; 3];
    for v in &mesh.vert {
        for a in 0..3 {
            lo[a] = lo[a].min(f64::from(v[a]));
        }
    }
    let mut cells: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
    for (f, face) in mesh.face.iter().enumerate() {
        let [p, q, r] = face.map(point);
        let key = [0, 1, 2].map(|a| (((p[a] + q[a] + r[a]) / 3.0 - lo[a]) / cell).floor() as i64);
        cells.entry(key).or_default().push(f);
    }
    // Every chunk file also holds the tetrahedron, so even a one-triangle cell meets
    // MuJoCo's minimum of 4 vertices and a positive volume.
    let groups: Vec<Vec<usize>> = cells.into_values().collect();
    groups
        .into_iter()
        .map(|faces| {
            let mut local: BTreeMap<i32, i32> = BTreeMap::new();
            let mut vertices = Vec::new();
            let faces: Vec<[i32; 3]> = faces
                .iter()
                .map(|&f| {
                    mesh.face[f].map(|v| {
                        *local.entry(v).or_insert_with(|| {
                            vertices.push(v as u32);
                            (vertices.len() - 1) as i32
                        })
                    })
                })
                .collect();
            let points = vertices.iter().map(|&v| point(v as i32));
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for p in points {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] - 1e-6);
                    hi[a] = hi[a].max(p[a] + 1e-6);
                }
            }
            let corners = std::array::from_fn(|i| {
                [0, 1, 2].map(|a| if i >> a & 1 == 0 { lo[a] } else { hi[a] })
            });
            let half = [0, 1, 2].map(|a| 0.5 * (hi[a] - lo[a]));
            let planes: Option<Vec<FacePlane>> = faces
                .iter()
                .map(|f| {
                    let [p, q, r] = f.map(|v| point(vertices[v as usize] as i32));
                    FacePlane::new(p, q, r)
                })
                .collect();
            Chunk {
                vertices,
                faces,
                centre: [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a])),
                corners,
                radius: (half[0] * half[0] + half[1] * half[1] + half[2] * half[2]).sqrt(),
                planes: planes.unwrap_or_default(),
            }
        })
        .collect()
}

/// The surface area (m^2) of `mesh`: the sum of its triangles' areas.
pub(crate) fn surface_area(mesh: &MeshData) -> f64 {
    let point = |i: i32| mesh.vert[i as usize].map(f64::from);
    (mesh.face.iter())
        .filter(|f| f.iter().all(|&i| i >= 0 && (i as usize) < mesh.vert.len()))
        .map(|f| {
            let [p, q, r] = f.map(point);
            0.5 * norm(doubled_area_normal(p, q, r))
        })
        .sum()
}

/// The closed tetrahedron appended to each chunk file, so that MuJoCo's compiler finds
/// a positive volume (a chunk is an open piece of surface): vertices, then outward
/// faces in local indices after the chunk's own vertices. The environment turns its
/// faces into degenerate ones after compilation, so it is never rasterised.
pub(crate) const TETRA_VERTICES: [[f32; 3]; 4] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
];
const TETRA_FACES: [[i32; 3]; 4] = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];

/// Writes `chunk` as a MuJoCo binary mesh (`.msh`: vertex, normal, texcoord and face
/// counts, then the arrays), followed by [`TETRA_VERTICES`]. Only the counts and the
/// chunk's faces matter: the environment overwrites the compiled vertex data with the
/// whole mesh's.
pub(crate) fn write_msh(path: &Path, mesh: &MeshData, chunk: &Chunk) -> Result<(), EnvError> {
    let own = chunk.vertices.len() as i32;
    let n = own + TETRA_VERTICES.len() as i32;
    let textured = mesh.texcoord.is_some();
    let faces = chunk.faces.len() + TETRA_FACES.len();
    let mut bytes = Vec::new();
    for count in [n, n, if textured { n } else { 0 }, faces as i32] {
        bytes.extend_from_slice(&count.to_le_bytes());
    }
    let mut floats = |v: &[f32]| {
        for x in v {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    };
    for &v in &chunk.vertices {
        floats(&mesh.vert[v as usize]);
    }
    for v in &TETRA_VERTICES {
        floats(v);
    }
    for &v in &chunk.vertices {
        floats(&mesh.normal[v as usize]);
    }
    for _ in &TETRA_VERTICES {
        floats(&[0.0, 0.0, 1.0]);
    }
    if let Some(tex) = &mesh.texcoord {
        for &v in &chunk.vertices {
            floats(&tex[v as usize]);
        }
        for _ in &TETRA_VERTICES {
            floats(&[0.0, 0.0]);
        }
    }
    let tetra = TETRA_FACES.map(|f| f.map(|i| i + own));
    for f in chunk.faces.iter().chain(&tetra) {
        for i in f {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
    }
    crate::write_atomic(path, &bytes)
}

/// A camera's view frustum in the world: position, row-major rotation (columns are the
/// camera's x, y, z axes; it looks along -z) and the tangents of its half angles.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Frustum {
    pub position: [f64; 3],
    pub rotation: [f64; 9],
    pub tan_half_x: f64,
    pub tan_half_y: f64,
    /// Depth (along the view axis) beyond which nothing needs drawing: the sensor's
    /// [`crate::SensorSpec::max_depth_m`] plus a margin, or infinity.
    pub far: f64,
}

impl Frustum {
    /// False only when all the corners of a box lie outside one of the frustum's four
    /// side planes, behind the camera plane or beyond `far` (so no point of the box is
    /// inside). Conservative: each plane is moved out by 1e-5 m for the float poses.
    /// The definition [`MeshFrustum::may_see_box`] computes in the mesh frame (its
    /// tests check the two against each other).
    #[cfg(test)]
    pub(crate) fn may_see_box(&self, corners: &[[f64; 3]; 8]) -> bool {
        let r = &self.rotation;
        let (tx, ty) = (self.tan_half_x, self.tan_half_y);
        let (nx, ny) = ((1.0 + tx * tx).sqrt(), (1.0 + ty * ty).sqrt());
        // Bits set for the planes each corner is outside of; a plane all corners are
        // outside of separates the box from the frustum.
        let mut all_outside = 0b111111u8;
        for c in corners {
            let d = [0, 1, 2].map(|a| c[a] - self.position[a]);
            let x = r[0] * d[0] + r[3] * d[1] + r[6] * d[2];
            let y = r[1] * d[0] + r[4] * d[1] + r[7] * d[2];
            let depth = -(r[2] * d[0] + r[5] * d[1] + r[8] * d[2]);
            let outside = u8::from(depth < -FRUSTUM_SLACK)
                | u8::from(x - tx * depth > FRUSTUM_SLACK * nx) << 1
                | u8::from(-x - tx * depth > FRUSTUM_SLACK * nx) << 2
                | u8::from(y - ty * depth > FRUSTUM_SLACK * ny) << 3
                | u8::from(-y - ty * depth > FRUSTUM_SLACK * ny) << 4
                | u8::from(depth > self.far + FRUSTUM_SLACK) << 5;
            all_outside &= outside;
            if all_outside == 0 {
                return true;
            }
        }
        false
    }
}

/// A [`Frustum`]'s culling planes in the frame of one mesh pose, for boxes given in
/// that frame: the same test as [`Frustum::may_see_box`] on the box's world corners
/// (`p + m c`, row-major `m`), without transforming them.
///
/// Each of the six tests of `may_see_box` is `w . (x - camera) - s > 0` for a world
/// point `x` ("outside"), `w` and `s` fixed by the frustum. With `x = p + m c` that is
/// `g . c + k > 0`, `g = m^T w`, `k = w . (p - camera) - s`, and every corner of a box
/// with centre `o` and half extents `h` is outside exactly when
/// `g . o - |g| . h + k > 0` (the smallest value over the box is at a corner). The
/// test asks `MESH_SLACK` more than that, so rounding of the two ways can only keep a
/// box `may_see_box` would leave out (which draws nothing), never the reverse.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MeshFrustum {
    planes: [([f64; 3], f64); 6],
}

/// How far (m) each plane of a [`Frustum`] is moved out, for the float poses.
const FRUSTUM_SLACK: f64 = 1e-5;

/// How far (m) past a plane a box must lie for [`MeshFrustum`] to leave it out, beyond
/// [`Frustum::may_see_box`]'s own slack: far above the rounding of either test.
const MESH_SLACK: f64 = 1e-9;

impl Frustum {
    /// The frustum's planes in the frame of the mesh pose `(p, m)`.
    pub(crate) fn in_mesh_frame(&self, p: &[f64; 3], m: &[f64; 9]) -> MeshFrustum {
        let r = &self.rotation;
        let (tx, ty) = (self.tan_half_x, self.tan_half_y);
        let (nx, ny) = ((1.0 + tx * tx).sqrt(), (1.0 + ty * ty).sqrt());
        // The camera's axes (columns of `r`) in the world.
        let axis = |j: usize| [r[j], r[3 + j], r[6 + j]];
        let (cx, cy, cz) = (axis(0), axis(1), axis(2));
        let plus = |a: [f64; 3], t: f64, b: [f64; 3]| [0, 1, 2].map(|i| a[i] + t * b[i]);
        let minus = |a: [f64; 3]| a.map(|v| -v);
        // `may_see_box`'s tests with depth = -(cz . d): behind, the four sides, far.
        let world: [([f64; 3], f64); 6] = [
            (cz, FRUSTUM_SLACK),
            (plus(cx, tx, cz), FRUSTUM_SLACK * nx),
            (plus(minus(cx), tx, cz), FRUSTUM_SLACK * nx),
            (plus(cy, ty, cz), FRUSTUM_SLACK * ny),
            (plus(minus(cy), ty, cz), FRUSTUM_SLACK * ny),
            (minus(cz), self.far + FRUSTUM_SLACK),
        ];
        let offset = [0, 1, 2].map(|a| p[a] - self.position[a]);
        let planes = world.map(|(w, s)| {
            let g = [0, 1, 2].map(|a| w[0] * m[a] + w[1] * m[3 + a] + w[2] * m[6 + a]);
            let k = w[0] * offset[0] + w[1] * offset[1] + w[2] * offset[2] - s;
            (g, k)
        });
        MeshFrustum { planes }
    }
}

impl MeshFrustum {
    /// False only when the box (mesh frame: centre `o`, half extents `h`) lies wholly
    /// outside one of the planes, by more than [`MESH_SLACK`].
    #[inline]
    pub(crate) fn may_see_box(&self, o: &[f64; 3], h: &[f64; 3]) -> bool {
        !self.planes.iter().any(|(g, k)| {
            let centre = g[0] * o[0] + g[1] * o[1] + g[2] * o[2];
            let reach = g[0].abs() * h[0] + g[1].abs() * h[1] + g[2].abs() * h[2];
            centre - reach + k > MESH_SLACK
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_mesh(n: usize) -> MeshData {
        // A flat n x n grid of squares (two triangles each) over [0, 0.1]^2 at z = 0.
        let mut mesh = MeshData::default();
        for i in 0..=n {
            for j in 0..=n {
                let s = 0.1 / n as f32;
                mesh.vert.push([i as f32 * s, j as f32 * s, 0.0]);
                mesh.normal.push([0.0, 0.0, 1.0]);
            }
        }
        let id = |i: usize, j: usize| (i * (n + 1) + j) as i32;
        for i in 0..n {
            for j in 0..n {
                mesh.face.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                mesh.face.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        mesh
    }

    #[test]
    fn every_face_is_in_one_chunk_and_inside_its_box() {
        let mesh = grid_mesh(40);
        let chunks = partition(&mesh, 0.02);
        assert_eq!(chunks.len(), 25);
        let mut seen = std::collections::BTreeSet::new();
        for c in &chunks {
            for f in &c.faces {
                let global = f.map(|v| c.vertices[v as usize] as i32);
                assert!(seen.insert(global), "face {global:?} twice");
                for v in global {
                    let p = mesh.vert[v as usize].map(f64::from);
                    for (a, x) in p.iter().enumerate() {
                        assert!(c.corners[0][a] <= *x && *x <= c.corners[7][a]);
                    }
                }
            }
        }
        assert_eq!(seen.len(), mesh.face.len());
    }

    #[test]
    fn a_chunk_faces_away_only_from_behind_its_faces_by_the_margin() {
        let mesh = grid_mesh(10);
        let chunks = partition(&mesh, 0.2);
        assert_eq!(chunks.len(), 1);
        let c = &chunks[0];
        assert_eq!(c.planes.len(), c.faces.len());
        // The grid's faces wind counter-clockwise seen from +z.
        for p in &c.planes {
            assert!((p.normal[2] - 1.0).abs() < 1e-12 && p.offset.abs() < 1e-12);
        }
        let margin = facing_margin(0.3, 0.1, 0.05);
        assert!((margin - 2.0 * PROJECTION_ERROR * 0.09 * 0.1).abs() < 1e-18);
        assert!(
            !faces_away(&c.planes, &[0.05, 0.05, 0.1], margin),
            "in front"
        );
        assert!(faces_away(&c.planes, &[0.05, 0.05, -0.1], margin), "behind");
        // Just behind the plane, within the margin: the renderer's rounding could
        // still see the faces, so the chunk is drawn.
        assert!(!faces_away(
            &c.planes,
            &[0.05, 0.05, -FACING_SLACK / 2.0],
            margin
        ));
        // A face seen edge-on from far behind its plane's extension is still behind.
        assert!(faces_away(&c.planes, &[5.0, 0.05, -0.01], margin));
    }

    #[test]
    fn slivers_need_a_wider_margin_and_flat_faces_stop_the_test() {
        let square = FacePlane::new([0.0; 3], [0.001, 0.0, 0.0], [0.0, 0.001, 0.0]).unwrap();
        let sliver = FacePlane::new([0.0; 3], [0.001, 0.0, 0.0], [0.0, 1e-9, 0.0]).unwrap();
        assert!((square.shape - (2.0 + 2f64.sqrt()) / 0.001).abs() < 1e-6);
        assert!(sliver.shape > 1e5 * square.shape);
        let camera = [0.0, 0.0, -0.001];
        let margin = facing_margin(0.05, 0.1, 0.1);
        assert!(faces_away(&[square], &camera, margin));
        assert!(
            !faces_away(&[sliver], &camera, margin),
            "a sliver's sign can flip"
        );
        // No area, no plane: a chunk with such a face is never left out.
        assert!(FacePlane::new([0.0; 3], [0.001, 0.0, 0.0], [0.002, 0.0, 0.0]).is_none());
        let mut mesh = grid_mesh(2);
        mesh.face.push([0, 0, 1]);
        let chunks = partition(&mesh, 1.0);
        assert!(chunks[0].planes.is_empty());
        assert!(!faces_away(&chunks[0].planes, &[0.05, 0.05, -0.1], margin));
    }

    #[test]
    fn the_frustum_keeps_what_it_sees_and_drops_what_is_behind_or_aside() {
        // Camera at the origin looking along -z (identity rotation), 10 degrees half.
        let t = 10f64.to_radians().tan();
        let f = Frustum {
            position: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            tan_half_x: t,
            tan_half_y: t,
            far: f64::INFINITY,
        };
        // A cube of edge 2h centred at c.
        let cube = |c: [f64; 3], h: f64| -> [[f64; 3]; 8] {
            std::array::from_fn(|i| [0, 1, 2].map(|a| c[a] + if i >> a & 1 == 0 { -h } else { h }))
        };
        assert!(f.may_see_box(&cube([0.0, 0.0, -1.0], 0.01)));
        assert!(!f.may_see_box(&cube([0.0, 0.0, 1.0], 0.01)), "behind");
        assert!(
            f.may_see_box(&cube([0.0, 0.0, 0.005], 0.01)),
            "around the eye"
        );
        // At depth 1 the edge is at x = t: a cube reaching over it is kept, one
        // clearly beside it is not, on every side.
        assert!(f.may_see_box(&cube([t + 0.005, 0.0, -1.0], 0.01)));
        assert!(!f.may_see_box(&cube([t + 0.05, 0.0, -1.0], 0.01)));
        assert!(!f.may_see_box(&cube([-(t + 0.05), 0.0, -1.0], 0.01)));
        assert!(!f.may_see_box(&cube([0.0, t + 0.05, -1.0], 0.01)));
        assert!(!f.may_see_box(&cube([0.0, -(t + 0.05), -1.0], 0.01)));
        // A large box spanning the frustum without a corner inside it is kept.
        assert!(f.may_see_box(&cube([0.0, 0.0, -1.0], 0.5)));
        // With a far depth: a box wholly beyond it is dropped, one reaching in is kept.
        let near = Frustum { far: 0.05, ..f };
        assert!(!near.may_see_box(&cube([0.0, 0.0, -0.07], 0.01)), "beyond");
        assert!(
            near.may_see_box(&cube([0.0, 0.0, -0.055], 0.01)),
            "reaching in"
        );
        assert!(near.may_see_box(&cube([0.0, 0.0, -0.03], 0.01)));
    }

    /// A rotation matrix (row-major) from a random unit quaternion.
    fn random_rotation(rng: &mut impl rand::Rng) -> [f64; 9] {
        let q: [f64; 4] = std::array::from_fn(|_| rng.gen_range(-1.0..1.0));
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let [w, x, y, z] = q.map(|v| v / n);
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ]
    }

    #[test]
    fn the_mesh_frame_test_leaves_out_only_boxes_the_world_test_leaves_out() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut kept, mut dropped, mut disagree) = (0, 0, 0);
        for _ in 0..4000 {
            // A camera near the object looking at it, as the agents' patches do, and a
            // pose held in single precision, as MuJoCo's geoms hold it.
            let t = rng.gen_range(1f64..30.0).to_radians().tan();
            let frustum = Frustum {
                position: std::array::from_fn(|_| rng.gen_range(-0.3..0.3)),
                rotation: random_rotation(&mut rng),
                tan_half_x: t * rng.gen_range(0.5..2.0),
                tan_half_y: t,
                far: if rng.gen_bool(0.5) {
                    0.05
                } else {
                    f64::INFINITY
                },
            };
            let p: [f64; 3] = std::array::from_fn(|_| f64::from(rng.gen_range(-0.1f32..0.1)));
            let m = random_rotation(&mut rng).map(|v| f64::from(v as f32));
            let mesh = frustum.in_mesh_frame(&p, &m);
            for _ in 0..20 {
                // Centred around the view axis, at depths up to twice the far one.
                let r = &frustum.rotation;
                let depth = rng.gen_range(-0.02..0.1);
                let (sx, sy) = (rng.gen_range(-1.5..1.5), rng.gen_range(-1.5..1.5));
                let q: [f64; 3] = std::array::from_fn(|a| {
                    frustum.position[a] - depth * r[3 * a + 2]
                        + depth.abs() * t * (sx * r[3 * a] + sy * r[3 * a + 1])
                });
                let e = [0, 1, 2].map(|a| q[a] - p[a]);
                let o = [0, 1, 2].map(|a| m[a] * e[0] + m[3 + a] * e[1] + m[6 + a] * e[2]);
                let h: [f64; 3] = std::array::from_fn(|_| rng.gen_range(0.0..0.02));
                let corners: [[f64; 3]; 8] = std::array::from_fn(|i| {
                    let c = [0, 1, 2].map(|a| o[a] + if i >> a & 1 == 0 { -h[a] } else { h[a] });
                    [0, 1, 2]
                        .map(|a| p[a] + m[3 * a] * c[0] + m[3 * a + 1] * c[1] + m[3 * a + 2] * c[2])
                });
                let world = frustum.may_see_box(&corners);
                let in_mesh = mesh.may_see_box(&o, &h);
                assert!(in_mesh || !world, "left out a box the world test keeps");
                match (world, in_mesh) {
                    (true, _) => kept += 1,
                    (false, false) => dropped += 1,
                    (false, true) => disagree += 1,
                }
            }
        }
        // Both outcomes are common, and the extra slack keeps almost nothing more.
        assert!(
            kept > 5000 && dropped > 5000,
            "kept {kept}, dropped {dropped}"
        );
        assert!(
            disagree <= 5,
            "{disagree} boxes kept only in the mesh frame"
        );
    }
}
