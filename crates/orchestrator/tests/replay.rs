//! A stream written by a run and replayed gives the same outcomes as the run (issue 4),
//! for one LM and for several LMs that vote, and the report has the STREAM.md `--json`
//! shape.

// The learning module's synthetic objects and walks, shared with its own tests.
#[path = "../../learning-module/tests/support/synthetic.rs"]
mod synthetic;

use std::io::Write;
use std::sync::Arc;

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz, sample_uniform_rotation, Quat};
use cmp_messages::{Rot3, State, Vec3};
use learning_module::outcome::{episode_outcome, outcome_of};
use learning_module::voting::{VoteDisplacement, VotingConfig, VotingLms};
use learning_module::{
    Detection, Learner, LearnerConfig, LearningModule, LmConfig, ModelStore, TerminalConfig,
    TerminalState,
};
use orchestrator::replay::{self, header_config, voting_header_config, ReplayError, ReplayOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stream::{
    EpisodeEnd, EpisodeStart, GroundTruth, Header, Line, LmEntry, Mode, Outcome, Performance,
    Producer, StateLine, StreamReader, StreamWriter,
};
use synthetic::*;

/// The names of the three synthetic objects every stream here holds, in memory order.
fn object_names() -> Vec<String> {
    [mug(), rounded_box(), cylinder()]
        .iter()
        .map(|o| o.name.clone())
        .collect()
}

fn producer() -> Producer {
    Producer {
        name: "orchestrator replay tests".into(),
        version: "0".into(),
        git: None,
    }
}

/// The supervision of a train line showing `object` at `body_from_model`.
fn ground_truth(object: &str, body_from_model: &cmp_messages::Rot3) -> GroundTruth {
    GroundTruth {
        object: object.into(),
        rotation_quat_wxyz: quat_to_wxyz(&Quat::from_rotation_matrix(body_from_model)),
        position: object_position().into(),
    }
}

fn header(lms: usize, learner: &LearnerConfig, lm: &LmConfig) -> Line {
    Line::Header(Header::new(
        producer(),
        (0..lms)
            .map(|i| LmEntry {
                id: format!("LM_{i}"),
                sender: "patch".into(),
            })
            .collect(),
        header_config(learner, lm, &object_names()),
    ))
}

/// The start line of episode `episode`, showing `object` at `body_from_model`.
fn start(
    episode: usize,
    mode: Mode,
    epoch: usize,
    object: &SyntheticObject,
    body_from_model: &cmp_messages::Rot3,
) -> Line {
    Line::EpisodeStart(EpisodeStart {
        episode,
        mode,
        epoch,
        object: object.name.clone(),
        rotation_quat_wxyz: Some(quat_to_wxyz(&Quat::from_rotation_matrix(body_from_model))),
        rotation_euler_xyz_deg: None,
        position: object_position().into(),
        scale: Some(1.0),
    })
}

/// The end line of an episode without an outcome: a train episode, or an eval episode
/// the stream does not score.
fn unscored_end(episode: usize, mode: Mode, object: &str, timing: serde_json::Value) -> Line {
    Line::EpisodeEnd(EpisodeEnd {
        episode,
        mode,
        object: object.into(),
        outcome: None,
        per_lm: None,
        timing,
    })
}

/// The end line of a scored eval episode.
fn eval_end(episode: usize, object: &str, outcome: Outcome, per_lm: Option<Vec<Outcome>>) -> Line {
    Line::EpisodeEnd(EpisodeEnd {
        episode,
        mode: Mode::Eval,
        object: object.into(),
        outcome: Some(outcome),
        per_lm,
        timing: serde_json::json!({}),
    })
}

/// One train episode of [`write_training`].
struct TrainEpisode<'a> {
    episode: usize,
    object: &'a SyntheticObject,
    body_from_model: Rot3,
    /// The supervision of its State lines.
    gt: GroundTruth,
}

impl TrainEpisode<'_> {
    /// The State line of `state` sent to `lm` at `step`, with the supervision.
    fn state_line(&self, step: usize, lm: &str, state: &State) -> Line {
        Line::State(StateLine::from_state(
            self.episode,
            step,
            lm,
            state,
            Some(self.gt.clone()),
        ))
    }
}

