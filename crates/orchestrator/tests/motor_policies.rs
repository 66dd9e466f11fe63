//! Motor policies and the goal-state generator against the real MuJoCo environment
//! (issue 5's "Must be true when done" list; ALGORITHM.md sections 6 and 7).
//!
//! Every test drives the policies exactly as `orchestrator::episode` does (GetGoodView,
//! then the policy, one environment step per decision), and measures the result in the
//! rendered images or in the learning module.
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::path::Path;
use std::sync::Arc;

use cmp_messages::geometry::{
    from_euler_xyz_deg, transform, Vec3, TRAINING_ROTATIONS_EULER_XYZ_DEG,
};
use cmp_messages::{Action, GoalInfo, GoalState, SenderType, State};
use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{CameraImage, Environment, ObjectPlacement, Observation};
use goal_state_generator::{GoalStateGenerator, GsgConfig, TestMode};
use learning_module::{Learner, LearnerConfig, LearningModule, LmConfig, ModelStore};
use motor_system::distant::{RandomWalk, SpiralScan};
use motor_system::jump::{jump_actions, jump_succeeded, undo_actions};
use motor_system::policy::{MotorPolicy, PolicyInput, ViewFinderReading};
use motor_system::positioning::{GetGoodView, Positioning};
use motor_system::salience::{look_at, SalienceConfig, SalienceSaccades};
use motor_system::surface::SurfacePolicy;
use motor_system::MotorConfig;
use object_assets::ObjectAsset;
use orchestrator::episode::{placement, OBJECT_POSITION, PATCH, VIEW_FINDER};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sensor_module::{Percept, SensorModule, SensorModuleConfig};

const AGENT: &str = "agent_0";

mod support;
use support::ycb_dir;

fn new_env(config: EnvConfig) -> MujocoEnv {
    MujocoEnv::new(config)
        .expect("a headless GL context (install libegl1 libegl-mesa0 libgl1-mesa-dri)")
}

fn ycb() -> ObjectSource {
    ObjectSource::Ycb { dir: ycb_dir() }
}

fn image<'a>(obs: &'a Observation, id: &str) -> &'a CameraImage {
    obs.image(id).expect("the agent has this sensor")
}

fn centre_depth_m(image: &CameraImage) -> f64 {
    f64::from(image.depth_m[image.index(image.height / 2, image.width / 2)])
}

fn object_position() -> Vec3 {
    Vec3::from(OBJECT_POSITION)
}

/// Runs `GetGoodView` to completion (ALGORITHM.md 7.3), as `episode::position` does;
/// panics if it fails.
fn position(env: &mut MujocoEnv, mut obs: Observation) -> Observation {
    let mut procedure = GetGoodView::new(AGENT, PATCH, VIEW_FINDER, &MotorConfig::default());
    for _ in 0..100 {
        match procedure.next(&obs).expect("positioning succeeds") {
            Positioning::Done => return obs,
            Positioning::Act(actions) => obs = env.step(&actions).unwrap(),
        }
    }
    panic!("positioning did not finish in 100 steps");
}

/// Supervised spiral-scan learning of `object` at `rotations` (ALGORITHM.md 8.5), the
/// loop of `episode::training_episode` for the distant agent.
fn learn(env: &mut MujocoEnv, object: &str, rotations: &[[f64; 3]]) -> ModelStore {
    let mut store = ModelStore::new();
    let mut learner = Learner::new(LearnerConfig::default()).unwrap();
    for rotation in rotations {
        let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_distant(), 0).unwrap();
        let obs = env.reset(&placement(object, *rotation)).unwrap();
        let mut obs = position(env, obs);
        let mut scan = SpiralScan::new(AGENT, &MotorConfig::default());
        loop {
            learner
                .observe(&sm.step(image(&obs, PATCH), false))
                .unwrap();
            let Some(action) = scan.next_action() else {
                break;
            };
            obs = env.step(&[action]).unwrap();
        }
        let body_from_model = from_euler_xyz_deg(*rotation);
        learner.finish_episode(&mut store, object, &body_from_model, &object_position());
    }
    store
}

