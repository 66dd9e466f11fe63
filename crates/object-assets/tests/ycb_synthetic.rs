//! The importer on small YCB-shaped directories built in a tempdir: error reporting,
//! cache invalidation, concurrency.

use std::fs;
use std::path::{Path, PathBuf};

use object_assets::mesh::Mesh;
use object_assets::{import_ycb, ycb_object_names, AssetError, ImportOptions};

/// A unit cube with per-face UVs, in the scan frame; the first line is a comment.
const CUBE_OBJ: &str = "# cube\nmtllib textured.mtl\n\
v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
usemtl material_0\n\
f 1/1 4/4 3/3 2/2\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 6/3 5/4\n\
g other\nf 2/1 3/2 7/3 6/4\nf 3/1 4/2 8/3 7/4\nf 4/1 1/2 5/3 8/4\n";

const MTL: &str = "newmtl material_0\n# shader_type beckmann\nmap_Kd texture_map.png \n";

struct Fixture {
    root: tempfile::TempDir,
}

impl Fixture {
    /// A YCB directory with `001_cube` (OBJ, MTL, 8x4 PNG texture).
    fn new() -> Self {
        let fixture = Self {
            root: tempfile::tempdir().unwrap(),
        };
        fixture.write("001_cube/google_16k/textured.obj", CUBE_OBJ.as_bytes());
        fixture.write("001_cube/google_16k/textured.mtl", MTL.as_bytes());
        let texture =
            image::RgbImage::from_fn(8, 4, |x, y| image::Rgb([x as u8 * 30, y as u8 * 60, 7]));
        texture
            .save(fixture.object().join("texture_map.png"))
            .unwrap();
        fixture
    }

    fn ycb(&self) -> PathBuf {
        self.root.path().join("ycb")
    }

    fn cache(&self) -> PathBuf {
        self.root.path().join("cache")
    }

    fn object(&self) -> PathBuf {
        self.ycb().join("001_cube/google_16k")
    }

    fn write(&self, relative: &str, bytes: &[u8]) {
        let path = self.ycb().join(relative);
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, bytes).unwrap();
    }

    fn import(&self, name: &str) -> Result<object_assets::ObjectAsset, AssetError> {
        import_ycb(
            &self.ycb(),
            name,
            &self.cache(),
            &ImportOptions { texture_size: 16 },
        )
    }
}

fn contains_all(err: &AssetError, needles: &[&str]) {
    let message = err.to_string();
    for needle in needles {
        assert!(message.contains(needle), "'{message}' lacks '{needle}'");
    }
}

fn display(path: &Path) -> String {
    path.display().to_string()
}

#[test]
fn a_small_object_imports_merged_rotated_and_centred() {
    let f = Fixture::new();
    let asset = f.import("cube").unwrap();
    assert_eq!(asset.name, "cube");
    let mesh = Mesh::read_obj(&asset.mesh_obj).unwrap();
    assert_eq!(
        mesh.triangle_count(),
        12,
        "6 quads from two groups, as fans"
    );
    assert!(mesh.is_closed());
    assert!((mesh.signed_volume() - 1.0).abs() < 1e-12);
    assert_eq!(asset.bbox_half_extents_m, [0.5; 3]);
    let texture = image::open(asset.texture_png.unwrap()).unwrap();
    assert_eq!((texture.width(), texture.height()), (16, 16));
}

#[test]
fn missing_textured_obj_names_the_path() {
    let f = Fixture::new();
    fs::remove_file(f.object().join("textured.obj")).unwrap();
    f.write("002_other/google_16k/textured.obj", CUBE_OBJ.as_bytes());
    let err = f.import("cube").unwrap_err();
    let expected = f.object().join("textured.obj");
    assert!(
        matches!(&err, AssetError::MeshNotFound { path } if *path == expected),
        "{err:?}"
    );
    contains_all(&err, &[&display(&expected)]);
}

#[test]
fn mtl_naming_a_missing_texture_names_mtl_line_and_texture() {
    let f = Fixture::new();
    f.write(
        "001_cube/google_16k/textured.mtl",
        b"newmtl material_0\nKd 1 0 0\nmap_Kd -s 1 1 1 missing.jpg \n",
    );
    let err = f.import("cube").unwrap_err();
    let mtl = f.object().join("textured.mtl");
    match &err {
        AssetError::TextureNotFound {
            name, mtl: m, line, ..
        } => {
            assert_eq!((name.as_str(), m, *line), ("missing.jpg", &mtl, 3));
        }
        other => panic!("{other:?}"),
    }
    contains_all(&err, &["'missing.jpg'", &display(&mtl), "line 3"]);
}

