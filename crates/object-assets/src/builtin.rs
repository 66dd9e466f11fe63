//! The built-in object set: ten procedural objects sized like their YCB namesakes, so the
//! system runs with no data download. Each is a closed, outward-wound mesh in the model
//! frame the YCB importer produces (y up, bounding box centred at the origin), with a flat
//! colour. Generation is deterministic: the same bytes on every run and machine.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::cache;
use crate::mesh::{self, Mesh, SweepRing};
use crate::{AssetError, ObjectAsset};

/// Bump when the cache layout or the marker changes; generator changes are caught by the
/// content hash in the marker.
const FORMAT_VERSION: u32 = 1;
const MODEL_FILE: &str = "model.obj";
const MARKER_FILE: &str = "manifest.json";
/// Steps around the axis of revolved and swept shapes.
const AROUND: usize = 128;

/// One built-in object: its name, its generator and its flat colour.
struct Builtin {
    name: &'static str,
    make: fn() -> Mesh,
    rgba: [f32; 4],
}

const fn builtin(name: &'static str, make: fn() -> Mesh, rgba: [f32; 4]) -> Builtin {
    Builtin { name, make, rgba }
}

const OBJECTS: [Builtin; 10] = [
    builtin("mug", mug, [0.80, 0.12, 0.10, 1.0]),
    builtin("bowl", bowl, [0.10, 0.60, 0.60, 1.0]),
    builtin("cup", cup, [0.15, 0.35, 0.85, 1.0]),
    builtin("can", can, [0.50, 0.20, 0.65, 1.0]),
    builtin("box", cracker_box, [0.75, 0.55, 0.30, 1.0]),
    builtin("sphere", sphere, [0.95, 0.50, 0.05, 1.0]),
    builtin("dice", dice, [0.95, 0.95, 0.95, 1.0]),
    builtin("spoon", spoon, [0.60, 0.62, 0.66, 1.0]),
    builtin("banana", banana, [0.95, 0.85, 0.20, 1.0]),
    builtin("bottle", bottle, [0.20, 0.65, 0.25, 1.0]),
];

const NAMES: [&str; 10] = [
    "mug", "bowl", "cup", "can", "box", "sphere", "dice", "spoon", "banana", "bottle",
];

/// The names of the built-in objects, in a fixed order.
pub fn builtin_object_names() -> &'static [&'static str] {
    &NAMES
}

fn find(name: &str) -> Option<&'static Builtin> {
    OBJECTS.iter().find(|b| b.name == name)
}

fn generate(object: &Builtin) -> Mesh {
    let mut mesh = (object.make)();
    mesh.centre_on_bbox();
    mesh
}

/// The mesh of built-in object `name` (model frame, metres), or `None` if there is none.
pub fn builtin_mesh(name: &str) -> Option<Mesh> {
    find(name).map(generate)
}

/// The marker beside each built-in `model.obj`: the file is regenerated when it differs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Marker {
    format_version: u32,
    name: String,
    obj_sha256: String,
    obj_size: u64,
}

/// Writes built-in object `name` to `<cache_dir>/builtin/<name>/model.obj` (unless the
/// file there is already current) and describes it.
pub fn builtin_object(cache_dir: &Path, name: &str) -> Result<ObjectAsset, AssetError> {
    let object = find(name).ok_or_else(|| AssetError::UnknownBuiltin {
        name: name.to_string(),
        known: NAMES.join(", "),
    })?;
    let mesh = generate(object);
    let out_dir = cache::absolute(cache_dir)?.join("builtin").join(name);
    let model_path = out_dir.join(MODEL_FILE);
    let marker_path = out_dir.join(MARKER_FILE);
    let text = mesh.to_obj_string();
    let marker = Marker {
        format_version: FORMAT_VERSION,
        name: name.to_string(),
        obj_sha256: hex(&Sha256::digest(text.as_bytes())),
        obj_size: text.len() as u64,
    };
    let current = cache::read_manifest::<Marker>(&marker_path).as_ref() == Some(&marker)
        && cache::file_size(&model_path) == Some(marker.obj_size);
    if !current {
        tracing::debug!("{name}: writing {}", model_path.display());
        cache::write_atomic(&model_path, text.as_bytes())?;
        cache::write_manifest(&marker_path, &marker)?;
    }
    Ok(ObjectAsset {
        name: name.to_string(),
        mesh_obj: model_path,
        texture_png: None,
        rgba: object.rgba,
        bbox_half_extents_m: mesh.bbox().map(|b| b.half_extents()).unwrap_or_default(),
        source_digest: cache::digest([
            text.as_bytes(),
            object
                .rgba
                .map(f32::to_bits)
                .map(u32::to_le_bytes)
                .as_flattened(),
        ]),
    })
}