/// The interval `[min, max]` of `values`.
fn extent(values: impl Iterator<Item = f64>) -> [f64; 2] {
    values.fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
        [lo.min(v), hi.max(v)]
    })
}

/// The fraction of `face` that `part` overlaps.
fn overlap_fraction(face: [f64; 2], part: [f64; 2]) -> f64 {
    (part[1].min(face[1]) - part[0].max(face[0])).max(0.0) / (face[1] - face[0])
}

/// Whether the (start) view finder saw the object along `direction` (B) from its optical
/// centre; `false` outside its field.
fn finder_sees_object_along(finder: &CameraImage, direction: &Vec3) -> bool {
    let u = finder.body_from_camera.rotation.inverse() * direction;
    if u.z >= 0.0 {
        return false;
    }
    let f = finder.focal_px();
    // Inverse of `CameraImage::point_in_camera`'s pixel-centre mapping.
    let col = (u.x / -u.z * f + 0.5 * finder.width as f64).floor();
    let row = (-u.y / -u.z * f + 0.5 * finder.height as f64).floor();
    if !(0.0..finder.width as f64).contains(&col) || !(0.0..finder.height as f64).contains(&row) {
        return false;
    }
    finder.depth_m[finder.index(row as usize, col as usize)] < 1.0
}

/// Spiral scan (ALGORITHM.md 7.5) after GetGoodView on the YCB mug.
///
/// The scan's 308 views all come from the start pose's optical centre (the distant agent
/// only rotates) and span -40..45 degrees in pitch and yaw, the view finder's +-45 degree
/// field, so the view finder's image at the start pose shows everything the scan can see:
/// that image's on-object pixels are the "visible face". GetGoodView stops approaching
/// once half the view finder is on the object, so up to half of the scan's directions
/// miss the object by design (ALGORITHM.md 7.3, 7.5: "There is no undo when off the
/// object"); issue 5's "on the object for 90% of its steps" is therefore measured over
/// the steps that aim at the visible face, and the overall fraction against the 50 % that
/// GetGoodView guarantees.
#[test]
fn spiral_scan_stays_on_the_visible_face_of_a_ycb_mug_and_covers_it() {
    let mut env = new_env(EnvConfig::distant(ycb(), env_mujoco::default_cache_dir()));
    let obs = env.reset(&placement("mug", [0.0; 3])).unwrap();
    let mut obs = position(&mut env, obs);
    let start_finder = image(&obs, VIEW_FINDER).clone();
    let centre = start_finder.body_from_camera.translation.vector;
    let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_distant(), 0).unwrap();
    let mut learner = Learner::new(LearnerConfig::default()).unwrap();
    let mut scan = SpiralScan::new(AGENT, &MotorConfig::default());
    let (mut steps, mut on, mut aimed, mut aimed_on, mut agree) = (0, 0, 0, 0, 0);
    loop {
        let patch = image(&obs, PATCH);
        assert!(
            (patch.body_from_camera.translation.vector - centre).norm() < 1e-12,
            "the scan only rotates the sensor about a fixed point"
        );
        let (state, percept) = sm.step_with_percept(patch, false);
        learner.observe(&state).unwrap();
        let view = patch.body_from_camera.rotation * -Vec3::z();
        let predicted = finder_sees_object_along(&start_finder, &view);
        steps += 1;
        on += usize::from(percept.on_object);
        aimed += usize::from(predicted);
        aimed_on += usize::from(predicted && percept.on_object);
        agree += usize::from(predicted == percept.on_object);
        let Some(action) = scan.next_action() else {
            break;
        };
        obs = env.step(&[action]).unwrap();
    }
    assert_eq!(
        steps, 308,
        "ALGORITHM.md 7.5: 307 actions, 308 observations"
    );

    let mut store = ModelStore::new();
    learner.finish_episode(
        &mut store,
        "mug",
        &from_euler_xyz_deg([0.0; 3]),
        &object_position(),
    );
    // Identity rotation with p0 = p_obj: model-frame locations are body-frame locations.
    let learned: Vec<Vec3> = store.models()[0]
        .locations()
        .iter()
        .map(|p| Vec3::from(*p))
        .collect();
    let face: Vec<Vec3> = (0..start_finder.height)
        .flat_map(|r| (0..start_finder.width).map(move |c| (r, c)))
        .filter(|&(r, c)| start_finder.depth_m[start_finder.index(r, c)] < 1.0)
        .map(|(r, c)| start_finder.point_in_body(r, c))
        .collect();
    // Project on the plane perpendicular to the start view: the camera's x and y axes.
    let rotation = start_finder.body_from_camera.rotation;
    let (u, v) = (rotation * Vec3::x(), rotation * Vec3::y());
    let coverage = [u, v].map(|axis| {
        overlap_fraction(
            extent(face.iter().map(|p| p.dot(&axis))),
            extent(learned.iter().map(|p| p.dot(&axis))),
        )
    });
    let on_fraction = on as f64 / steps as f64;
    let aimed_on_fraction = aimed_on as f64 / aimed as f64;
    let agreement = agree as f64 / steps as f64;
    eprintln!(
        "spiral scan on the YCB mug: on the object {on}/{steps} = {on_fraction:.3}; \
         on the object for {aimed_on}/{aimed} = {aimed_on_fraction:.3} of the steps aimed \
         at the visible face; agreement with the start view {agreement:.3}; learned \
         {} points spanning {:.3} x {:.3} of the face's bounding box (area {:.3})",
        learned.len(),
        coverage[0],
        coverage[1],
        coverage[0] * coverage[1]
    );
    // Only the silhouette's boundary pixels (1.4 degrees wide) can disagree.
    assert!(agreement >= 0.95, "agreement {agreement}");
    assert!(aimed_on_fraction >= 0.9, "aimed on {aimed_on_fraction}");
    // GetGoodView leaves >= 50 % of the view finder on the (centred) object; the scan's
    // uniform angular grid weights the centre of the field more than the pixel grid.
    assert!(on_fraction >= 0.5, "on the object {on_fraction}");
    assert!(
        coverage.iter().all(|&c| c >= 0.7) && coverage[0] * coverage[1] >= 0.7,
        "coverage {coverage:?}"
    );
}