/// The train episodes of a stream into `w`: per training rotation (two epochs) and
/// object, in order, the episode's start line, what `episode` writes and learns, and its
/// end line. Returns the number of episodes written.
fn write_training(
    w: &mut StreamWriter<Vec<u8>>,
    objects: &[SyntheticObject],
    mut episode: impl FnMut(&mut StreamWriter<Vec<u8>>, &TrainEpisode),
) -> usize {
    let mut next = 0;
    for (epoch, euler) in [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]].iter().enumerate() {
        let body_from_model = from_euler_xyz_deg(*euler);
        for object in objects {
            w.write(&start(next, Mode::Train, epoch, object, &body_from_model))
                .unwrap();
            let train = TrainEpisode {
                episode: next,
                object,
                body_from_model,
                gt: ground_truth(&object.name, &body_from_model),
            };
            episode(w, &train);
            let timing = serde_json::json!({"train_secs": 0.0});
            w.write(&unscored_end(next, Mode::Train, &object.name, timing))
                .unwrap();
            next += 1;
        }
    }
    next
}

/// The eval episodes of both producers, as (object, States): each of the three objects
/// for `steps` States, then the first again for `short` (too few to finish).
fn eval_plan(
    objects: &[SyntheticObject; 3],
    steps: usize,
    short: usize,
) -> [(&SyntheticObject, usize); 4] {
    [
        (&objects[0], steps),
        (&objects[1], steps),
        (&objects[2], steps),
        (&objects[0], short),
    ]
}

/// Runs a small experiment (train 3 objects, evaluate 4 episodes) and writes its stream.
/// Returns the stream text and the run's outcomes.
fn produce() -> (Vec<u8>, Vec<Outcome>) {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let objects = [mug(), rounded_box(), cylinder()];
    let learner_config = LearnerConfig::default();
    let lm_config = LmConfig::default();
    let mut w = StreamWriter::new(Vec::new());
    w.write(&header(1, &learner_config, &lm_config)).unwrap();
    let mut learner = Learner::new(learner_config.clone()).unwrap();
    let mut store = ModelStore::new();
    let first_eval = write_training(&mut w, &objects, |w, train| {
        let points = train.object.sample(600, &mut rng);
        learn_episode(
            &mut learner,
            &mut store,
            &train.object.name,
            &train.body_from_model,
            &points,
            |step, state| w.write(&train.state_line(step, "LM_0", state)).unwrap(),
        );
    });
    let mut lm = LearningModule::new(lm_config, Arc::new(store)).unwrap();
    let mut outcomes = Vec::new();
    // The last episode's walk is too short to finish: the stream runs out.
    for (epoch, (object, steps)) in eval_plan(&objects, 60, 12).into_iter().enumerate() {
        let episode = first_eval + epoch;
        let body_from_model = sample_uniform_rotation(&mut rng);
        w.write(&start(episode, Mode::Eval, epoch, object, &body_from_model))
            .unwrap();
        lm.reset();
        let cloud = object.sample(10_000, &mut rng);
        let mut env_steps = 0;
        for (step, p) in surface_walk(&cloud, steps, &mut rng).iter().enumerate() {
            let mut state = state_of(p, &body_from_model, &object_position());
            Noise {
                location_m: 0.002,
                pose_deg: 2.0,
            }
            .apply(&mut state, &mut rng);
            // Every fifth State is location-only (as after the SM's feature-change filter).
            state.process_features_in_lm = step % 5 != 4;
            w.write(&Line::State(StateLine::from_state(
                episode, step, "LM_0", &state, None,
            )))
            .unwrap();
            env_steps = step + 1;
            if lm.step(&state).unwrap().terminal_state.is_some() {
                break;
            }
        }
        let detection = lm.time_out().clone();
        let outcome = outcome_of(&detection, &object.name, Some(&body_from_model), env_steps);
        w.write(&eval_end(episode, &object.name, outcome.clone(), None))
            .unwrap();
        outcomes.push(outcome);
    }
    (w.finish().unwrap(), outcomes)
}

