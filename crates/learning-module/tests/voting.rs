//! Issue 8 "Must be true when done", on synthetic objects (no renderer): two LMs whose
//! patches see different parts of one object converge faster with votes; votes respect
//! the displacement between the sensors; serial and parallel LM updates agree bit for
//! bit.

mod support;

use std::sync::Arc;

use cmp_messages::geometry::{geodesic_angle, sample_uniform_rotation, Rot3};
use cmp_messages::{State, Vec3};
use learning_module::hypotheses::to_matrix;
use learning_module::outcome::{episode_performance, Performance};
use learning_module::voting::{apply_votes, build_vote, VoteDisplacement, VotingConfig, VotingLms};
use learning_module::{LearningModule, LmConfig, ModelStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::*;

/// The fixed offset of patch 1 from patch 0 in the body frame (7.1: 1 cm apart).
const PATCH_OFFSET_M: [f64; 3] = [0.01, 0.0, 0.0];

fn memory(rng: &mut ChaCha8Rng) -> Arc<ModelStore> {
    three_object_memory(rng)
}

/// An LM config whose earliest match comes after 5 processed steps, so that the speed
/// of convergence (not `min_eval_steps` = 20) decides the step count.
fn lm_config() -> LmConfig {
    let mut c = LmConfig::default();
    c.terminal.min_eval_steps = 5;
    c
}

/// The two patches' paths: patch 0 walks the surface; patch 1 sees, at each step, the
/// surface point nearest to patch 0's point plus the fixed body-frame offset.
fn two_patch_path(
    cloud: &[SurfacePoint],
    body_from_model: &Rot3,
    steps: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<[SurfacePoint; 2]> {
    let offset_in_model = body_from_model.inverse() * Vec3::from(PATCH_OFFSET_M);
    surface_walk(cloud, steps, rng)
        .into_iter()
        .map(|p0| {
            let p1 = *nearest_point(cloud, p0.location + offset_in_model);
            [p0, p1]
        })
        .collect()
}

fn states(
    step: &[SurfacePoint; 2],
    body_from_model: &Rot3,
    noise: Noise,
    rng: &mut ChaCha8Rng,
) -> Vec<State> {
    step.iter()
        .enumerate()
        .map(|(i, p)| {
            let mut s = state_of(p, body_from_model, &object_position());
            s.sender_id = format!("patch_{i}");
            noise.apply(&mut s, rng);
            s
        })
        .collect()
}

struct EpisodeEnd {
    steps: usize,
    outcome: Performance,
    error_deg: f64,
}

fn run_episode(
    lms: &mut VotingLms,
    path: &[[SurfacePoint; 2]],
    body_from_model: &Rot3,
    target: &str,
    noise: Noise,
    rng: &mut ChaCha8Rng,
) -> EpisodeEnd {
    lms.reset();
    let mut steps = path.len();
    for (t, step) in path.iter().enumerate() {
        if lms
            .step(&states(step, body_from_model, noise, rng))
            .unwrap()
            .done
        {
            steps = t + 1;
            break;
        }
    }
    let detections = lms.time_out();
    let refs: Vec<_> = detections.iter().collect();
    let (best, outcome) = episode_performance(&refs, target).unwrap();
    let error_deg = detections[best]
        .rotation_error(body_from_model)
        .map_or(180.0, f64::to_degrees);
    EpisodeEnd {
        steps,
        outcome,
        error_deg,
    }
}

fn two_lms(store: &Arc<ModelStore>, voting: VotingConfig) -> VotingLms {
    let lms = (0..2)
        .map(|_| LearningModule::new(lm_config(), store.clone()).unwrap())
        .collect();
    VotingLms::new(lms, voting).unwrap()
}

#[test]
fn two_lms_converge_in_fewer_steps_with_votes() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let store = memory(&mut rng);
    let mut with_votes = two_lms(&store, VotingConfig::default());
    let mut without = two_lms(&store, VotingConfig::no_votes(2));
    let noise = Noise {
        location_m: 0.002,
        pose_deg: 10.0,
    };
    let (mut total_with, mut total_without) = (0, 0);
    for object in [
        mug(),
        rounded_box(),
        mug(),
        rounded_box(),
        mug(),
        rounded_box(),
    ] {
        let cloud = object.sample(20_000, &mut rng);
        let body_from_model = sample_uniform_rotation(&mut rng);
        let path = two_patch_path(&cloud, &body_from_model, 80, &mut rng);
        let seed = rng.gen_seed();
        let a = run_episode(
            &mut with_votes,
            &path,
            &body_from_model,
            &object.name,
            noise,
            &mut ChaCha8Rng::seed_from_u64(seed),
        );
        let b = run_episode(
            &mut without,
            &path,
            &body_from_model,
            &object.name,
            noise,
            &mut ChaCha8Rng::seed_from_u64(seed),
        );
        eprintln!(
            "{}: with votes {:?} after {} steps ({:.1} deg); without {:?} after {} steps ({:.1} deg)",
            object.name, a.outcome, a.steps, a.error_deg, b.outcome, b.steps, b.error_deg
        );
        assert_eq!(a.outcome, Performance::Correct, "{}", object.name);
        // The default updater keeps the rotations of the first observation (4.1), so
        // the error is that observation's pose noise: 10 degrees per Euler axis, about
        // 17 degrees typical, rarely above 35.
        assert!(a.error_deg < 35.0, "{}: {} deg", object.name, a.error_deg);
        assert!(
            a.steps <= b.steps,
            "{}: {} > {}",
            object.name,
            a.steps,
            b.steps
        );
        total_with += a.steps;
        total_without += b.steps;
    }
    eprintln!("total steps: {total_with} with votes, {total_without} without");
    assert!(total_with < total_without);
}

trait GenSeed {
    fn gen_seed(&mut self) -> u64;
}

impl GenSeed for ChaCha8Rng {
    fn gen_seed(&mut self) -> u64 {
        rand::Rng::gen(self)
    }
}

/// Evidence votes add to the receiver's hypotheses near the truth: location within
/// 5 mm of the receiver's true model point and rotation within 15 degrees.
fn gain_near_truth(
    receiver: &LearningModule,
    object_index: usize,
    added: &[f64],
    true_location: &Vec3,
    body_from_model: &Rot3,
) -> (f64, usize) {
    let h = receiver.hypotheses(object_index);
    let near: Vec<usize> = (0..h.len())
        .filter(|&k| {
            let r = Rot3::from_matrix_unchecked(to_matrix(&h.rotations()[k]).transpose());
            (Vec3::from(h.locations()[k]) - true_location).norm() < 0.005
                && geodesic_angle(&r, body_from_model).to_degrees() < 15.0
        })
        .collect();
    let total = near.iter().map(|&k| added[k]).sum::<f64>();
    (total, near.len())
}

#[test]
fn votes_respect_the_displacement_between_sensors() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let store = memory(&mut rng);
    let mut config = lm_config();
    config.terminal.min_eval_steps = 1000;
    config.terminal.max_eval_steps = 1001;
    let object = mug();
    let m = store.object_ids().position(|id| id == object.name).unwrap();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let path = two_patch_path(&cloud, &body_from_model, 16, &mut rng);
    let mut lms: Vec<LearningModule> = (0..2)
        .map(|_| LearningModule::new(config.clone(), store.clone()).unwrap())
        .collect();
    let shift = Vec3::new(0.0, 0.05, 0.0);
    let (mut gain_true, mut gain_shifted, mut hypotheses_near) = (0.0, 0.0, 0);
    for (t, step) in path.iter().enumerate() {
        let states = states(step, &body_from_model, Noise::NONE, &mut rng);
        let results: Vec<_> = lms
            .iter_mut()
            .zip(&states)
            .map(|(lm, s)| lm.update(s).unwrap())
            .collect();
        let vote = build_vote(&lms[0], "LM_0", &states[0], &results[0]).unwrap();
        let receiver_location = states[1].location.unwrap();
        if t >= 3 && t % 3 == 0 {
            for (shifted, total) in [(false, &mut gain_true), (true, &mut gain_shifted)] {
                let mut receiver = lms[1].clone();
                let location = receiver_location + if shifted { shift } else { Vec3::zeros() };
                let gain = apply_votes(
                    &mut receiver,
                    &location,
                    &[&vote],
                    VoteDisplacement::Consistent,
                );
                let (g, n) = gain_near_truth(
                    &receiver,
                    m,
                    &gain.added[m],
                    &(step[1].location + object_position()),
                    &body_from_model,
                );
                eprintln!("step {t}: shifted {shifted}: {g:.3} over {n} hypotheses near the truth");
                *total += g;
                hypotheses_near = hypotheses_near.max(n);
            }
        }
        apply_votes(
            &mut lms[1],
            &receiver_location,
            &[&vote],
            VoteDisplacement::Consistent,
        );
    }
    eprintln!(
        "gain near truth: true displacement {gain_true:.3}, shifted by 5 cm {gain_shifted:.3}"
    );
    assert!(hypotheses_near > 0, "no hypothesis near the truth");
    // Each vote adds vote_weight * confidence, confidence > 0.8: the true displacement
    // must reach the true hypotheses on (nearly) every checked step; 5 cm is five times
    // max_match_distance, so a shifted vote lands on them only by accident.
    assert!(gain_true > 0.8 * 3.0, "{gain_true}");
    assert!(
        gain_shifted < 0.5 * gain_true,
        "{gain_shifted} vs {gain_true}"
    );
}

