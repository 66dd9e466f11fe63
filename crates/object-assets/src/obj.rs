//! Wavefront OBJ reading, the subset YCB scans and our own files use: `v`, `vt`, `f`,
//! `mtllib`, `usemtl`; everything else (`vn`, `o`, `g`, `s`, lines, curves) is skipped.
//!
//! All faces of all groups go into one mesh, because MuJoCo reads only the first shape of
//! an OBJ (MUJOCO.md section 4). Polygons become triangle fans. Normals are dropped.
//!
//! Why our own reader and not the `tobj` crate, which parses the same subset (as read in
//! its source for issue 20): its `LoadError` is a bare tag ("position parse error") with
//! no line, token or file, where ours names the file, the 1-based line and what was
//! expected there (and the MTL and texture names carry their lines into later errors);
//! it reads positions and UVs as `f32`, where the normalisation here (centring, rotation)
//! runs in `f64` on the values as written; and a face token with a fourth `/` part and a
//! relative index reaches a `panic!` in its index parser, where every malformed input
//! must give an error (the byte-mutation property tests feed it 10,000 damaged files).

use std::collections::BTreeMap;
use std::fs;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

use crate::mesh::Mesh;
use crate::AssetError;

/// A name written in a file, and the 1-based line it is on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Named {
    pub name: String,
    pub line: usize,
}

/// An OBJ file as read.
#[derive(Debug, Clone)]
pub(crate) struct ParsedObj {
    /// All faces as one mesh, a vertex per distinct (position, UV) index pair, in index order.
    pub mesh: Mesh,
    /// `mtllib` statements in file order.
    pub mtllibs: Vec<Named>,
    /// `usemtl` names in order of first use.
    pub materials: Vec<Named>,
}

/// Reads and parses the OBJ file at `path`.
pub(crate) fn read(path: &Path) -> Result<ParsedObj, AssetError> {
    let bytes = fs::read(path).map_err(|e| match e.kind() {
        ErrorKind::NotFound => AssetError::MeshNotFound {
            path: path.to_path_buf(),
        },
        _ => AssetError::io("read", path, e),
    })?;
    parse(&String::from_utf8_lossy(&bytes), path)
}

impl Mesh {
    /// Reads an OBJ file: all groups and objects merged into one mesh, polygons split into
    /// fans, normals dropped, a vertex per distinct (position, UV) index pair, ordered by
    /// those indices (so a file written by [`Mesh::write_obj`] reads back unchanged).
    /// (Defined with the parser, so that the mesh module does not depend on it.)
    pub fn read_obj(path: &Path) -> Result<Mesh, AssetError> {
        read(path).map(|parsed| parsed.mesh)
    }
}

/// One face corner: a position index and maybe a UV index, both 0-based.
type Corner = (usize, Option<usize>);

struct Parser<'a> {
    path: &'a Path,
    positions: Vec<[f64; 3]>,
    uvs: Vec<[f64; 2]>,
    /// Each face's corners and the line it was on.
    faces: Vec<(Vec<Corner>, usize)>,
    /// Whether faces carry UVs, and the line of the first face that decided it.
    faces_have_uvs: Option<(bool, usize)>,
    mtllibs: Vec<Named>,
    materials: Vec<Named>,
}

/// Parses OBJ `text`; `path` only names the file in errors.
pub(crate) fn parse(text: &str, path: &Path) -> Result<ParsedObj, AssetError> {
    let mut parser = Parser {
        path,
        positions: Vec::new(),
        uvs: Vec::new(),
        faces: Vec::new(),
        faces_have_uvs: None,
        mtllibs: Vec::new(),
        materials: Vec::new(),
    };
    let mut pending = String::new();
    let mut pending_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        if pending.is_empty() {
            pending_line = line_no;
        }
        // A trailing backslash continues a statement on the next line.
        if let Some(head) = raw.strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
            continue;
        }
        pending.push_str(raw);
        parser.statement(&pending, pending_line)?;
        pending.clear();
    }
    if !pending.is_empty() {
        parser.statement(&pending, pending_line)?;
    }
    parser.finish()
}