#[test]
fn corrupt_texture_names_the_texture_and_the_mtl_line() {
    let f = Fixture::new();
    f.write(
        "001_cube/google_16k/texture_map.png",
        b"\x89PNG\r\n\x1a\nthis is not a png",
    );
    let err = f.import("cube").unwrap_err();
    assert!(
        matches!(err, AssetError::TextureDecode { line: 3, .. }),
        "{err:?}"
    );
    let texture = f.object().join("texture_map.png");
    contains_all(
        &err,
        &[
            &display(&texture),
            &display(&f.object().join("textured.mtl")),
            "line 3",
        ],
    );

    // A JPEG extension on garbage bytes fails the same way.
    f.write(
        "001_cube/google_16k/textured.mtl",
        b"newmtl material_0\nmap_Kd t.jpg\n",
    );
    f.write("001_cube/google_16k/t.jpg", b"");
    let err = f.import("cube").unwrap_err();
    assert!(
        matches!(err, AssetError::TextureDecode { line: 2, .. }),
        "{err:?}"
    );

    // Issue 22 item 4: a truncated JPEG is an error too (the decoder fills the missing
    // part with grey and reports none); the whole file imports.
    let texture = image::RgbImage::from_fn(64, 64, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 4) as u8, ((x * y) % 251) as u8])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode_image(&texture)
        .unwrap();
    f.write("001_cube/google_16k/t.jpg", &jpeg);
    f.import("cube").expect("the whole JPEG imports");
    let cut = f.root.path().join("cut");
    f.write("001_cube/google_16k/t.jpg", &jpeg[..jpeg.len() * 2 / 3]);
    let err =
        object_assets::import_ycb(&f.ycb(), "cube", &cut, &ImportOptions { texture_size: 16 })
            .unwrap_err();
    assert!(
        matches!(err, AssetError::TextureDecode { line: 2, .. })
            && err.to_string().contains("truncated JPEG"),
        "{err:?}"
    );
}

#[test]
fn unknown_id_names_the_id_the_directory_and_close_names() {
    let f = Fixture::new();
    f.write("025_mug/google_16k/textured.obj", CUBE_OBJ.as_bytes());
    for id in ["mugg", "../001_cube", ""] {
        let err = f.import(id).unwrap_err();
        assert!(matches!(err, AssetError::UnknownObject { .. }), "{err:?}");
        contains_all(
            &err,
            &[&format!("'{id}'"), &display(&f.ycb()), "mug", "cube"],
        );
    }
}