/// Writes all built-in objects (see [`builtin_object`]), in [`builtin_object_names`] order.
pub fn builtin_objects(cache_dir: &Path) -> Result<Vec<ObjectAsset>, AssetError> {
    NAMES
        .iter()
        .map(|name| builtin_object(cache_dir, name))
        .collect()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A profile in the `(r, y)` half-plane, built from lines and arcs.
#[derive(Default)]
struct Profile(Vec<[f64; 2]>);

impl Profile {
    /// Adds `p` unless it repeats the last point.
    fn point(&mut self, p: [f64; 2]) {
        let repeat = self
            .0
            .last()
            .is_some_and(|q| (q[0] - p[0]).hypot(q[1] - p[1]) < 1e-12);
        if !repeat {
            self.0.push(p);
        }
    }

    /// Adds the arc about `centre` from angle `from` to `to` (radians from +r towards +y),
    /// in `steps` steps, both ends included.
    fn arc(&mut self, centre: [f64; 2], radius: f64, from: f64, to: f64, steps: usize) {
        for k in 0..=steps {
            let (s, c) = (from + (to - from) * k as f64 / steps as f64).sin_cos();
            self.point([centre[0] + radius * c, centre[1] + radius * s]);
        }
    }
}

/// A thin-walled open vessel: `outer` runs from the axis (with a horizontal first segment)
/// up the outside to the rim; the inside is `outer` offset inward by `wall`, and the rim is
/// a half-round. The result is the closed profile for [`mesh::revolve`].
fn thin_shell(outer: &[[f64; 2]], wall: f64) -> Vec<[f64; 2]> {
    // Outward normal at each point: the mean of the adjacent segments' right-hand normals.
    let segment_normal = |a: [f64; 2], b: [f64; 2]| {
        let (dr, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dr.hypot(dy).max(f64::MIN_POSITIVE);
        [dy / len, -dr / len]
    };
    let n = outer.len();
    let normals: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let before = (i > 0).then(|| segment_normal(outer[i - 1], outer[i]));
            let after = (i + 1 < n).then(|| segment_normal(outer[i], outer[i + 1]));
            let [r, y] = match (before, after) {
                (Some(a), Some(b)) => [a[0] + b[0], a[1] + b[1]],
                (Some(a), None) | (None, Some(a)) => a,
                (None, None) => [0.0, -1.0],
            };
            let len = r.hypot(y).max(f64::MIN_POSITIVE);
            [r / len, y / len]
        })
        .collect();
    let mut profile = Profile::default();
    for &p in outer {
        profile.point(p);
    }
    if let (Some(&end), Some(&normal)) = (outer.last(), normals.last()) {
        let centre = [
            end[0] - 0.5 * wall * normal[0],
            end[1] - 0.5 * wall * normal[1],
        ];
        let start = normal[1].atan2(normal[0]);
        profile.arc(centre, 0.5 * wall, start, start + PI, 10);
    }
    for (p, normal) in outer.iter().zip(&normals).rev() {
        profile.point([(p[0] - wall * normal[0]).max(0.0), p[1] - wall * normal[1]]);
    }
    profile.0
}

/// A solid of revolution with rounded bottom and top edges: radius `radius`, height
/// `height`, edge radius `fillet`.
fn rounded_cylinder(radius: f64, height: f64, fillet: f64) -> Mesh {
    let mut p = Profile::default();
    p.point([0.0, 0.0]);
    p.arc([radius - fillet, fillet], fillet, -FRAC_PI_2, 0.0, 12);
    p.arc(
        [radius - fillet, height - fillet],
        fillet,
        0.0,
        FRAC_PI_2,
        12,
    );
    p.point([0.0, height]);
    mesh::revolve(&p.0, AROUND)
}

