//! The built-in object set: closed, outward, centred, sized like YCB objects, distinct,
//! deterministic.

use std::f64::consts::PI;

use object_assets::mesh::Mesh;
use object_assets::{
    builtin_mesh, builtin_object, builtin_object_names, builtin_objects, AssetError,
};

const NAMES: [&str; 10] = [
    "mug", "bowl", "cup", "can", "box", "sphere", "dice", "spoon", "banana", "bottle",
];

#[test]
fn the_names_are_the_ten_required() {
    assert_eq!(builtin_object_names(), NAMES);
}

#[test]
fn every_builtin_is_a_closed_outward_centred_object_of_ycb_size() {
    for name in NAMES {
        let mesh = builtin_mesh(name).unwrap();
        assert!(mesh.validate().is_ok(), "{name}");
        assert!(mesh.is_closed(), "{name} is not closed");
        assert!(mesh.signed_volume() > 0.0, "{name} winds inward");
        assert!(
            mesh.triangle_count() <= 20_000,
            "{name}: {} triangles",
            mesh.triangle_count()
        );
        let bbox = mesh.bbox().unwrap();
        for c in bbox.centre() {
            assert!(c.abs() < 1e-12, "{name}: centre {:?}", bbox.centre());
        }
        let longest = bbox.size().into_iter().fold(0.0, f64::max);
        assert!(
            (0.03..=0.25).contains(&longest),
            "{name}: size {:?}",
            bbox.size()
        );
    }
}

#[test]
fn volumes_match_the_shapes_they_model() {
    // (name, expected volume in m^3, relative tolerance): closed forms, with tolerances
    // covering the rounded edges and the inscribed tessellation.
    let cases = [
        // The 3 mm rounded rims remove (1 - pi/4) of a 3 mm square around both rim circles.
        (
            "can",
            PI * 0.0335f64.powi(2) * 0.101
                - 2.0 * (1.0 - PI / 4.0) * 0.003f64.powi(2) * 2.0 * PI * 0.0335,
            2e-3,
        ),
        ("box", 0.16 * 0.21 * 0.06, 1e-12),
        ("sphere", 4.0 / 3.0 * PI * 0.035f64.powi(3), 2e-3),
        // A 4 cm cube rounded by 4 mm: inner cube (l = 3.2 cm) Minkowski-summed with a ball.
        (
            "dice",
            0.032f64.powi(3)
                + 6.0 * 0.032f64.powi(2) * 0.004
                + 3.0 * PI * 0.004f64.powi(2) * 0.032
                + 4.0 / 3.0 * PI * 0.004f64.powi(3),
            1e-3,
        ),
    ];
    for (name, volume, tolerance) in cases {
        let got = builtin_mesh(name).unwrap().signed_volume();
        assert!(
            (got - volume).abs() <= tolerance * volume,
            "{name}: {got} vs {volume}"
        );
    }
    // Thin-walled vessels hold far less material than their outline encloses.
    let mug = builtin_mesh("mug").unwrap();
    let outline = PI * 0.044f64.powi(2) * 0.081;
    assert!(mug.signed_volume() < 0.4 * outline, "the mug is hollow");
    let bowl = builtin_mesh("bowl").unwrap().signed_volume();
    assert!(
        bowl < 0.15 * PI * 0.08f64.powi(2) * 0.055,
        "the bowl is a shell: {bowl}"
    );
}

#[test]
fn the_mug_handle_sticks_out_of_one_side() {
    let mug = builtin_mesh("mug").unwrap();
    let size = mug.bbox().unwrap().size();
    // Body 8.8 cm across (z), handle adds 2.6 + 0.55 cm on +x.
    assert!((size[2] - 0.088).abs() < 1e-3, "{size:?}");
    assert!((size[0] - (0.088 + 0.0315)).abs() < 1e-3, "{size:?}");
}

