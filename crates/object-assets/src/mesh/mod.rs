//! Indexed triangle meshes: the in-memory form of every asset, OBJ writing and reading,
//! the checks the tests rely on (closed, outward, bounding box), and procedural shapes.
//!
//! A [`Mesh`] has one index per triangle corner: a vertex carries a position and, when
//! [`Mesh::uvs`] is not empty, a texture coordinate. Where two corners share a position
//! but not a UV (a texture seam) the mesh holds two vertices at bit-identical positions;
//! [`Mesh::is_closed`] treats those as one.

mod shapes;

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::{cache, AssetError};

pub use shapes::{
    cuboid, quad, revolve, rounded_box, sweep_circle, torus_arc, uv_sphere, SweepRing,
};

/// A triangle mesh in metres, triangles wound counter-clockwise seen from outside.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f64; 3]>,
    /// Texture coordinates, one per vertex, or empty for an untextured mesh.
    pub uvs: Vec<[f64; 2]>,
    /// Vertex indices of each triangle, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest coordinate on each axis.
    pub min: [f64; 3],
    /// Largest coordinate on each axis.
    pub max: [f64; 3],
}

impl Aabb {
    /// The box's centre.
    pub fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    /// Half the box's size on each axis.
    pub fn half_extents(&self) -> [f64; 3] {
        std::array::from_fn(|i| 0.5 * (self.max[i] - self.min[i]))
    }

    /// The box's size on each axis.
    pub fn size(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.max[i] - self.min[i])
    }
}

impl Mesh {
    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Whether the mesh carries texture coordinates.
    pub fn has_uvs(&self) -> bool {
        !self.uvs.is_empty()
    }

    /// The bounding box of all vertex positions, or `None` for a mesh without vertices.
    pub fn bbox(&self) -> Option<Aabb> {
        let first = *self.positions.first()?;
        let mut bbox = Aabb {
            min: first,
            max: first,
        };
        for p in &self.positions {
            for ((lo, hi), x) in bbox.min.iter_mut().zip(&mut bbox.max).zip(p) {
                *lo = lo.min(*x);
                *hi = hi.max(*x);
            }
        }
        Some(bbox)
    }

    /// The enclosed volume in cubic metres: positive when the triangles wind outward,
    /// meaningful only for a closed mesh. Overlapping closed parts add up. Triangles with
    /// an index past the vertices (see [`Mesh::validate`]) are skipped.
    pub fn signed_volume(&self) -> f64 {
        let corner = |i: u32| self.positions.get(i as usize).copied();
        let sum: f64 = self
            .triangles
            .iter()
            .filter_map(|&[a, b, c]| Some(dot(corner(a)?, cross(corner(b)?, corner(c)?))))
            .sum();
        sum / 6.0
    }

