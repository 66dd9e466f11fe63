//! The importer on the real YCB data in `../shared/ycb` (read-only; the cache is a tempdir).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use object_assets::mesh::Mesh;
use object_assets::{import_ycb, resolve_ycb_name, ycb_object_names, ImportOptions, ObjectAsset};

fn ycb_dir() -> PathBuf {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"));
    assert!(
        dir.join("025_mug/google_16k/textured.obj").is_file(),
        "these tests read the YCB data at {}; it is missing",
        dir.display()
    );
    dir
}

fn import_timed(name: &str, cache: &Path) -> (ObjectAsset, Duration) {
    let start = Instant::now();
    let asset = import_ycb(&ycb_dir(), name, cache, &ImportOptions::default()).unwrap();
    (asset, start.elapsed())
}

/// Vertex and UV statements of an OBJ file.
fn count_statements(path: &Path) -> (usize, usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let count = |prefix: &str| text.lines().filter(|l| l.starts_with(prefix)).count();
    (count("v "), count("vt "))
}

#[test]
fn mug_imports_normalised_and_then_hits_the_cache() {
    let cache = tempfile::tempdir().unwrap();
    let (asset, first) = import_timed("mug", cache.path());
    eprintln!("mug: first import {first:?}");

    assert_eq!(asset.name, "mug");
    assert!(asset.mesh_obj.is_absolute());
    assert_eq!(asset.mesh_obj, cache.path().join("ycb/mug/model.obj"));
    assert_eq!(asset.rgba, [1.0; 4], "textured objects are white");

    let mesh = Mesh::read_obj(&asset.mesh_obj).unwrap();
    let text = std::fs::read_to_string(&asset.mesh_obj).unwrap();
    let shapes = text
        .lines()
        .filter(|l| l.starts_with("o ") || l.starts_with("g "))
        .count();
    assert!(
        shapes <= 1,
        "MuJoCo reads only the first shape; found {shapes}"
    );
    // The scan's header says 16384 faces, all triangles.
    assert_eq!(mesh.triangle_count(), 16384);
    // One UV per vertex; the scan has 10524 `vt`, each used with exactly one position.
    let (v, vt) = count_statements(&asset.mesh_obj);
    assert_eq!((v, vt), (mesh.positions.len(), mesh.uvs.len()));
    assert_eq!(vt, 10524);

    let bbox = mesh.bbox().unwrap();
    for c in bbox.centre() {
        assert!(c.abs() < 1e-9, "bbox centre {:?}", bbox.centre());
    }
    // Scan extents (x, y, z) = (0.117, 0.093, 0.081): the height (scan z) becomes body y,
    // scan y becomes body z.
    let size = bbox.size();
    assert!((size[0] - 0.117).abs() < 0.002, "{size:?}");
    assert!((size[1] - 0.081).abs() < 0.002, "{size:?}");
    assert!((size[2] - 0.093).abs() < 0.002, "{size:?}");
    for (h, s) in asset.bbox_half_extents_m.iter().zip(size) {
        assert!((2.0 * h - s).abs() < 1e-12);
    }

    let png = asset.texture_png.clone().expect("the mug is textured");
    assert_eq!(png, cache.path().join("ycb/mug/texture.png"));
    let texture = image::open(&png).unwrap();
    assert_eq!((texture.width(), texture.height()), (1024, 1024));

    // Second import, by directory name: a cache hit that rewrites nothing.
    let modified = std::fs::metadata(&asset.mesh_obj)
        .unwrap()
        .modified()
        .unwrap();
    let (again, cached) = import_timed("025_mug", cache.path());
    eprintln!("mug: cached import {cached:?}");
    assert_eq!(again, asset);
    assert_eq!(
        std::fs::metadata(&asset.mesh_obj)
            .unwrap()
            .modified()
            .unwrap(),
        modified
    );
    assert!(
        cached < Duration::from_millis(100),
        "a cache hit took {cached:?}"
    );
}

#[test]
fn scan_uvs_are_kept_exactly() {
    let cache = tempfile::tempdir().unwrap();
    let asset = import_ycb(
        &ycb_dir(),
        "065-a_cups",
        cache.path(),
        &ImportOptions { texture_size: 64 },
    )
    .unwrap();
    assert_eq!(asset.name, "a_cups");
    assert_eq!(asset.mesh_obj, cache.path().join("ycb/a_cups/model.obj"));
    let source = Mesh::read_obj(&ycb_dir().join("065-a_cups/google_16k/textured.obj")).unwrap();
    let imported = Mesh::read_obj(&asset.mesh_obj).unwrap();
    assert_eq!(imported.uvs, source.uvs, "no v flip, same order");
    assert_eq!(imported.triangles, source.triangles);
    // Positions: the rotation (x, y, z) -> (x, z, -y) plus one translation for all.
    let offset: Vec<f64> = (0..3)
        .map(|k| {
            let [x, y, z] = source.positions[0];
            imported.positions[0][k] - [x, z, -y][k]
        })
        .collect();
    for (s, i) in source.positions.iter().zip(&imported.positions) {
        let expected = [s[0] + offset[0], s[2] + offset[1], -s[1] + offset[2]];
        for k in 0..3 {
            assert!((i[k] - expected[k]).abs() < 1e-15, "{i:?} vs {expected:?}");
        }
    }
    let texture = image::open(asset.texture_png.unwrap()).unwrap();
    assert_eq!((texture.width(), texture.height()), (64, 64));
}

#[test]
fn names_resolve_from_monty_and_directory_names() {
    let ycb = ycb_dir();
    let cases = [
        ("mug", "025_mug", "mug"),
        ("025_mug", "025_mug", "mug"),
        ("a_cups", "065-a_cups", "a_cups"),
        ("065-a_cups", "065-a_cups", "a_cups"),
        ("g_lego_duplo", "073-g_lego_duplo", "g_lego_duplo"),
        ("b_marbles", "063-b_marbles", "b_marbles"),
    ];
    for (id, dir_name, name) in cases {
        let entry = resolve_ycb_name(&ycb, id).unwrap();
        assert_eq!(
            (entry.dir_name.as_str(), entry.name.as_str()),
            (dir_name, name),
            "{id}"
        );
    }
}

#[test]
fn the_shared_ycb_set_lists_all_77_objects() {
    let ycb = ycb_dir();
    let entries = ycb_object_names(&ycb).unwrap();
    let on_disk = std::fs::read_dir(&ycb)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .join("google_16k/textured.obj")
                .is_file()
        })
        .count();
    assert_eq!(entries.len(), on_disk);
    assert_eq!(entries.len(), 77, "ALGORITHM.md 8.3 lists 77 objects");
    let dirs: Vec<&str> = entries.iter().map(|e| e.dir_name.as_str()).collect();
    let mut sorted = dirs.clone();
    sorted.sort();
    assert_eq!(dirs, sorted);
    for name in [
        "mug",
        "a_cups",
        "c_lego_duplo",
        "b_marbles",
        "master_chef_can",
    ] {
        assert!(entries.iter().any(|e| e.name == name), "{name}");
    }
}