#[test]
fn open_vessels_open_upward() {
    // Straight down the axis from above, the first surface hit is the inner bottom,
    // close to the bottom of the bounding box.
    for name in ["mug", "cup", "bowl"] {
        let mesh = builtin_mesh(name).unwrap();
        let bbox = mesh.bbox().unwrap();
        let top_hit = highest_hit_on_axis(&mesh).unwrap();
        assert!(
            top_hit < bbox.min[1] + 0.01,
            "{name}: axis hit at y = {top_hit}"
        );
    }
}

/// The largest y at which the y axis meets a triangle.
fn highest_hit_on_axis(mesh: &Mesh) -> Option<f64> {
    mesh.triangles
        .iter()
        .filter_map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            // Barycentric coordinates of (0, 0) in the triangle projected to x-z.
            let det = (b[0] - a[0]) * (c[2] - a[2]) - (c[0] - a[0]) * (b[2] - a[2]);
            if det == 0.0 {
                return None;
            }
            let u = ((0.0 - a[0]) * (c[2] - a[2]) - (c[0] - a[0]) * (0.0 - a[2])) / det;
            let v = ((b[0] - a[0]) * (0.0 - a[2]) - (0.0 - a[0]) * (b[2] - a[2])) / det;
            (u >= 0.0 && v >= 0.0 && u + v <= 1.0)
                .then(|| a[1] + u * (b[1] - a[1]) + v * (c[1] - a[1]))
        })
        .reduce(f64::max)
}

#[test]
fn colours_are_distinct() {
    let cache = tempfile::tempdir().unwrap();
    let assets = builtin_objects(cache.path()).unwrap();
    for (i, a) in assets.iter().enumerate() {
        assert!(a.texture_png.is_none());
        for b in &assets[i + 1..] {
            let distance: f32 = a.rgba.iter().zip(&b.rgba).map(|(x, y)| (x - y).abs()).sum();
            assert!(distance > 0.2, "{} and {} look alike", a.name, b.name);
        }
    }
}

#[test]
fn files_are_deterministic_and_rewritten_only_when_stale() {
    let (one, two) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let first = builtin_objects(one.path()).unwrap();
    let second = builtin_objects(two.path()).unwrap();
    for (a, b) in first.iter().zip(&second) {
        assert_eq!(
            a.mesh_obj,
            one.path().join("builtin").join(&a.name).join("model.obj")
        );
        assert_eq!(
            std::fs::read(&a.mesh_obj).unwrap(),
            std::fs::read(&b.mesh_obj).unwrap(),
            "{}",
            a.name
        );
        assert_eq!(
            (a.rgba, a.bbox_half_extents_m),
            (b.rgba, b.bbox_half_extents_m)
        );
        let mesh = Mesh::read_obj(&a.mesh_obj).unwrap();
        assert!(
            Some(mesh) == builtin_mesh(&a.name),
            "{}: the file is not the mesh",
            a.name
        );
    }

    let mug = &first[0].mesh_obj;
    let modified = || std::fs::metadata(mug).unwrap().modified().unwrap();
    let before = modified();
    builtin_object(one.path(), "mug").unwrap();
    assert_eq!(modified(), before, "a current file is left alone");
    std::fs::write(mug, b"garbage").unwrap();
    builtin_object(one.path(), "mug").unwrap();
    assert_eq!(
        std::fs::read(mug).unwrap(),
        std::fs::read(&second[0].mesh_obj).unwrap()
    );
    std::fs::write(
        mug.with_file_name("manifest.json"),
        b"{\"format_version\": 0}",
    )
    .unwrap();
    builtin_object(one.path(), "mug").unwrap();
    assert!(modified() > before, "a stale marker regenerates");
}

#[test]
fn unknown_builtin_lists_the_known_ones() {
    let cache = tempfile::tempdir().unwrap();
    let err = builtin_object(cache.path(), "teapot").unwrap_err();
    assert!(matches!(err, AssetError::UnknownBuiltin { .. }));
    assert!(
        err.to_string().contains("'teapot'") && err.to_string().contains("banana"),
        "{err}"
    );
}