impl Parser<'_> {
    fn error(&self, line: usize, message: String) -> AssetError {
        AssetError::ObjParse {
            path: self.path.to_path_buf(),
            line,
            message,
        }
    }

    fn statement(&mut self, text: &str, line: usize) -> Result<(), AssetError> {
        let text = text.split('#').next().unwrap_or("").trim();
        let (keyword, rest) = text.split_once(char::is_whitespace).unwrap_or((text, ""));
        let rest = rest.trim();
        match keyword {
            "v" => {
                let [x, y, z] =
                    self.numbers::<3>(rest, 3, line, "`v x y z` with three finite numbers")?;
                self.positions.push([x, y, z]);
            }
            "vt" => {
                let [u, v] = self.numbers::<2>(rest, 1, line, "`vt u [v]` with finite numbers")?;
                self.uvs.push([u, v]);
            }
            "f" => self.face(rest, line)?,
            "mtllib" | "usemtl" if rest.is_empty() => {
                return Err(self.error(line, format!("expected a name after `{keyword}`")));
            }
            "mtllib" => self.mtllibs.push(Named {
                name: rest.to_string(),
                line,
            }),
            "usemtl" if !self.materials.iter().any(|m| m.name == rest) => {
                self.materials.push(Named {
                    name: rest.to_string(),
                    line,
                });
            }
            _ => {}
        }
        Ok(())
    }

    /// Parses at least `required` and at most `N` leading numbers; missing ones are 0.
    /// Extra numbers (a `w`, vertex colours) are ignored.
    fn numbers<const N: usize>(
        &self,
        rest: &str,
        required: usize,
        line: usize,
        expected: &str,
    ) -> Result<[f64; N], AssetError> {
        let mut out = [0.0; N];
        let mut tokens = rest.split_whitespace();
        for (k, slot) in out.iter_mut().enumerate() {
            match tokens.next() {
                Some(token) => match token.parse::<f64>() {
                    Ok(x) if x.is_finite() => *slot = x,
                    _ => {
                        return Err(self.error(
                            line,
                            format!("expected {expected}, found '{token}' in '{rest}'"),
                        ))
                    }
                },
                None if k < required => {
                    return Err(self.error(line, format!("expected {expected}, found '{rest}'")))
                }
                None => break,
            }
        }
        Ok(out)
    }

    fn face(&mut self, rest: &str, line: usize) -> Result<(), AssetError> {
        let corners = rest
            .split_whitespace()
            .map(|token| self.corner(token, line))
            .collect::<Result<Vec<Corner>, AssetError>>()?;
        if corners.len() < 3 {
            return Err(self.error(
                line,
                format!("expected a face with at least 3 corners, found '{rest}'"),
            ));
        }
        let with_uvs = corners[0].1.is_some();
        if corners.iter().any(|c| c.1.is_some() != with_uvs) {
            return Err(self.error(
                line,
                format!("expected every corner of the face to have a texture coordinate, or none to, found '{rest}'"),
            ));
        }
        match self.faces_have_uvs {
            None => self.faces_have_uvs = Some((with_uvs, line)),
            Some((earlier, first_line)) if earlier != with_uvs => {
                let (this, that) = if with_uvs {
                    ("has", "have none")
                } else {
                    ("has no", "have")
                };
                return Err(self.error(
                    line,
                    format!("this face {this} texture coordinates but the faces from line {first_line} on {that}; expected all faces alike"),
                ));
            }
            Some(_) => {}
        }
        self.faces.push((corners, line));
        Ok(())
    }

    /// Parses `v`, `v/vt`, `v//vn` or `v/vt/vn`; resolves negative (relative) indices.
    fn corner(&self, token: &str, line: usize) -> Result<Corner, AssetError> {
        let mut parts = token.split('/');
        let v = parts.next().unwrap_or("");
        let vt = parts.next().filter(|s| !s.is_empty());
        let position = self.index(v, self.positions.len(), line, token, "vertex")?;
        let uv = vt
            .map(|vt| self.index(vt, self.uvs.len(), line, token, "texture coordinate"))
            .transpose()?;
        Ok((position, uv))
    }

    fn index(
        &self,
        text: &str,
        defined: usize,
        line: usize,
        token: &str,
        what: &str,
    ) -> Result<usize, AssetError> {
        let bad = |detail: String| self.error(line, format!("bad face corner '{token}': {detail}"));
        let i: i64 = text.parse().map_err(|_| {
            bad(format!(
                "expected a {what} index (a non-zero integer), found '{text}'"
            ))
        })?;
        match i {
            0 => Err(bad(format!("{what} indices start at 1 (or count back from -1)"))),
            i if i > 0 => usize::try_from(i - 1).map_err(|_| bad(format!("{what} index {i} is too large"))),
            i => usize::try_from(i.unsigned_abs())
                .ok()
                .and_then(|back| defined.checked_sub(back))
                .ok_or_else(|| bad(format!("relative {what} index {i} reaches before the first of the {defined} defined so far"))),
        }
    }

    fn finish(self) -> Result<ParsedObj, AssetError> {
        if self.faces.is_empty() {
            return Err(AssetError::EmptyMesh {
                path: self.path.to_path_buf(),
            });
        }
        // Vertices in (position, UV) index order: a file whose corners are `i/i` (as we
        // write them) reads back with its vertex order unchanged.
        let mut vertex_of: BTreeMap<Corner, u32> = BTreeMap::new();
        for (corners, line) in &self.faces {
            for &(p, uv) in corners {
                if p >= self.positions.len() {
                    return Err(self.error(
                        *line,
                        format!(
                            "vertex index {} is past the {} vertices in the file",
                            p + 1,
                            self.positions.len()
                        ),
                    ));
                }
                if let Some(t) = uv.filter(|&t| t >= self.uvs.len()) {
                    return Err(self.error(
                        *line,
                        format!(
                            "texture coordinate index {} is past the {} in the file",
                            t + 1,
                            self.uvs.len()
                        ),
                    ));
                }
                vertex_of.insert((p, uv), 0);
            }
        }
        let mut mesh = Mesh::default();
        for (id, (&(p, uv), slot)) in vertex_of.iter_mut().enumerate() {
            *slot = u32::try_from(id)
                .map_err(|_| self.error(0, "more than 2^32 vertices".to_string()))?;
            mesh.positions.push(self.positions[p]);
            if let Some(t) = uv {
                mesh.uvs.push(self.uvs[t]);
            }
        }
        for (corners, _) in &self.faces {
            let ids: Vec<u32> = corners
                .iter()
                .map(|c| vertex_of.get(c).copied().unwrap_or_default())
                .collect();
            for k in 1..ids.len() - 1 {
                mesh.triangles.push([ids[0], ids[k], ids[k + 1]]);
            }
        }
        Ok(ParsedObj {
            mesh,
            mtllibs: self.mtllibs,
            materials: self.materials,
        })
    }
}