/// Outside of a vessel: flat bottom to `bottom_r - fillet`, a quarter-round `fillet`, then
/// a straight wall leaning out by `lean` (radians) up to height `rim_y`.
fn vessel_outside(bottom_r: f64, fillet: f64, lean: f64, rim_y: f64) -> Vec<[f64; 2]> {
    let mut p = Profile::default();
    p.point([0.0, 0.0]);
    // The round ends where its normal is the wall's outward normal, at angle -lean.
    p.arc([bottom_r - fillet, fillet], fillet, -FRAC_PI_2, -lean, 12);
    if let Some(&[r, y]) = p.0.last() {
        let rise = rim_y - y;
        p.point([r + rise * lean.tan(), rim_y]);
    }
    p.0
}

/// Mug (YCB 025, about 12 x 8 cm): a thick-walled cup and a torus-arc handle whose capped
/// ends sit inside the wall.
fn mug() -> Mesh {
    let (radius, height, wall) = (0.044, 0.081, 0.006);
    let mut body = mesh::revolve(
        &thin_shell(
            &vessel_outside(radius, 0.010, 0.0, height - 0.5 * wall),
            wall,
        ),
        AROUND,
    );
    // The arc meets the wall radially; its ends stop 3 mm inside the 6 mm wall.
    let (major, minor): (f64, f64) = (0.026, 0.0055);
    let end = (-0.003 / major).acos();
    let handle = mesh::torus_arc([radius, 0.5 * height, 0.0], major, minor, -end, end, 64, 48);
    body.append(&handle);
    body
}

/// Bowl (YCB 024, 16 x 5.5 cm): a 4 mm shell, flat foot, flaring elliptical wall.
fn bowl() -> Mesh {
    let (rim_r, height, wall, foot_r) = (0.08, 0.055, 0.004, 0.035);
    // Quarter-ellipse from the foot, stopped at 72 degrees so the rim flares outward.
    let t_end = 0.4 * PI;
    let a = (rim_r - foot_r) / t_end.sin();
    let b = (height - 0.5 * wall) / (1.0 - t_end.cos());
    let mut outer = Profile::default();
    outer.point([0.0, 0.0]);
    for k in 0..=24 {
        let t = t_end * f64::from(k) / 24.0;
        outer.point([foot_r + a * t.sin(), b * (1.0 - t.cos())]);
    }
    mesh::revolve(&thin_shell(&outer.0, wall), AROUND)
}

/// Cup (YCB 065 stacking cups, about 7 x 7.5 cm): a thin tapered shell without a handle.
fn cup() -> Mesh {
    let (bottom_r, top_r, height, wall): (f64, f64, f64, f64) = (0.027, 0.034, 0.075, 0.0025);
    let lean = ((top_r - bottom_r) / height).atan();
    mesh::revolve(
        &thin_shell(
            &vessel_outside(bottom_r, 0.005, lean, height - 0.5 * wall),
            wall,
        ),
        AROUND,
    )
}

/// Can (YCB 005 tomato soup can, 6.7 x 10.1 cm): a closed cylinder with rounded rims.
fn can() -> Mesh {
    rounded_cylinder(0.0335, 0.101, 0.003)
}

/// Box (YCB 003 cracker box, 16 x 21 x 6 cm).
fn cracker_box() -> Mesh {
    mesh::cuboid([0.08, 0.105, 0.03])
}

/// Sphere (an orange, YCB 017, 7 cm).
fn sphere() -> Mesh {
    mesh::uv_sphere(0.035, 64, AROUND)
}

/// Dice: a 4 cm rounded cube (the YCB die is 1.6 cm, too small for the sensor patch).
fn dice() -> Mesh {
    mesh::rounded_box([0.02; 3], 0.004, 8)
}