#[test]
fn serial_and_parallel_updates_agree_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(50);
    let store = memory(&mut rng);
    let mut config = lm_config();
    config.terminal.min_eval_steps = 1000;
    config.terminal.max_eval_steps = 1001;
    let object = rounded_box();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let path = two_patch_path(&cloud, &body_from_model, 50, &mut rng);
    let noise = Noise {
        location_m: 0.001,
        pose_deg: 2.0,
    };
    let mut runs = Vec::new();
    for parallel in [false, true] {
        let lms = (0..2)
            .map(|_| LearningModule::new(config.clone(), store.clone()).unwrap())
            .collect();
        let mut lms = VotingLms::new(lms, VotingConfig::default()).unwrap();
        lms.set_parallel(parallel);
        let mut noise_rng = ChaCha8Rng::seed_from_u64(7);
        let mut sent = 0;
        for step in &path {
            let s = lms
                .step(&states(step, &body_from_model, noise, &mut noise_rng))
                .unwrap();
            sent += s.votes_sent.iter().sum::<usize>();
        }
        assert!(sent > 0, "no votes were sent");
        let evidence: Vec<Vec<u64>> = lms.lms().iter().flat_map(evidence_bits).collect();
        runs.push(evidence);
    }
    assert_eq!(runs[0], runs[1]);
}

