//! Issue 22: the importer's parsers (OBJ, MTL, texture) on arbitrary bytes and on
//! damaged valid files return an error or a valid result and never panic,
//! [`byte_mutations::CASES`] cases each.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use proptest::prelude::*;

use crate::import::{texture_png, TextureSource};
use crate::{mtl, obj};

/// A textured cube in the scan frame, two groups, comments and a material.
const CUBE_OBJ: &str = "# cube\nmtllib textured.mtl\n\
v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n\
usemtl material_0\n\
f 1/1 4/4 3/3 2/2\nf 5/1/1 6/2/1 7/3/1 8/4/1\nf 1/1 2/2 6/3 5/4\n\
g other\nf 2/1 3/2 7/3 6/4\nf 3/1 4/2 8/3 7/4\nf -5/1 -8/2 -4/3 -1/4\n";

/// A triangle without UVs, with a continued line.
const PLAIN_OBJ: &str = "v 0 0 0\nv 1 0 0 \\\n\nv 0 1 0\nf 1 2 3\n";

const MTL: &str = "newmtl material_0\n# shader_type beckmann\nKa 1 1 1\nKd 0.8 0.7 0.6\n\
map_Kd -s 1 1 1 -o 0 0 0 texture_map.jpg \nnewmtl flat\nKd 1 0 0\n";

/// The first ten real YCB objects' `file`, or none when `../shared/ycb` is absent.
fn real_ycb(file: &str) -> Vec<Vec<u8>> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"));
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries.map(|e| e.unwrap().path()).collect();
    dirs.sort();
    dirs.iter()
        .filter_map(|d| std::fs::read(d.join("google_16k").join(file)).ok())
        .take(10)
        .collect()
}

fn encoded(format: image::ImageFormat) -> Vec<u8> {
    let image = image::RgbImage::from_fn(8, 4, |x, y| image::Rgb([x as u8 * 30, y as u8 * 60, 7]));
    let mut bytes = Vec::new();
    image
        .write_to(&mut Cursor::new(&mut bytes), format)
        .unwrap();
    bytes
}

proptest! {
    #![proptest_config(byte_mutations::config())]

    #[test]
    fn obj_parsing_never_panics(
        bytes in byte_mutations::damaged(
            vec![CUBE_OBJ.as_bytes().to_vec(), PLAIN_OBJ.as_bytes().to_vec()]
        )
    ) {
        let path = Path::new("/data/textured.obj");
        if let Ok(parsed) = obj::parse(&String::from_utf8_lossy(&bytes), path) {
            // A parsed mesh is a valid one: every triangle indexes its vertices.
            let n = parsed.mesh.positions.len();
            prop_assert!(parsed.mesh.triangles.iter().flatten().all(|&i| (i as usize) < n));
            prop_assert!(parsed.mesh.uvs.is_empty() || parsed.mesh.uvs.len() == n);
            prop_assert!(parsed.mesh.positions.iter().flatten().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn mtl_parsing_never_panics(
        bytes in byte_mutations::damaged(
            std::iter::once(MTL.as_bytes().to_vec())
                .chain(real_ycb("textured.mtl"))
                .collect()
        )
    ) {
        if let Ok(materials) = mtl::parse(&String::from_utf8_lossy(&bytes), Path::new("t.mtl")) {
            prop_assert!(materials
                .iter()
                .filter_map(|m| m.diffuse)
                .flatten()
                .all(f32::is_finite));
        }
    }

    #[test]
    fn texture_import_never_panics(
        bytes in byte_mutations::damaged(vec![
            encoded(image::ImageFormat::Png),
            encoded(image::ImageFormat::Jpeg),
        ])
    ) {
        let texture = TextureSource {
            path: PathBuf::from("/data/texture_map.jpg"),
            mtl: PathBuf::from("/data/textured.mtl"),
            line: 3,
        };
        if let Ok(png) = texture_png(&bytes, &texture, 16, Path::new("/cache/texture.png")) {
            let decoded = image::load_from_memory(&png).unwrap();
            prop_assert_eq!((decoded.width(), decoded.height()), (16, 16));
        }
    }
}