#[test]
fn replay_reproduces_the_run_that_wrote_the_stream() {
    let (bytes, outcomes) = produce();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.jsonl");
    std::fs::write(&path, &bytes).unwrap();
    let report = replay::run(&path, &ReplayOptions::default()).unwrap();

    assert_eq!(report.episodes, 4);
    for (e, o) in report.per_episode.iter().zip(&outcomes) {
        assert_eq!(
            e.detected_object, o.detected_object,
            "episode {}",
            e.episode
        );
        assert_eq!(e.terminal_state, o.terminal_state);
        assert_eq!(e.steps, o.lm_steps);
        // The replay's ground truth is the stream's quaternion, not the producer's matrix.
        match (e.rotation_error_deg, o.rotation_error_deg) {
            (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{a} vs {b}"),
            (a, b) => assert_eq!(a, b),
        }
    }
    let agreement = &report.agreement_pct;
    assert_eq!(
        (
            agreement.detected_object,
            agreement.terminal_state,
            agreement.steps
        ),
        (Some(100.0), Some(100.0), Some(100.0))
    );
    assert!(report.per_episode[3].stream_exhausted);
    assert!(!report.per_episode[0].stream_exhausted);
    // The first three episodes are recognised (noise-level test of issue 4).
    assert!(
        report.per_episode[..3].iter().all(|e| e.correct),
        "{report:#?}"
    );
    assert!(report.lm_step_ms_median.is_some() && report.train_secs_per_object.is_some());

    let json = serde_json::to_value(&report).unwrap();
    for key in [
        "stream",
        "episodes",
        "correct",
        "accuracy_pct",
        "median_steps",
        "mean_steps",
        "lm_step_ms_median",
        "lm_step_ms_mean",
        "train_secs_per_object",
        "agreement_pct",
        "per_episode",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    let first = &json["per_episode"][0];
    for key in [
        "episode",
        "object",
        "detected_object",
        "correct",
        "terminal_state",
        "steps",
        "rotation_error_deg",
        "lm_step_ms_median",
        "lm_step_ms_mean",
        "stream_exhausted",
        "ref",
    ] {
        assert!(first.get(key).is_some(), "missing per_episode {key}");
    }
    assert_eq!(
        first["ref"]["terminal_state"],
        serde_json::json!(outcomes[0].terminal_state)
    );

    // An override reaches the LM: one neighbour and a huge minimum changes the outcome.
    let mut options = ReplayOptions::default();
    options.set("terminal.min_eval_steps=400").unwrap();
    let slow = replay::run(&path, &options).unwrap();
    assert!(slow
        .per_episode
        .iter()
        .all(|e| e.terminal_state != TerminalState::Match));
    let mut bad = ReplayOptions::default();
    bad.set("lm.max_neighbours=3").unwrap();
    let err = replay::run(&path, &bad).unwrap_err();
    assert!(err.to_string().contains("lm.max_neighbours"), "{err}");
}

#[test]
fn no_lms_and_bad_lines_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("none.jsonl");
    let mut w = StreamWriter::new(Vec::new());
    w.write(&header(0, &LearnerConfig::default(), &LmConfig::default()))
        .unwrap();
    std::fs::write(&path, w.finish().unwrap()).unwrap();
    let err = replay::run(&path, &ReplayOptions::default()).unwrap_err();
    assert!(matches!(err, ReplayError::Invalid { line: 1, .. }), "{err}");
    assert!(err.to_string().contains("no LMs"), "{err}");

    let mut f = std::fs::File::create(&path).unwrap();
    let mut w = StreamWriter::new(Vec::new());
    w.write(&header(1, &LearnerConfig::default(), &LmConfig::default()))
        .unwrap();
    f.write_all(&w.finish().unwrap()).unwrap();
    writeln!(
        f,
        "{{\"t\":\"episode_start\",\"episode\":0,\"mode\":\"eval\"}}"
    )
    .unwrap();
    drop(f);
    let err = replay::run(&path, &ReplayOptions::default()).unwrap_err();
    assert!(err.to_string().contains("line 2"), "{err}");
}

// Streams of several LMs that vote.

/// The multi-LM tests' LMs; patch `i` sits at `PATCH_OFFSETS_M[i]` in the body frame
/// (7.1: 1 cm apart).
const N_LMS: usize = 3;
const PATCH_OFFSETS_M: [[f64; 3]; N_LMS] = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]];

