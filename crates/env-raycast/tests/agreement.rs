//! Issue 24: the ray-cast backend against MuJoCo on the same scenes: 10 YCB objects at
//! 5 poses, seen by the distant agent from its start and by the surface agent from about
//! 3 cm (patch and view finder each). Needs MuJoCo (EGL) for the reference images. The
//! centre pixel's hue is checked where it is saturated (>= 0.2): on grey pixels, which
//! one level of 255 turns to any hue, the figure is printed but not checked.

use std::path::PathBuf;

use cmp_messages::geometry::{from_euler_xyz_deg, transform};
use cmp_messages::Action;
use env_mujoco::MujocoEnv;
use env_raycast::RaycastEnv;
use environment::config::{EnvConfig, ObjectSource};
use environment::{CameraImage, Environment, ObjectPlacement};

const OBJECTS: [&str; 10] = [
    "mug",
    "bowl",
    "potted_meat_can",
    "spoon",
    "strawberry",
    "mustard_bottle",
    "dice",
    "golf_ball",
    "c_lego_duplo",
    "banana",
];
const POSES_DEG: [[f64; 3]; 5] = [
    [0.0, 0.0, 0.0],
    [0.0, 90.0, 0.0],
    [90.0, 0.0, 180.0],
    [30.0, 200.0, 60.0],
    [300.0, 45.0, 135.0],
];

fn ycb_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"))
}

/// Agreement of one pair of images.
#[derive(Debug, Default, Clone)]
struct Tally {
    pixels: usize,
    mask_agree: usize,
    both: usize,
    depth_close: usize,
    rgb_abs: [f64; 3],
    views: usize,
    hue_close: usize,
    saturated_views: usize,
    saturated_hue_close: usize,
}

/// The saturation from which a centre pixel's hue is compared on its own.
const MIN_SATURATION: f64 = 0.2;

/// HSV saturation in [0, 1].
fn saturation(rgb: &[u8]) -> f64 {
    let max = f64::from(rgb[0].max(rgb[1]).max(rgb[2]));
    let min = f64::from(rgb[0].min(rgb[1]).min(rgb[2]));
    if max <= 0.0 {
        0.0
    } else {
        (max - min) / max
    }
}

impl Tally {
    fn add(&mut self, a: &CameraImage, b: &CameraImage) {
        let on = |img: &CameraImage, i: usize| img.depth_m[i] < 1.0;
        for i in 0..a.depth_m.len() {
            self.pixels += 1;
            let (oa, ob) = (on(a, i), on(b, i));
            self.mask_agree += usize::from(oa == ob);
            if oa && ob {
                self.both += 1;
                self.depth_close += usize::from((a.depth_m[i] - b.depth_m[i]).abs() <= 0.0005);
                for k in 0..3 {
                    self.rgb_abs[k] +=
                        (f64::from(a.rgb[3 * i + k]) - f64::from(b.rgb[3 * i + k])).abs();
                }
            }
        }
        let centre = (a.height / 2) * a.width + a.width / 2;
        if on(a, centre) && on(b, centre) {
            self.views += 1;
            let hue = |img: &CameraImage| hue(&img.rgb[3 * centre..3 * centre + 3]);
            let d = (hue(a) - hue(b)).abs();
            self.hue_close += usize::from(d.min(1.0 - d) <= 0.03);
            // Hue is defined robustly only where the colour is saturated: on a grey pixel
            // one level of 255 turns it anywhere.
            if saturation(&a.rgb[3 * centre..3 * centre + 3]) >= MIN_SATURATION {
                self.saturated_views += 1;
                self.saturated_hue_close += usize::from(d.min(1.0 - d) <= 0.03);
            }
        }
    }

    fn report(&self, what: &str) -> String {
        format!(
            "{what}: mask {:.3} % of {} pixels; depth within 0.5 mm {:.3} % of {} on-object pixels; \
             mean |RGB| {:.2} {:.2} {:.2} /255; centre hue within 0.03 on {:.1} % of {} views \
             ({:.1} % of the {} with saturation >= {MIN_SATURATION})",
            100.0 * self.mask_agree as f64 / self.pixels as f64,
            self.pixels,
            100.0 * self.depth_close as f64 / self.both.max(1) as f64,
            self.both,
            self.rgb_abs[0] / self.both.max(1) as f64,
            self.rgb_abs[1] / self.both.max(1) as f64,
            self.rgb_abs[2] / self.both.max(1) as f64,
            100.0 * self.hue_close as f64 / self.views.max(1) as f64,
            self.views,
            100.0 * self.saturated_hue_close as f64 / self.saturated_views.max(1) as f64,
            self.saturated_views,
        )
    }