/// The informed random walk (ALGORITHM.md 7.4a): after every off-object step the undo
/// puts the patch back where it was, on the object.
#[test]
fn random_walk_never_stays_off_a_ycb_mug_for_more_than_one_step() {
    let mut env = new_env(EnvConfig::distant(ycb(), env_mujoco::default_cache_dir()));
    let obs = env.reset(&placement("mug", [0.0; 3])).unwrap();
    let mut obs = position(&mut env, obs);
    let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_distant(), 0).unwrap();
    let mut walk = RandomWalk::new(AGENT, &MotorConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut run, mut longest, mut off) = (0usize, 0usize, 0usize);
    for _ in 0..300 {
        let (_, percept) = sm.step_with_percept(image(&obs, PATCH), false);
        if percept.on_object {
            run = 0;
        } else {
            run += 1;
            off += 1;
        }
        longest = longest.max(run);
        obs = env.step(&walk.next(percept.on_object, &mut rng)).unwrap();
    }
    eprintln!("random walk on the YCB mug: {off}/300 steps off the object, longest run {longest}");
    // 300 steps of 5 degrees seen from ~4 cm wander ~sqrt(300) * 5 = 87 degrees: the walk
    // must have reached the silhouette, so the undo path was exercised.
    assert!(off >= 1, "the walk never left the object");
    assert!(longest <= 1, "{longest} consecutive steps off the object");
}