#[test]
fn a_directory_without_google_16k_meshes_is_reported() {
    let root = tempfile::tempdir().unwrap();
    fs::create_dir_all(root.path().join("025_mug/google_64k")).unwrap();
    fs::write(root.path().join("README.md"), "no meshes").unwrap();
    let err = ycb_object_names(root.path()).unwrap_err();
    assert!(matches!(err, AssetError::NoYcbMeshes { .. }), "{err:?}");
    contains_all(&err, &[&display(root.path()), "google_16k/textured.obj"]);
    let err = import_ycb(
        root.path(),
        "bowl",
        &root.path().join("cache"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(err, AssetError::NoYcbMeshes { .. }), "{err:?}");
    let err = ycb_object_names(&root.path().join("absent")).unwrap_err();
    assert!(matches!(err, AssetError::Io { .. }), "{err:?}");
}

#[test]
fn malformed_obj_line_names_file_and_line() {
    let f = Fixture::new();
    let broken = CUBE_OBJ.replace("v 1 1 0\n", "v 1 one 0\n");
    f.write("001_cube/google_16k/textured.obj", broken.as_bytes());
    let err = f.import("001_cube").unwrap_err();
    assert!(
        matches!(err, AssetError::ObjParse { line: 5, .. }),
        "{err:?}"
    );
    contains_all(
        &err,
        &[
            &display(&f.object().join("textured.obj")),
            "line 5",
            "'one'",
        ],
    );
}

#[test]
fn missing_mtllib_names_the_obj_line() {
    let f = Fixture::new();
    fs::remove_file(f.object().join("textured.mtl")).unwrap();
    let err = f.import("cube").unwrap_err();
    assert!(
        matches!(err, AssetError::MtlNotFound { line: 2, .. }),
        "{err:?}"
    );
    contains_all(&err, &["'textured.mtl'", "line 2"]);
}

#[test]
fn an_obj_without_material_gets_a_flat_colour() {
    let f = Fixture::new();
    f.write(
        "001_cube/google_16k/textured.obj",
        CUBE_OBJ.replace("mtllib textured.mtl\n", "").as_bytes(),
    );
    f.write(
        "001_cube/google_16k/textured.mtl",
        b"newmtl m\nKd 0.2 0.4 0.6\n",
    );
    let asset = f.import("cube").unwrap();
    assert_eq!(asset.texture_png, None);
    assert_eq!(asset.rgba, [0.2, 0.4, 0.6, 1.0]);
}

#[test]
fn the_cache_follows_sources_options_and_damage() {
    let f = Fixture::new();
    let first = f.import("cube").unwrap();
    let manifest = f.cache().join("ycb/cube/manifest.json");
    let stamp = || fs::metadata(&manifest).unwrap().modified().unwrap();
    let before = stamp();

    // Same sources: nothing rewritten.
    assert_eq!(f.import("cube").unwrap(), first);
    assert_eq!(stamp(), before);

    // A changed source (different size) re-imports.
    f.write(
        "001_cube/google_16k/textured.obj",
        CUBE_OBJ.replace("v 1 1 1\n", "v 1 1 2.0\n").as_bytes(),
    );
    let taller = f.import("cube").unwrap();
    assert_eq!(taller.bbox_half_extents_m, [0.5, 1.0, 0.5]);

    // Other options re-import.
    let big = import_ycb(
        &f.ycb(),
        "cube",
        &f.cache(),
        &ImportOptions { texture_size: 32 },
    )
    .unwrap();
    assert_eq!(image::open(big.texture_png.unwrap()).unwrap().width(), 32);

    // A damaged manifest or a truncated output is a miss, not an error.
    fs::write(&manifest, b"{ not json").unwrap();
    assert_eq!(f.import("cube").unwrap(), taller);
    fs::write(&taller.mesh_obj, b"v 0 0 0\n").unwrap();
    assert_eq!(f.import("cube").unwrap(), taller);
    assert_eq!(
        Mesh::read_obj(&taller.mesh_obj).unwrap().triangle_count(),
        12
    );
}

/// Copies every file under `from` to `to`, except those named in `skip`.
fn copy_tree(from: &Path, to: &Path, skip: &[&str]) {
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name().into_string().unwrap();
        let target = to.join(&name);
        if entry.file_type().unwrap().is_dir() {
            fs::create_dir_all(&target).unwrap();
            copy_tree(&entry.path(), &target, skip);
        } else if !skip.contains(&name.as_str()) {
            fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Issue 22, item 1: the cache is keyed by the content of the sources under the folder
/// given now, not by the files recorded at the first import.
#[test]
fn the_cache_checks_the_sources_under_the_current_folder_by_content() {
    let f = Fixture::new();
    let options = ImportOptions { texture_size: 16 };
    let first = f.import("cube").unwrap();

    // An identical copy elsewhere is the same data: a hit with the same digest.
    let copy = f.root.path().join("copy");
    copy_tree(&f.ycb(), &copy, &[]);
    let same = import_ycb(&copy, "cube", &f.cache(), &options).unwrap();
    assert_eq!(same, first);

    // A copy lacking the texture is reported, not served from the first folder's import.
    let lacking = f.root.path().join("lacking");
    copy_tree(&f.ycb(), &lacking, &["texture_map.png"]);
    let err = import_ycb(&lacking, "cube", &f.cache(), &options).unwrap_err();
    assert!(matches!(err, AssetError::TextureNotFound { .. }), "{err:?}");
    contains_all(
        &err,
        &[
            "texture_map.png",
            &display(&lacking.join("001_cube/google_16k")),
        ],
    );

    // A texture with other pixels is other data: re-imported, with
    // another digest (so models trained on the first are not reused).
    let other = f.root.path().join("other");
    copy_tree(&f.ycb(), &other, &["texture_map.png"]);
    image::RgbImage::from_fn(8, 4, |x, y| image::Rgb([y as u8 * 60, x as u8 * 30, 7]))
        .save(other.join("001_cube/google_16k/texture_map.png"))
        .unwrap();
    let recoloured = import_ycb(&other, "cube", &f.cache(), &options).unwrap();
    assert_ne!(recoloured.source_digest, first.source_digest);
    let pixels = |a: &object_assets::ObjectAsset| {
        image::open(a.texture_png.as_ref().unwrap())
            .unwrap()
            .to_rgb8()
            .into_raw()
    };
    let recoloured_pixels = pixels(&recoloured);
    // Back on the first folder: re-imported again, its own digest and pixels.
    let again = f.import("cube").unwrap();
    assert_eq!(again.source_digest, first.source_digest);
    assert_ne!(pixels(&again), recoloured_pixels);
}

#[test]
fn concurrent_imports_of_one_object_agree() {
    let f = Fixture::new();
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4).map(|_| s.spawn(|| f.import("cube"))).collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap().unwrap())
            .collect()
    });
    assert!(results.windows(2).all(|w| w[0] == w[1]));
    assert_eq!(
        Mesh::read_obj(&results[0].mesh_obj)
            .unwrap()
            .triangle_count(),
        12
    );
    let leftovers: Vec<_> = fs::read_dir(f.cache().join("ycb/cube"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}