    /// The targets: masks agree on at least 99 % of pixels, depth within 0.5 mm
    /// on at least 99 % of the pixels on the object in both, mean |RGB| at most 6/255 per
    /// channel on them, and the centre pixel's hue within 0.03 on at least 95 % of the
    /// views where it is saturated.
    fn check(&self, what: &str) {
        let report = self.report(what);
        assert!(
            self.mask_agree as f64 >= 0.99 * self.pixels as f64,
            "{report}"
        );
        assert!(
            self.both > 0 && self.depth_close as f64 >= 0.99 * self.both as f64,
            "{report}"
        );
        assert!(
            self.rgb_abs.iter().all(|&s| s <= 6.0 * self.both as f64),
            "{report}"
        );
        let hue_ok = self.saturated_hue_close as f64 >= 0.95 * self.saturated_views as f64;
        assert!(self.saturated_views > 0 && hue_ok, "{report}");
    }
}

/// HSV hue in [0, 1).
fn hue(rgb: &[u8]) -> f64 {
    let [r, g, b] = [rgb[0], rgb[1], rgb[2]].map(|c| f64::from(c) / 255.0);
    let (max, min) = (r.max(g).max(b), r.min(g).min(b));
    let d = max - min;
    if d <= 0.0 {
        return 0.0;
    }
    let h = if max == r {
        ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        (b - r) / d + 2.0
    } else {
        (r - g) / d + 4.0
    };
    h / 6.0
}

#[test]
fn raycast_images_agree_with_mujoco_on_ycb_objects() {
    let cache = tempfile::tempdir().unwrap();
    let source = ObjectSource::Ycb { dir: ycb_dir() };
    let mut tallies: Vec<(String, Tally)> = Vec::new();
    for surface in [false, true] {
        let config = if surface {
            EnvConfig::surface(source.clone(), cache.path())
        } else {
            EnvConfig::distant(source.clone(), cache.path())
        };
        let mut mujoco = MujocoEnv::new(config.clone()).unwrap();
        let mut raycast = RaycastEnv::new(config.clone()).unwrap();
        for object in OBJECTS {
            for pose in POSES_DEG {
                let placement = ObjectPlacement {
                    object: object.into(),
                    body_from_model: transform(from_euler_xyz_deg(pose), [0.0, 1.5, 0.0].into()),
                };
                let mut a = mujoco.reset(&placement).unwrap();
                let mut b = raycast.reset(&placement).unwrap();
                if surface {
                    // Up to about 3 cm from the surface under the patch's centre.
                    let patch = a.image("patch").unwrap();
                    let centre = patch.depth_m[(patch.height / 2) * patch.width + patch.width / 2];
                    if centre < 1.0 {
                        let forward = Action::MoveForward {
                            agent_id: config.agent_id.clone(),
                            distance: f64::from(centre) - 0.03,
                        };
                        a = mujoco.step(std::slice::from_ref(&forward)).unwrap();
                        b = raycast.step(&[forward]).unwrap();
                    }
                }
                for (ia, ib) in a.images.iter().zip(&b.images) {
                    let key = format!(
                        "{} {}",
                        if surface { "surface" } else { "distant" },
                        ia.sensor_id
                    );
                    match tallies.iter_mut().find(|(k, _)| *k == key) {
                        Some((_, t)) => t.add(ia, ib),
                        None => {
                            let mut t = Tally::default();
                            t.add(ia, ib);
                            tallies.push((key, t));
                        }
                    }
                }
            }
        }
    }
    assert_eq!(
        tallies.len(),
        4,
        "distant and surface, patch and view finder"
    );
    for (key, tally) in &tallies {
        eprintln!("{}", tally.report(key));
    }
    for (key, tally) in &tallies {
        tally.check(key);
    }
}