/// Monty HEAD's salience saccades (ALGORITHM.md 7.4b) on the YCB mug: each saccade puts
/// the patch centre on the view-finder pixel it chose (or, for a few goals on the
/// silhouette, just beside the object), and the inhibition of return
/// spreads the sensed points over the visible face far more than the random walk does in
/// as many steps.
#[test]
fn salience_saccades_land_on_their_goal_and_spread_over_a_ycb_mug() {
    let mut env = new_env(EnvConfig::distant(ycb(), env_mujoco::default_cache_dir()));
    let start = env.reset(&placement("mug", [0.0; 3])).unwrap();
    let start = position(&mut env, start);
    let steps = 40;
    let centre_point = |obs: &Observation| {
        let patch = image(obs, PATCH);
        (centre_depth_m(patch) < 1.0)
            .then(|| patch.point_in_body(patch.height / 2, patch.width / 2))
    };
    // Saccades.
    let mut obs = start.clone();
    let mut saccades = SalienceSaccades::new(&SalienceConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut sacc_points, mut misses, mut off) = (Vec::new(), Vec::new(), 0usize);
    for _ in 0..steps {
        let goal = saccades
            .goal(image(&obs, VIEW_FINDER), &mut rng)
            .expect("the view finder sees the mug");
        let actions = look_at(&obs.agent, VIEW_FINDER, &goal, 90.0).unwrap();
        obs = env.step(&actions).unwrap();
        // A goal on the silhouette can be missed by the half-pixel offset below.
        let Some(landed) = centre_point(&obs) else {
            off += 1;
            continue;
        };
        misses.push((landed - goal).norm());
        sacc_points.push(landed);
    }
    // The random walk from the same start.
    let mut obs = start;
    let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_distant(), 0).unwrap();
    let mut walk = RandomWalk::new(AGENT, &MotorConfig::default());
    let mut walk_points = Vec::new();
    for _ in 0..steps {
        let (_, percept) = sm.step_with_percept(image(&obs, PATCH), false);
        obs = env.step(&walk.next(percept.on_object, &mut rng)).unwrap();
        walk_points.extend(centre_point(&obs));
    }
    let spread = |points: &[Vec3]| {
        let mean = points.iter().sum::<Vec3>() / points.len() as f64;
        (points
            .iter()
            .map(|p| (p - mean).norm_squared())
            .sum::<f64>()
            / points.len() as f64)
            .sqrt()
    };
    let (s_sacc, s_walk) = (spread(&sacc_points), spread(&walk_points));
    // Consecutive saccades avoid the 2 cm around the recent centres.
    let near_repeats = sacc_points
        .windows(2)
        .filter(|w| (w[1] - w[0]).norm() < 0.01)
        .count();
    misses.sort_by(f64::total_cmp);
    let (median_miss, worst_miss) = (misses[misses.len() / 2], misses[misses.len() - 1]);
    eprintln!(
        "saccades on the YCB mug: {off} of {steps} off the object, landing miss median {:.2} mm, worst {:.2} mm, rms spread {:.1} mm (random walk {:.1} mm), {near_repeats} steps under 1 cm",
        median_miss * 1e3,
        worst_miss * 1e3,
        s_sacc * 1e3,
        s_walk * 1e3
    );
    // The patch's centre pixel looks half a pixel (0.09 degrees) off the axis that was
    // turned onto the goal, which moves the sensed point by a few tenths of a millimetre,
    // more on surfaces seen at a grazing angle.
    // Seeds 11 to 15 leave it 0 to 3 times in 40 (goals at the rim and the handle's edge).
    assert!(
        off <= steps / 10,
        "{off} of {steps} saccades left the object"
    );
    assert!(median_miss < 0.001, "median miss {median_miss} m");
    assert!(worst_miss < 0.005, "missed a goal by {worst_miss} m");
    assert!(s_sacc > 2.0 * s_walk, "spread {s_sacc} vs {s_walk}");
    assert!(
        near_repeats <= 2,
        "{near_repeats} saccades stayed within 1 cm"
    );
}