fn lm_ids() -> Vec<String> {
    (0..N_LMS).map(|i| format!("LM_{i}")).collect()
}

/// Not all-to-all: LM 1 hears LM 0 only.
fn vote_matrix() -> Vec<Vec<usize>> {
    vec![vec![1, 2], vec![0], vec![0, 1]]
}

fn multi_lm_config() -> LmConfig {
    let mut c = LmConfig::default();
    // The earliest match after 5 processed steps: the speed of convergence with votes,
    // not min_eval_steps = 20, decides the step count.
    c.terminal.min_eval_steps = 5;
    c
}

fn multi_voting() -> VotingConfig {
    VotingConfig {
        vote_displacement: VoteDisplacement::Consistent,
        lm_to_lm_vote_matrix: Some(vote_matrix()),
        min_lms_match: 2,
    }
}

fn multi_header(learner: &LearnerConfig, lm: &LmConfig, voting: &VotingConfig) -> Line {
    let mut header = Header::new(
        producer(),
        lm_ids()
            .into_iter()
            .enumerate()
            .map(|(i, id)| LmEntry {
                id,
                sender: format!("patch_{i}"),
            })
            .collect(),
        voting_header_config(learner, lm, voting, &object_names()),
    );
    header.vote_matrix = voting.lm_to_lm_vote_matrix.clone();
    Line::Header(header)
}

/// A State that is not delivered (a motor-only step for that LM): no stream line.
fn absent(i: usize) -> State {
    let mut s = state_of(
        &mug().sample(1, &mut ChaCha8Rng::seed_from_u64(0))[0],
        &Rot3::identity(),
        &object_position(),
    );
    s.sender_id = format!("patch_{i}");
    s.pass_message = false;
    s.process_features_in_lm = false;
    s
}