/// ALGORITHM.md 4.4 / 5.4: the minimum-step rule counts the episode's matching steps
/// (Monty's `matching_steps`), not each LM's own, and every LM's state is updated on
/// every checked step. LM 1 receives nothing for the first 10 steps; with the default
/// `min_eval_steps` (20) and both LMs required to match, the episode still ends before
/// LM 1 has 21 processed steps of its own.
#[test]
fn the_minimum_step_rule_counts_the_episode_steps_not_each_lms() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let store = memory(&mut rng);
    let config = LmConfig::default();
    assert_eq!(config.terminal.min_eval_steps, 20);
    let lms = (0..2)
        .map(|_| LearningModule::new(config.clone(), store.clone()).unwrap())
        .collect();
    let mut lms = VotingLms::new(lms, VotingConfig::default()).unwrap();
    let object = mug();
    let cloud = object.sample(20_000, &mut rng);
    let body_from_model = sample_uniform_rotation(&mut rng);
    let path = two_patch_path(&cloud, &body_from_model, 80, &mut rng);
    let late = 10;
    let mut ended = None;
    for (t, step) in path.iter().enumerate() {
        let mut s = states(step, &body_from_model, Noise::NONE, &mut rng);
        if t < late {
            s[1].pass_message = false;
        }
        if lms.step(&s).unwrap().done {
            ended = Some(t + 1);
            break;
        }
    }
    let ended = ended.expect("the episode ended");
    let own_steps: Vec<usize> = lms.lms().iter().map(LearningModule::lm_steps).collect();
    eprintln!("ended after {ended} steps; LM steps {own_steps:?}");
    assert_eq!(lms.matching_steps(), ended);
    assert!(ended > 20, "no match before the 21st step: {ended}");
    assert!(
        own_steps[1] <= 20,
        "LM 1 had {} steps of its own",
        own_steps[1]
    );
    for d in lms.detections() {
        assert_eq!(d.terminal_state, learning_module::TerminalState::Match);
        assert_eq!(d.object.as_deref(), Some(object.name.as_str()));
    }
}