/// One step of a surface-agent run.
#[derive(Debug)]
struct SurfaceStep {
    /// Whether this observation was offered to the LM (it followed an OrientVertical).
    offered: bool,
    percept: Percept,
    state: State,
    /// The patch's centre-pixel depth.
    centre_depth_m: f64,
    actions: Vec<Action>,
}

/// The surface agent's loop of `episode::training_episode`: `steps` observations of
/// `placement`.
fn surface_run(
    env: &mut MujocoEnv,
    placement: &ObjectPlacement,
    steps: usize,
    seed: u64,
) -> Vec<SurfaceStep> {
    let mut obs = env.reset(placement).unwrap();
    let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_surface(), seed).unwrap();
    let mut policy = SurfacePolicy::new(AGENT, &MotorConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // ALGORITHM.md 7.6.1: the first observation is motor-only.
    let mut motor_only = true;
    let mut run = Vec::with_capacity(steps);
    for _ in 0..steps {
        let (state, percept) = sm.step_with_percept(image(&obs, PATCH), motor_only);
        let (finder, patch) = (image(&obs, VIEW_FINDER), image(&obs, PATCH));
        let reading = percept.reading();
        let input = PolicyInput {
            percept: &reading,
            state: &state,
            agent: &obs.agent,
            view_finder: Some(ViewFinderReading {
                centre_depth_m: centre_depth_m(finder),
                offset_z_m: (patch.body_from_camera.inverse() * finder.body_from_camera)
                    .translation
                    .vector
                    .z,
            }),
        };
        let decision = policy.next(&input, &mut rng);
        let centre_depth_m = centre_depth_m(patch);
        obs = env.step(&decision.actions).unwrap();
        run.push(SurfaceStep {
            offered: !motor_only,
            percept,
            state,
            centre_depth_m,
            actions: decision.actions,
        });
        motor_only = decision.motor_only;
    }
    run
}

/// The surface agent (ALGORITHM.md 7.6) on the built-in can (6.7 x 10.1 cm, like YCB's
/// tomato soup can) from its start pose 10 cm in front of the can's side: on the
/// LM-offered steps (those after an OrientVertical) the nearest patch point is 2.5 +- 1 cm
/// away, and the sensed normals show both the side and the top.
///
/// From the side the policy follows the minimum-curvature direction, the can's axis
/// (7.6.2), up or down; going up it crosses the 3 mm rounded rim onto the lid.
#[test]
fn surface_agent_keeps_its_distance_and_visits_side_and_top_of_a_can() {
    let mut env = new_env(EnvConfig::surface(
        ObjectSource::Builtin,
        env_mujoco::default_cache_dir(),
    ));
    let bbox = object_assets::builtin_mesh("can").unwrap().bbox().unwrap();
    let top_y = bbox.max[1];
    let run = surface_run(&mut env, &placement("can", [0.0; 3]), 200, 0);
    let (cos30, sin30) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let (mut top, mut side, mut first_top) = (0usize, 0usize, None);
    let (mut min_depths, mut centre_depths) = (Vec::new(), Vec::new());
    let offered: Vec<&SurfaceStep> = run.iter().filter(|s| s.offered).collect();
    for (i, step) in offered.iter().enumerate() {
        if let Some((min, _)) = step.percept.min_mean_depth_m {
            min_depths.push(min);
        }
        if step.percept.on_object {
            centre_depths.push(step.centre_depth_m);
        }
        let (Some(location), Some(pose)) = (
            step.state.location,
            step.state.morphological_features.pose_vectors,
        ) else {
            continue;
        };
        // The can stands unrotated: model frame = B - p_obj, axis = y.
        let in_model = location - object_position();
        let along_axis = pose.normal.y;
        if along_axis > cos30 && in_model.y > top_y - 0.005 {
            top += 1;
            first_top.get_or_insert(i);
        }
        if along_axis.abs() < sin30 {
            side += 1;
        }
    }
    let [lo, hi] = extent(min_depths.iter().copied());
    let mean = min_depths.iter().sum::<f64>() / min_depths.len() as f64;
    let [centre_lo, centre_hi] = extent(centre_depths.iter().copied());
    eprintln!(
        "surface agent on the can: {} offered of 200 steps; nearest point {lo:.4}..{hi:.4} m \
         (mean {mean:.4}); centre depth {centre_lo:.4}..{centre_hi:.4} m on {} steps with \
         the centre on the object; top {top} (first at offered step {first_top:?}), side {side}",
        offered.len(),
        centre_depths.len()
    );
    // A 4-step cycle offers a quarter of the steps (3-step cycles and the first
    // touch_object move shift this by a few).
    assert!(
        (40..=70).contains(&offered.len()),
        "{} offered steps",
        offered.len()
    );
    assert_eq!(
        min_depths.len(),
        offered.len(),
        "every offered step sees the can"
    );
    assert!(
        lo >= 0.015 && hi <= 0.035,
        "distance to the surface {lo}..{hi} m, expected 0.025 +- 0.01"
    );
    assert!(top >= 1 && side >= 1, "top {top}, side {side}");
}