    /// Whether every edge is shared by exactly two triangles that traverse it in opposite
    /// directions, i.e. the surface is closed and consistently wound. Vertices at
    /// bit-identical positions count as one (UV seams do not open a mesh); a triangle with
    /// two corners at one position makes the mesh not closed.
    pub fn is_closed(&self) -> bool {
        if self.triangles.is_empty() {
            return false;
        }
        let welded = self.welded_ids();
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &self.triangles {
            let mut corners = [0u32; 3];
            for (corner, &i) in corners.iter_mut().zip(t) {
                match welded.get(i as usize) {
                    Some(&w) => *corner = w,
                    None => return false,
                }
            }
            let [a, b, c] = corners;
            if a == b || b == c || c == a {
                return false;
            }
            for edge in [(a, b), (b, c), (c, a)] {
                *directed.entry(edge).or_insert(0) += 1;
            }
        }
        directed
            .iter()
            .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    /// Moves every vertex by `offset`.
    pub fn translate(&mut self, offset: [f64; 3]) {
        for p in &mut self.positions {
            *p = std::array::from_fn(|i| p[i] + offset[i]);
        }
    }

    /// Applies `f` to every position. `f` must preserve orientation (a rotation, a
    /// translation, a positive scale) for the winding to stay outward.
    pub fn map_positions(&mut self, f: impl Fn([f64; 3]) -> [f64; 3]) {
        for p in &mut self.positions {
            *p = f(*p);
        }
    }

    /// Translates the mesh so that its bounding-box centre is the origin; returns the
    /// offset that was added.
    pub fn centre_on_bbox(&mut self) -> [f64; 3] {
        let Some(bbox) = self.bbox() else {
            return [0.0; 3];
        };
        let offset = bbox.centre().map(|c| -c);
        self.translate(offset);
        offset
    }

    /// Adds `other`'s vertices and triangles. The result keeps UVs only if both have them.
    pub fn append(&mut self, other: &Mesh) {
        let keep_uvs = (self.has_uvs() || self.positions.is_empty()) && other.has_uvs();
        let base = u32::try_from(self.positions.len()).unwrap_or(u32::MAX);
        self.positions.extend_from_slice(&other.positions);
        if keep_uvs {
            self.uvs.extend_from_slice(&other.uvs);
        } else {
            self.uvs.clear();
        }
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| t.map(|i| i.saturating_add(base))),
        );
    }

    /// Checks indices, UV count and finiteness; returns what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !self.uvs.is_empty() && self.uvs.len() != self.positions.len() {
            return Err(format!(
                "{} UVs for {} vertices (expected one per vertex or none)",
                self.uvs.len(),
                self.positions.len()
            ));
        }
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|x| x.is_finite()))
        {
            return Err(format!("vertex {i} has a non-finite coordinate"));
        }
        if let Some(i) = self
            .uvs
            .iter()
            .position(|p| !p.iter().all(|x| x.is_finite()))
        {
            return Err(format!("UV {i} has a non-finite coordinate"));
        }
        let n = self.positions.len();
        if let Some(t) = self
            .triangles
            .iter()
            .position(|t| t.iter().any(|&i| i as usize >= n))
        {
            return Err(format!("triangle {t} indexes past the {n} vertices"));
        }
        Ok(())
    }

    /// The mesh as OBJ text: one object, `v`, `vt` (if any) and `f` lines, coordinates in
    /// Rust's shortest round-trip decimal form, so reading it back gives the same numbers.
    pub fn to_obj_string(&self) -> String {
        let mut out = String::with_capacity(40 * (self.positions.len() + self.triangles.len()));
        let _ = writeln!(
            out,
            "# object-assets mesh: {} vertices, {} triangles",
            self.positions.len(),
            self.triangles.len()
        );
        out.push_str("o model\n");
        for [x, y, z] in &self.positions {
            let _ = writeln!(out, "v {x} {y} {z}");
        }
        for [u, v] in &self.uvs {
            let _ = writeln!(out, "vt {u} {v}");
        }
        let textured = self.has_uvs();
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| u64::from(i) + 1);
            let _ = if textured {
                writeln!(out, "f {a}/{a} {b}/{b} {c}/{c}")
            } else {
                writeln!(out, "f {a} {b} {c}")
            };
        }
        out
    }

    /// Writes the mesh as an OBJ file, atomically (temporary file, then rename).
    pub fn write_obj(&self, path: &Path) -> Result<(), AssetError> {
        self.validate().map_err(|message| AssetError::InvalidMesh {
            path: path.to_path_buf(),
            message,
        })?;
        cache::write_atomic(path, self.to_obj_string().as_bytes())
    }

    /// For each vertex, the index of the first vertex at the bit-identical position.
    fn welded_ids(&self) -> Vec<u32> {
        let mut first: HashMap<[u64; 3], u32> = HashMap::with_capacity(self.positions.len());
        (0..self.positions.len())
            .map(|i| {
                // Adding 0.0 turns -0.0 into 0.0, so both signs of zero weld.
                let key = self.positions[i].map(|x| (x + 0.0).to_bits());
                *first
                    .entry(key)
                    .or_insert_with(|| u32::try_from(i).unwrap_or(u32::MAX))
            })
            .collect()
    }
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> Mesh {
        Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            uvs: vec![],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn tetrahedron_is_closed_with_volume_one_sixth() {
        let m = tetrahedron();
        assert!(m.is_closed());
        assert!((m.signed_volume() - 1.0 / 6.0).abs() < 1e-15);
    }

    #[test]
    fn flipping_one_triangle_or_dropping_one_opens_the_mesh() {
        let mut flipped = tetrahedron();
        flipped.triangles[0] = [0, 1, 2];
        assert!(!flipped.is_closed(), "inconsistent winding");
        let mut open = tetrahedron();
        open.triangles.pop();
        assert!(!open.is_closed(), "a hole");
        let mut inverted = tetrahedron();
        for t in &mut inverted.triangles {
            t.swap(1, 2);
        }
        assert!(inverted.is_closed());
        assert!(
            inverted.signed_volume() < 0.0,
            "inward winding has negative volume"
        );
    }

    #[test]
    fn seam_duplicates_weld() {
        let mut m = tetrahedron();
        m.positions.push([0.0, 0.0, 1.0]);
        m.triangles[3] = [1, 2, 4];
        assert!(m.is_closed(), "vertex 4 sits at vertex 3's position");
    }

    #[test]
    fn obj_text_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.obj");
        let mut m = tetrahedron();
        m.translate([0.1, -1e-17, 1.0 / 3.0]);
        m.uvs = vec![[0.0, 0.5], [0.25, 1.0], [0.1, 0.2], [1.0, 1.0]];
        m.write_obj(&path).unwrap();
        assert_eq!(Mesh::read_obj(&path).unwrap(), m);
    }

    #[test]
    fn write_obj_rejects_bad_indices() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = tetrahedron();
        m.triangles.push([0, 1, 9]);
        let err = m.write_obj(&dir.path().join("m.obj")).unwrap_err();
        assert!(err.to_string().contains("triangle 4"), "{err}");
    }

    #[test]
    fn bbox_and_centring() {
        let mut m = tetrahedron();
        m.translate([1.0, 2.0, 3.0]);
        let offset = m.centre_on_bbox();
        assert_eq!(offset, [-1.5, -2.5, -3.5]);
        let bbox = m.bbox().unwrap();
        assert_eq!(bbox.centre(), [0.0; 3]);
        assert_eq!(bbox.half_extents(), [0.5; 3]);
        assert!(Mesh::default().bbox().is_none());
    }
}