/// Spoon (YCB 031, about 18 cm): a shallow elliptical bowl and a flat, rising handle that
/// overlaps the bowl's rim.
fn spoon() -> Mesh {
    let (half_len, half_width) = (0.03, 0.02);
    let (depth_out, depth_in, rim) = (0.008, 0.006, 0.0015);
    // Profile with r in units of the rim ellipse; x and z are scaled afterwards.
    let mut p = Profile::default();
    for k in 0..=24 {
        let t = FRAC_PI_2 * f64::from(k) / 24.0;
        p.point([t.sin(), -depth_out * t.cos()]);
    }
    for k in (0..=24).rev() {
        let t = FRAC_PI_2 * f64::from(k) / 24.0;
        p.point([t.sin(), rim - depth_in * t.cos()]);
    }
    let mut spoon = mesh::revolve(&p.0, AROUND);
    spoon.map_positions(|[x, y, z]| [x * half_len, y, z * half_width]);

    let handle_half = [0.06, 0.0015, 0.0055];
    let mut handle = mesh::rounded_box(handle_half, 0.0014, 4);
    // Joined 2 mm inside the rim at -x, rising by 8 degrees away from the bowl.
    let (sin, cos) = 8f64.to_radians().sin_cos();
    let join_x = -half_len + 0.002;
    handle.map_positions(|[x, y, z]| {
        let x = x - handle_half[0];
        [join_x + x * cos + y * sin, -x * sin + y * cos, z]
    });
    spoon.append(&handle);
    spoon
}

/// Banana (YCB 011, about 17 cm): a tube along a 100 degree arc whose radius tapers to
/// rounded tips, lying flat (arc in the x-z plane).
fn banana() -> Mesh {
    let (arc_radius, tube_radius) = (0.11, 0.018);
    let span = 100f64.to_radians();
    let steps = 96;
    let rings: Vec<SweepRing> = (0..=steps)
        .map(|i| {
            // Cosine spacing puts more rings near the tips.
            let s = 0.5 * (1.0 - (PI * f64::from(i) / f64::from(steps)).cos());
            let angle = FRAC_PI_2 - 0.5 * span + span * s;
            let (sin, cos) = angle.sin_cos();
            let radius = match i {
                0 => 0.0,
                i if i == steps => 0.0,
                _ => tube_radius * (4.0 * s * (1.0 - s)).powf(0.6),
            };
            SweepRing::from_frame(
                [arc_radius * cos, arc_radius * sin, 0.0],
                [-sin, cos, 0.0],
                [cos, sin, 0.0],
                radius,
            )
        })
        .collect();
    let mut banana = mesh::sweep_circle(&rings, 64);
    banana.map_positions(|[x, y, z]| [x, z, -y]);
    banana
}

/// Bottle (YCB 006 mustard bottle, 19 cm): body, S-shaped shoulder, neck and rounded cap;
/// oval like the mustard bottle (z squeezed to 70 %).
fn bottle() -> Mesh {
    let (body_r, neck_r, height) = (0.045, 0.013, 0.19);
    let (shoulder_from, shoulder_to) = (0.12, 0.16);
    let mut p = Profile::default();
    p.point([0.0, 0.0]);
    p.arc([body_r - 0.008, 0.008], 0.008, -FRAC_PI_2, 0.0, 12);
    for k in 0..=24 {
        let t = f64::from(k) / 24.0;
        let r = neck_r + (body_r - neck_r) * 0.5 * (1.0 + (PI * t).cos());
        p.point([r, shoulder_from + (shoulder_to - shoulder_from) * t]);
    }
    p.arc([neck_r - 0.004, height - 0.004], 0.004, 0.0, FRAC_PI_2, 8);
    p.point([0.0, height]);
    let mut bottle = mesh::revolve(&p.0, AROUND);
    bottle.map_positions(|[x, y, z]| [x, y, 0.7 * z]);
    bottle
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_generators_agree() {
        let names: Vec<&str> = OBJECTS.iter().map(|b| b.name).collect();
        assert_eq!(names, NAMES);
        assert!(builtin_mesh("teapot").is_none());
    }

    #[test]
    fn thin_shell_of_a_flat_disc_is_an_annulus_profile() {
        let shell = thin_shell(&[[0.0, 0.0], [1.0, 0.0]], 0.1);
        assert_eq!(shell.first(), Some(&[0.0, 0.0]));
        let last = shell.last().unwrap();
        assert!(last[0] == 0.0 && (last[1] - 0.1).abs() < 1e-15, "{last:?}");
    }
}