/// Seeded randomness (issue 5): the same seed gives the same surface path, another seed
/// another one.
#[test]
fn surface_agent_path_is_determined_by_its_seed() {
    let mut env = new_env(EnvConfig::surface(
        ObjectSource::Builtin,
        env_mujoco::default_cache_dir(),
    ));
    let can = placement("can", [0.0; 3]);
    let actions = |run: Vec<SurfaceStep>| -> Vec<Action> {
        run.into_iter().flat_map(|s| s.actions).collect()
    };
    let a = actions(surface_run(&mut env, &can, 120, 7));
    let b = actions(surface_run(&mut env, &can, 120, 7));
    let c = actions(surface_run(&mut env, &can, 120, 8));
    assert_eq!(a, b);
    assert_ne!(a, c);
}

/// The built-in mug's handle centre in its model frame: the centroid of the mesh vertices
/// outside the body's cylinder (the body is a solid of revolution of radius `r` about a
/// vertical axis; the handle is the only part beyond it).
fn mug_handle_centre() -> Vec3 {
    let mesh = object_assets::builtin_mesh("mug").expect("a built-in mug");
    let bbox = mesh.bbox().expect("a non-empty mesh");
    // The handle lies in the z = 0 plane, so the z extent is the body's diameter; the
    // body's far side (min x) is opposite the handle.
    let radius = bbox.max[2];
    let axis_x = bbox.min[0] + radius;
    let handle: Vec<Vec3> = mesh
        .positions
        .iter()
        .filter(|p| (p[0] - axis_x).hypot(p[2]) > radius + 1e-3)
        .map(|p| Vec3::from(*p))
        .collect();
    assert!(
        handle.len() > 100,
        "the handle has {} vertices",
        handle.len()
    );
    handle.iter().sum::<Vec3>() / handle.len() as f64
}

/// A cup shaped like the built-in cup but coloured like the mug: the two objects then
/// differ in shape only (size, taper and the handle), not in colour.
fn red_cup(cache: &Path) -> ObjectAsset {
    let mug = object_assets::builtin_object(cache, "mug").unwrap();
    let cup = object_assets::builtin_object(cache, "cup").unwrap();
    ObjectAsset {
        name: "red_cup".into(),
        rgba: mug.rgba,
        source_digest: format!("{}-coloured-like-the-mug", cup.source_digest),
        ..cup
    }
}