/// One eval episode: per env step, the State of each LM (`pass_message = false`:
/// none). Patch 0 walks the surface; patch `i` sees the surface point nearest to patch
/// 0's point plus its offset. Every seventh env step no LM gets a State (as after a
/// jump), LM 2 misses every fourth, and each LM is location-only every fifth step.
fn multi_eval_steps(
    object: &SyntheticObject,
    body_from_model: &Rot3,
    steps: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<State>> {
    let cloud = object.sample(10_000, rng);
    let offsets: Vec<Vec3> = PATCH_OFFSETS_M
        .iter()
        .map(|o| body_from_model.inverse() * Vec3::from(*o))
        .collect();
    let noise = Noise {
        location_m: 0.002,
        pose_deg: 2.0,
    };
    surface_walk(&cloud, steps, rng)
        .into_iter()
        .enumerate()
        .map(|(t, p0)| {
            (0..N_LMS)
                .map(|i| {
                    if t % 7 == 6 || (i == 2 && t % 4 == 1) {
                        return absent(i);
                    }
                    let p = nearest_point(&cloud, p0.location + offsets[i]);
                    let mut s = state_of(p, body_from_model, &object_position());
                    s.sender_id = format!("patch_{i}");
                    noise.apply(&mut s, rng);
                    s.process_features_in_lm = (t + i) % 5 != 4;
                    s
                })
                .collect()
        })
        .collect()
}

/// What the producing run (VotingLms driven directly, in the order of the
/// orchestrator's multi-LM episode) ended with.
#[derive(Debug, Clone)]
struct Produced {
    detected_object: Option<String>,
    terminal_state: TerminalState,
    performance: Performance,
    /// Env-step groups in which at least one LM processed features.
    matching_steps: usize,
    /// Env steps consumed (the last one included).
    env_steps: usize,
    /// The States ran out before the terminal condition.
    exhausted: bool,
    rotation_error_deg: Option<f64>,
    per_lm: Vec<Detection>,
}

/// The multi-LM episode loop: all LMs step, count a matching step if any processed,
/// stop when done, else time out at `max_total_steps` env steps or `max_eval_steps`
/// matching steps; time out when the States run out.
fn produce_episode(
    voting: &mut VotingLms,
    steps: &[Vec<State>],
    terminal: &TerminalConfig,
    object: &str,
    truth: &Rot3,
) -> Produced {
    voting.reset();
    let (mut matching_steps, mut env_steps, mut exhausted) = (0, 0, true);
    for (env_step, states) in steps.iter().enumerate() {
        env_steps = env_step + 1;
        let step = voting.step(states).unwrap();
        if step.results.iter().any(|r| r.processed) {
            matching_steps += 1;
        }
        if voting.is_done() {
            exhausted = false;
            break;
        }
        if env_step >= terminal.max_total_steps || matching_steps >= terminal.max_eval_steps {
            voting.time_out();
            exhausted = false;
            break;
        }
    }
    let per_lm = voting.time_out();
    let refs: Vec<&Detection> = per_lm.iter().collect();
    // The producer scores with the one outcome rule; what is tested is the replay's
    // driving of the LMs from the stream.
    let outcome = episode_outcome(&refs, object, Some(truth), matching_steps, env_steps);
    Produced {
        detected_object: outcome.detected_object,
        terminal_state: outcome.terminal_state,
        performance: outcome.performance,
        matching_steps,
        env_steps,
        exhausted,
        rotation_error_deg: outcome.rotation_error_deg,
        per_lm,
    }
}

fn voting_lms(stores: &[Arc<ModelStore>], lm: &LmConfig, voting: &VotingConfig) -> VotingLms {
    let lms = stores
        .iter()
        .map(|s| LearningModule::new(lm.clone(), s.clone()).unwrap())
        .collect();
    VotingLms::new(lms, voting.clone()).unwrap()
}

/// A 3-LM run: every LM learns 3 objects at 2 rotations from its own train lines (LM 2
/// misses every third step), then 4 eval episodes with the LMs voting, the last one too
/// short to finish. Returns the stream, the run's per-LM stores, each eval episode's
/// object, ground truth and the States the stream holds, and the run's results.
#[allow(clippy::type_complexity)]
fn produce_multi() -> (
    Vec<u8>,
    Vec<Arc<ModelStore>>,
    Vec<(String, Rot3, Vec<Vec<State>>)>,
    Vec<Produced>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let objects = [mug(), rounded_box(), cylinder()];
    let learner_config = LearnerConfig::default();
    let lm_config = multi_lm_config();
    let voting = multi_voting();
    let ids = lm_ids();
    let mut w = StreamWriter::new(Vec::new());
    w.write(&multi_header(&learner_config, &lm_config, &voting))
        .unwrap();
    let mut learners: Vec<Learner> = (0..N_LMS)
        .map(|_| Learner::new(learner_config.clone()).unwrap())
        .collect();
    let mut stores: Vec<ModelStore> = (0..N_LMS).map(|_| ModelStore::new()).collect();
    let first_eval = write_training(&mut w, &objects, |w, train| {
        let mut points: Vec<_> = (0..N_LMS)
            .map(|_| train.object.sample(500, &mut rng).into_iter())
            .collect();
        for step in 0..500 {
            for (i, lm_points) in points.iter_mut().enumerate() {
                let p = lm_points.next().unwrap();
                if i == 2 && step % 3 == 0 {
                    continue;
                }
                let mut state = state_of(&p, &train.body_from_model, &object_position());
                state.sender_id = format!("patch_{i}");
                learners[i].observe(&state).unwrap();
                w.write(&train.state_line(step, &ids[i], &state)).unwrap();
            }
        }
        let (object, body_from_model) = (&train.object.name, &train.body_from_model);
        for (learner, store) in learners.iter_mut().zip(&mut stores) {
            learner.finish_episode(store, object, body_from_model, &object_position());
        }
    });
    let stores: Vec<Arc<ModelStore>> = stores.into_iter().map(Arc::new).collect();
    let mut lms = voting_lms(&stores, &lm_config, &voting);
    let (mut recorded, mut produced) = (Vec::new(), Vec::new());
    for (epoch, (object, steps)) in eval_plan(&objects, 50, 8).into_iter().enumerate() {
        let episode = first_eval + epoch;
        let body_from_model = sample_uniform_rotation(&mut rng);
        let all_steps = multi_eval_steps(object, &body_from_model, steps, &mut rng);
        let result = produce_episode(
            &mut lms,
            &all_steps,
            &lm_config.terminal,
            &object.name,
            &body_from_model,
        );
        // The stream holds what the LMs consumed: the env steps up to the terminal one.
        let consumed = all_steps[..result.env_steps].to_vec();
        w.write(&start(episode, Mode::Eval, epoch, object, &body_from_model))
            .unwrap();
        for (env_step, states) in consumed.iter().enumerate() {
            for (id, state) in ids.iter().zip(states) {
                if state.pass_message {
                    w.write(&Line::State(StateLine::from_state(
                        episode, env_step, id, state, None,
                    )))
                    .unwrap();
                }
            }
        }
        let chosen = result
            .per_lm
            .iter()
            .find(|d| {
                d.terminal_state == result.terminal_state && d.object == result.detected_object
            })
            .unwrap();
        let outcome = Outcome {
            terminal_state: result.terminal_state,
            detected_object: result.detected_object.clone(),
            performance: result.performance,
            rotation_quat_wxyz: chosen
                .body_from_model
                .map(|r| quat_to_wxyz(&Quat::from_rotation_matrix(&r))),
            rotation_euler_xyz_deg: None,
            symmetric_rotations_quat_wxyz: None,
            rotation_error_deg: result.rotation_error_deg,
            lm_steps: result.matching_steps,
            env_steps: result.env_steps,
        };
        let per_lm = result
            .per_lm
            .iter()
            .map(|d| outcome_of(d, &object.name, Some(&body_from_model), result.env_steps))
            .collect();
        w.write(&eval_end(episode, &object.name, outcome, Some(per_lm)))
            .unwrap();
        recorded.push((object.name.clone(), body_from_model, consumed));
        produced.push(result);
    }
    (w.finish().unwrap(), stores, recorded, produced)
}

fn assert_same(report: &replay::ReplayReport, produced: &[Produced], what: &str) {
    assert_eq!(report.episodes, produced.len(), "{what}");
    for (e, p) in report.per_episode.iter().zip(produced) {
        let got = (&e.detected_object, e.terminal_state, e.steps);
        let want = (&p.detected_object, p.terminal_state, p.matching_steps);
        assert_eq!(got, want, "{what}: episode {}", e.episode);
    }
}

#[test]
fn multi_lm_replay_reproduces_the_voting_run() {
    let (bytes, stores, recorded, produced) = produce_multi();
    for p in &produced {
        eprintln!(
            "produced: {:?} {:?} after {} matching steps, {} env steps{}",
            p.detected_object,
            p.terminal_state,
            p.matching_steps,
            p.env_steps,
            if p.exhausted { " (exhausted)" } else { "" }
        );
    }
    // The run exercises matches, episode ends before the path does and a short episode.
    assert!(produced[..3]
        .iter()
        .all(|p| p.terminal_state == TerminalState::Match && !p.exhausted));
    assert!(produced[3].exhausted);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("voting.jsonl");
    std::fs::write(&path, &bytes).unwrap();

    let report = replay::run(&path, &ReplayOptions::default()).unwrap();
    assert_same(&report, &produced, "replay");
    for (e, p) in report.per_episode.iter().zip(&produced) {
        assert_eq!(e.performance, p.performance, "episode {}", e.episode);
        assert_eq!(e.correct, p.performance.is_correct());
        assert_eq!(e.stream_exhausted, p.exhausted, "episode {}", e.episode);
        match (e.rotation_error_deg, p.rotation_error_deg) {
            (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{a} vs {b}"),
            (a, b) => assert_eq!(a, b),
        }
        assert!(e.lm_step_ms_median.is_some());
    }
    let a = &report.agreement_pct;
    assert_eq!(
        (a.detected_object, a.terminal_state, a.steps),
        (Some(100.0), Some(100.0), Some(100.0))
    );
    assert!(
        report.per_episode[..3].iter().all(|e| e.correct),
        "{report:#?}"
    );

    // Overrides reach the voting replay; the expected results are the producing loop's
    // on the States the stream holds, with the same configs.
    let rerun = |lm: &LmConfig, voting: &VotingConfig| -> Vec<Produced> {
        let mut lms = voting_lms(&stores, lm, voting);
        recorded
            .iter()
            .map(|(object, truth, steps)| {
                produce_episode(&mut lms, steps, &lm.terminal, object, truth)
            })
            .collect()
    };
    // Env step 6 has no States: the run times out there, before the group of step 7.
    let mut short = multi_lm_config();
    short.terminal.max_total_steps = 6;
    let expected = rerun(&short, &multi_voting());
    assert!(expected[..3]
        .iter()
        .all(|p| p.terminal_state == TerminalState::TimeOut && p.matching_steps == 6));
    let mut options = ReplayOptions::default();
    options.set("terminal.max_total_steps=6").unwrap();
    let report = replay::run(&path, &options).unwrap();
    assert_same(&report, &expected, "max_total_steps 6");
    assert!(!report.per_episode[0].stream_exhausted);

    // The match count and the vote transform: one match ends an episode (earlier than
    // two), three cannot be reached before the stream ends (the third LM still runs).
    for (count, transform) in [(1, "monty_transpose"), (3, "consistent")] {
        let mut voting = multi_voting();
        voting.min_lms_match = count;
        voting.vote_displacement = serde_json::from_value(transform.into()).unwrap();
        let expected = rerun(&multi_lm_config(), &voting);
        let mut options = ReplayOptions::default();
        options
            .set(&format!("terminal.match_count={count}"))
            .unwrap();
        options
            .set(&format!("lm.vote_displacement={transform}"))
            .unwrap();
        let report = replay::run(&path, &options).unwrap();
        let what = format!("match_count {count}");
        assert_same(&report, &expected, &what);
        for (e, p) in report.per_episode.iter().zip(&expected) {
            assert_eq!(
                e.stream_exhausted, p.exhausted,
                "{what}: episode {}",
                e.episode
            );
        }
        if count == 1 {
            assert!(
                expected
                    .iter()
                    .zip(&produced)
                    .any(|(e, p)| e.matching_steps < p.matching_steps),
                "one match ends some episode earlier"
            );
        } else {
            assert!(expected.iter().all(|p| p.exhausted), "{expected:#?}");
        }
    }
}

#[test]
fn multi_lm_stream_errors_name_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.jsonl");
    let learner = LearnerConfig::default();
    let lm = multi_lm_config();
    let body_from_model = Rot3::identity();
    let state = state_of(
        &mug().sample(1, &mut ChaCha8Rng::seed_from_u64(1))[0],
        &body_from_model,
        &object_position(),
    );
    // An eval-only stream whose episode has one state line per given (LM id, env step),
    // from line 3 on.
    let write = |voting: &VotingConfig, lines: &[(&str, usize)]| {
        let mut w = StreamWriter::new(Vec::new());
        w.write(&multi_header(&learner, &lm, voting)).unwrap();
        w.write(&start(0, Mode::Eval, 0, &mug(), &body_from_model))
            .unwrap();
        for (id, env_step) in lines {
            w.write(&Line::State(StateLine::from_state(
                0, *env_step, id, &state, None,
            )))
            .unwrap();
        }
        w.write(&unscored_end(0, Mode::Eval, "mug", serde_json::Value::Null))
            .unwrap();
        std::fs::write(&path, w.finish().unwrap()).unwrap();
        replay::run(&path, &ReplayOptions::default())
    };

    // A correct stream replays (the episode ends with the stream).
    let ok = write(&multi_voting(), &[("LM_0", 0), ("LM_1", 0), ("LM_2", 1)]).unwrap();
    assert!(ok.per_episode[0].stream_exhausted);
    assert_eq!(ok.per_episode[0].steps, 2);

    let err = write(&multi_voting(), &[("LM_0", 0), ("LM_7", 0)]).unwrap_err();
    assert!(matches!(err, ReplayError::Invalid { line: 4, .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("line 4") && text.contains("LM_7") && text.contains("bad.jsonl"),
        "{text}"
    );
    let err = write(&multi_voting(), &[("LM_0", 0), ("LM_0", 0)]).unwrap_err();
    assert!(matches!(err, ReplayError::Invalid { line: 4, .. }), "{err}");
    let err = write(&multi_voting(), &[("LM_0", 1), ("LM_1", 0)]).unwrap_err();
    assert!(matches!(err, ReplayError::Invalid { line: 4, .. }), "{err}");

    // A vote matrix that does not fit the LMs names the header key.
    let mut bad = multi_voting();
    bad.lm_to_lm_vote_matrix = Some(vec![vec![1], vec![1], vec![0]]);
    let err = write(&bad, &[]).unwrap_err();
    assert!(
        matches!(&err, ReplayError::Config { key, .. } if key == "vote_matrix[1][0]"),
        "{err}"
    );
}

// Damaged streams (issue 22).

/// The header and the lines of the episodes numbered in `keep`, as written, with at
/// most 24 `state` lines each (a valid stream, short enough to parse 10,000 times).
fn episodes_of(stream: &[u8], keep: &[usize]) -> Vec<u8> {
    let text = std::str::from_utf8(stream).unwrap();
    let mut out = String::new();
    let mut states = 0;
    for (i, line) in text.lines().enumerate() {
        let value: serde_json::Value = serde_json::from_str(line).unwrap();
        let episode = value["episode"].as_u64().map(|e| e as usize);
        if value["t"] == "episode_start" {
            states = 0;
        }
        if value["t"] == "state" {
            states += 1;
            if states > 24 {
                continue;
            }
        }
        if i == 0 || episode.is_some_and(|e| keep.contains(&e)) {
            out.push_str(line);
            out.push('\n');
        }
    }
    out.into_bytes()
}

/// Short valid streams: one LM (three objects learned once, one evaluation episode) and
/// several voting LMs (one object learned, one evaluation episode).
fn short_streams() -> Vec<Vec<u8>> {
    let single = episodes_of(&produce().0, &[0, 1, 2, 6]);
    let (multi, ..) = produce_multi();
    let multi_lines = std::str::from_utf8(&multi).unwrap();
    let first_eval = multi_lines
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["t"] == "episode_start" && v["mode"] == "eval")
        .and_then(|v| v["episode"].as_u64())
        .unwrap() as usize;
    let multi = episodes_of(&multi, &[0, first_eval]);
    vec![single, multi]
}

proptest::proptest! {
    #![proptest_config(byte_mutations::config())]

    /// The stream parser on arbitrary bytes and damaged valid streams: every line is a
    /// line or an error naming its number; never a panic.
    #[test]
    fn stream_reading_never_panics(bytes in byte_mutations::damaged(short_streams())) {
        if let Ok((_, mut reader)) =
            StreamReader::new(std::io::BufReader::new(&bytes[..]))
        {
            loop {
                match reader.next_line() {
                    Ok(Some(_)) => {}
                    Ok(None) => break,
                    Err(e) => {
                        proptest::prop_assert!(e.to_string().contains("line"), "{e}");
                        break;
                    }
                }
            }
        }
    }
}

proptest::proptest! {
    // Each case trains three objects and evaluates one episode: fewer cases.
    #![proptest_config(proptest::test_runner::Config {
        cases: 300,
        ..byte_mutations::config()
    })]

    /// The replay on damaged streams: a report or an error, never a panic.
    #[test]
    fn replaying_a_damaged_stream_never_panics(bytes in byte_mutations::damaged(short_streams())) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.jsonl");
        std::fs::write(&path, &bytes).unwrap();
        if let Ok(report) = replay::run(&path, &ReplayOptions::default()) {
            proptest::prop_assert!(report.per_episode.len() <= 2);
        }
    }
}