/// Resolves a file name written in `referrer` (an OBJ or MTL file) against its folder.
pub(crate) fn resolve_beside(referrer: &Path, name: &str) -> PathBuf {
    let name = name.replace('\\', "/");
    let named = Path::new(&name);
    if named.is_absolute() {
        return named.to_path_buf();
    }
    referrer
        .parent()
        .unwrap_or_else(|| Path::new(""))
        .join(named)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_str(text: &str) -> Result<ParsedObj, AssetError> {
        parse(text, Path::new("/data/x.obj"))
    }

    /// Parsing `text` fails at `line` with a message containing `needle`.
    fn check_error(text: &str, line: usize, needle: &str) {
        match parse_str(text) {
            Err(AssetError::ObjParse {
                line: got,
                message,
                path,
            }) => {
                assert_eq!(got, line, "{message}");
                assert!(message.contains(needle), "'{message}' lacks '{needle}'");
                assert_eq!(path, Path::new("/data/x.obj"));
            }
            other => panic!("expected a parse error for {text:?}, got {other:?}"),
        }
    }

    const TRI: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

    #[test]
    fn malformed_lines_name_their_line() {
        let cases: &[(&str, usize, &str)] = &[
            ("v 0 0 0\nv 1 abc 0\n", 2, "'abc'"),
            ("v 0 0\n", 1, "three finite numbers"),
            ("v 0 0 nan\n", 1, "'nan'"),
            ("vt\n", 1, "`vt u [v]`"),
            (&format!("{TRI}f 1 2\n"), 4, "at least 3 corners"),
            (&format!("{TRI}f 1 2 x\n"), 4, "'x'"),
            (&format!("{TRI}f 1 2 0\n"), 4, "start at 1"),
            (&format!("{TRI}f 1 2 -4\n"), 4, "reaches before"),
            (&format!("{TRI}# c\nf 1 2 4\n"), 5, "past the 3 vertices"),
            (
                &format!("{TRI}vt 0 0\nf 1/1 2/2 3/2\n"),
                5,
                "texture coordinate index 2",
            ),
            (&format!("{TRI}vt 0 0\nf 1/1 2/1 3\n"), 5, "every corner"),
            (
                &format!("{TRI}vt 0 0\nf 1/1 2/1 3/1\nf 1 2 3\n"),
                6,
                "from line 5",
            ),
            ("mtllib\n", 1, "expected a name"),
        ];
        for (text, line, needle) in cases {
            check_error(text, *line, needle);
        }
    }

    #[test]
    fn groups_merge_and_polygons_become_fans() {
        let text =
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\no a\nf 1 2 3 4\ng b\nusemtl m\nf 1 2 5\n";
        let obj = parse_str(text).unwrap();
        assert_eq!(obj.mesh.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
        assert!(obj.mesh.uvs.is_empty());
        assert_eq!(
            obj.materials,
            vec![Named {
                name: "m".into(),
                line: 9
            }]
        );
    }

    #[test]
    fn vertices_split_per_uv_and_relative_indices_resolve() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.25 0.5\nvt 0.75 1\nvn 0 0 1\n\
                    f 1/1/1 2/1/1 3/1/1\nf -3/-1 -2/1 -1/1\n";
        let obj = parse_str(text).unwrap();
        assert_eq!(obj.mesh.positions.len(), 4, "vertex 1 appears with two UVs");
        // Ordered by (position, UV) index: 1/1, 1/2, 2/1, 3/1.
        assert_eq!(
            obj.mesh.uvs,
            vec![[0.25, 0.5], [0.75, 1.0], [0.25, 0.5], [0.25, 0.5]]
        );
        assert_eq!(obj.mesh.triangles, vec![[0, 2, 3], [1, 2, 3]]);
    }

    #[test]
    fn continuation_lines_and_comments() {
        let text = "v 0 0 0 # origin\nv 1 0 0\nv 0 1 0\nf 1 \\\n 2 3\n";
        assert_eq!(parse_str(text).unwrap().mesh.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn a_file_without_faces_is_an_empty_mesh() {
        assert!(matches!(parse_str(TRI), Err(AssetError::EmptyMesh { .. })));
    }
}