/// The hypothesis-testing policy (ALGORITHM.md 6.3 to 6.6) on a mug whose handle the LM
/// has not seen.
///
/// The LM knows the built-in mug and a red cup. The real mug stands with its handle at
/// the back, and the distant agent scans its front, so the LM sees only the body: the mug
/// and the cup both explain it (the cup a little worse: its curvature differs), and the
/// mug's azimuth about its axis is undetermined. The first goal (the 11th feature step,
/// 6.3 condition 7) is an object-mode test of mug against cup, and its target must lie on
/// the handle, the part of the mug farthest from any part of the cup.
///
/// Executing it: the body observations hold at every azimuth of the mug, so the test
/// turns the real mug to the azimuth the top hypothesis holds (placing it at the MLH's
/// pose) before the jump; then the jump lands on the handle, which the mug hypothesis
/// explains and the cup cannot (its nearest surface is > 2 cm away, 4.3: -1), so the
/// evidence gap between the two hypotheses grows by at least one step's worth.
#[test]
fn goal_targets_the_mug_handle_and_the_jump_separates_mug_from_cup() {
    let cache = env_mujoco::default_cache_dir();
    let mut env = new_env(EnvConfig::distant(ObjectSource::Builtin, &cache));
    env.add_object(red_cup(&cache));
    let sides = &TRAINING_ROTATIONS_EULER_XYZ_DEG[..4];
    let mut store = learn(&mut env, "mug", sides);
    store.insert(learn(&mut env, "red_cup", sides).models()[0].clone());
    let store = Arc::new(store);

    // Handle towards -x rotated by 120 degrees about y: at the back left, hidden behind
    // the body from the agent's side (+z). Not a training rotation.
    let obs = env.reset(&placement("mug", [0.0, 120.0, 0.0])).unwrap();
    let mut obs = position(&mut env, obs);
    let mut lm = LearningModule::new(LmConfig::default(), store.clone()).unwrap();
    let mut gsg = GoalStateGenerator::new(GsgConfig::default(), lm.config().x_percent_threshold);
    let mut sm = SensorModule::new(
        PATCH,
        SensorModuleConfig::paper_eval_distant().without_noise(),
        1,
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut scan = SpiralScan::new(AGENT, &MotorConfig::default());
    let (proposal, sensed) = loop {
        let state = sm.step(image(&obs, PATCH), false);
        if state.pass_message && lm.update(&state).unwrap().processed {
            let sensed = state.location.expect("a processed State has a location");
            if let Some(p) = gsg.step(&lm, &sensed, &mut rng) {
                break (p, sensed);
            }
        }
        let action = scan.next_action().expect("a goal before the scan ends");
        obs = env.step(&[action]).unwrap();
    };
    let mlh = lm.mlh().unwrap().clone();
    let (top, top_evidence) = lm.hypotheses(0).best().unwrap();
    let (second, second_evidence) = lm.hypotheses(1).best().unwrap();
    let handle = mug_handle_centre();
    let target = proposal.target_in_model - object_position();
    let handle_distance = (target - handle).norm();
    eprintln!(
        "GSG: {:?} goal on feature step {}, MLH {} ({top_evidence:.3}) vs red_cup \
         ({second_evidence:.3}); target {:?} in the mug's frame, {handle_distance:.4} m from \
         the handle centre {:?}",
        proposal.mode,
        lm.lm_steps(),
        mlh.object,
        target.as_slice(),
        handle.as_slice()
    );
    assert_eq!(proposal.mode, TestMode::Object);
    assert_eq!(mlh.object, "mug");
    assert_eq!(
        proposal.goal.info.hypothesis_to_test.as_deref(),
        Some("red_cup")
    );
    assert!(
        handle_distance < 0.03,
        "target {handle_distance} m from the handle"
    );

    // The world the top hypothesis holds: x_B = R (x_M - x_mlh) + sensed, with model
    // coordinates offset by p0 = p_obj.
    let r = mlh.body_from_model;
    let at_mlh = ObjectPlacement {
        object: "mug".into(),
        body_from_model: transform(r, sensed + r * (object_position() - mlh.location)),
    };
    env.reset(&at_mlh).unwrap();
    let jump = jump_actions(AGENT, &proposal.goal).expect("a goal with location and direction");
    let obs = env.step(&jump).unwrap();
    assert!(
        jump_succeeded(image(&obs, VIEW_FINDER)),
        "the jump lands on the mug"
    );
    // The paper's loop (ALGORITHM.md 7.7) re-positions after a successful jump.
    let obs = position(&mut env, obs);
    let gap = |lm: &LearningModule| {
        lm.hypotheses(0).evidence()[top] - lm.hypotheses(1).evidence()[second]
    };
    let before = gap(&lm);
    let state = sm.step(image(&obs, PATCH), false);
    let landed = state.location.unwrap();
    assert!(lm.update(&state).unwrap().processed);
    let after = gap(&lm);
    eprintln!(
        "jump: landed {:.4} m from the proposed surface point; evidence gap mug - cup \
         {before:.3} -> {after:.3}",
        (landed - proposal.target_in_body).norm()
    );
    assert!(
        (landed - proposal.target_in_body).norm() < 0.01,
        "the patch sees the proposed point"
    );
    // 4.3: the mug hypothesis gains >= 0 on its own handle, the cup's gets -1.
    assert!(after - before >= 1.0, "gap {before} -> {after}");
}

/// ALGORITHM.md 6.8 and 7.7: a jump whose view finder sees nothing is undone, and the
/// undo restores the agent's pose and sensor pitch, so the next image is the one before.
#[test]
fn failed_jump_restores_the_previous_pose_and_view() {
    let mut env = new_env(EnvConfig::distant(ycb(), env_mujoco::default_cache_dir()));
    let obs = env.reset(&placement("mug", [0.0; 3])).unwrap();
    let mut obs = position(&mut env, obs);
    // Walk a little so that yaw and pitch are both non-zero.
    let mut walk = RandomWalk::new(AGENT, &MotorConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut sm = SensorModule::new(PATCH, SensorModuleConfig::training_distant(), 0).unwrap();
    for _ in 0..25 {
        let (_, percept) = sm.step_with_percept(image(&obs, PATCH), false);
        obs = env.step(&walk.next(percept.on_object, &mut rng)).unwrap();
    }
    let previous = env.agent_state();
    assert!(
        previous.sensor_pitch_rad.abs() > 1e-3,
        "the walk pitched the sensor"
    );
    assert!(
        previous.body_from_agent.rotation.angle() > 1e-3,
        "the walk turned the agent"
    );
    // A goal 30 cm beyond the agent, looking away from the object (along +z).
    let goal = GoalState {
        location: Some(previous.body_from_agent.translation.vector + Vec3::new(0.0, 0.0, 0.3)),
        pose_vectors: [Some(Vec3::z()), None, None],
        confidence: 1.0,
        sender_id: "LM_0".into(),
        sender_type: SenderType::GoalStateGenerator,
        info: GoalInfo::default(),
    };
    let jumped = env.step(&jump_actions(AGENT, &goal).unwrap()).unwrap();
    assert!(
        !jump_succeeded(image(&jumped, VIEW_FINDER)),
        "nothing to see"
    );
    assert!(
        (jumped.agent.body_from_agent.translation.vector
            - previous.body_from_agent.translation.vector)
            .norm()
            > 0.29,
        "the jump moved the agent"
    );
    let restored = env.step(&undo_actions(&previous)).unwrap();
    let now = env.agent_state();
    let position_error = (now.body_from_agent.translation.vector
        - previous.body_from_agent.translation.vector)
        .norm();
    let rotation_error = now
        .body_from_agent
        .rotation
        .angle_to(&previous.body_from_agent.rotation);
    let pitch_error = (now.sensor_pitch_rad - previous.sensor_pitch_rad).abs();
    eprintln!(
        "failed jump undone: position error {position_error:e} m, rotation error \
         {rotation_error:e} rad, pitch error {pitch_error:e} rad"
    );
    assert_eq!(position_error, 0.0);
    assert!(rotation_error < 1e-12 && pitch_error < 1e-12);
    for (a, b) in restored.images.iter().zip(&obs.images) {
        assert_eq!(
            a.rgb, b.rgb,
            "{}: colour differs after the undo",
            a.sensor_id
        );
        assert_eq!(
            a.depth_m, b.depth_m,
            "{}: depth differs after the undo",
            a.sensor_id
        );
    }
}
