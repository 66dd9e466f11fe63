//! A stream written by a run and replayed gives the same outcomes as the run (issue 4),
//! and the report has the STREAM.md `--json` shape.

mod support;

use std::io::Write;
use std::sync::Arc;

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz, sample_uniform_rotation, Quat};
use learning_module::replay::{self, header_config, ReplayError, ReplayOptions};
use learning_module::stream::{
    EpisodeEnd, EpisodeStart, GroundTruth, Header, Line, LmEntry, Mode, Outcome, Producer,
    StateLine, StreamWriter,
};
use learning_module::{Learner, LearnerConfig, LearningModule, LmConfig, ModelStore};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use support::*;

fn header(lms: usize, learner: &LearnerConfig, lm: &LmConfig) -> Line {
    let objects: Vec<String> = [mug(), rounded_box(), cylinder()]
        .iter()
        .map(|o| o.name.clone())
        .collect();
    Line::Header(Header::new(
        Producer {
            name: "learning-module tests".into(),
            version: "0".into(),
            git: None,
        },
        (0..lms)
            .map(|i| LmEntry {
                id: format!("LM_{i}"),
                sender: "patch".into(),
            })
            .collect(),
        header_config(learner, lm, &objects),
    ))
}

fn start(
    episode: usize,
    mode: Mode,
    epoch: usize,
    object: &str,
    body_from_model: &cmp_messages::Rot3,
) -> Line {
    Line::EpisodeStart(EpisodeStart {
        episode,
        mode,
        epoch,
        object: object.into(),
        rotation_quat_wxyz: Some(quat_to_wxyz(&Quat::from_rotation_matrix(body_from_model))),
        rotation_euler_xyz_deg: None,
        position: object_position().into(),
        scale: Some(1.0),
    })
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
    let mut episode = 0;
    for (epoch, euler) in [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]].iter().enumerate() {
        let body_from_model = from_euler_xyz_deg(*euler);
        for object in &objects {
            w.write(&start(
                episode,
                Mode::Train,
                epoch,
                &object.name,
                &body_from_model,
            ))
            .unwrap();
            let gt = GroundTruth {
                object: object.name.clone(),
                rotation_quat_wxyz: quat_to_wxyz(&Quat::from_rotation_matrix(&body_from_model)),
                position: object_position().into(),
            };
            for (step, p) in object.sample(600, &mut rng).iter().enumerate() {
                let state = state_of(p, &body_from_model, &object_position());
                learner.observe(&state).unwrap();
                w.write(&Line::State(StateLine::from_state(
                    episode,
                    step,
                    "LM_0",
                    &state,
                    Some(gt.clone()),
                )))
                .unwrap();
            }
            learner.finish_episode(
                &mut store,
                &object.name,
                &body_from_model,
                &object_position(),
            );
            w.write(&Line::EpisodeEnd(EpisodeEnd {
                episode,
                mode: Mode::Train,
                object: object.name.clone(),
                outcome: None,
                per_lm: None,
                timing: serde_json::json!({"train_secs": 0.0}),
            }))
            .unwrap();
            episode += 1;
        }
    }
    let mut lm = LearningModule::new(lm_config, Arc::new(store)).unwrap();
    let mut outcomes = Vec::new();
    // The last episode's walk is too short to finish: the stream runs out.
    let evals = [
        (&objects[0], 60),
        (&objects[1], 60),
        (&objects[2], 60),
        (&objects[0], 12),
    ];
    for (epoch, (object, steps)) in evals.into_iter().enumerate() {
        let body_from_model = sample_uniform_rotation(&mut rng);
        w.write(&start(
            episode,
            Mode::Eval,
            epoch,
            &object.name,
            &body_from_model,
        ))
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
        let outcome =
            Outcome::from_detection(&detection, &object.name, Some(&body_from_model), env_steps);
        w.write(&Line::EpisodeEnd(EpisodeEnd {
            episode,
            mode: Mode::Eval,
            object: object.name.clone(),
            outcome: Some(outcome.clone()),
            per_lm: None,
            timing: serde_json::json!({}),
        }))
        .unwrap();
        outcomes.push(outcome);
        episode += 1;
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

    let mut table = Vec::new();
    report.print_table(&mut table).unwrap();
    let table = String::from_utf8(table).unwrap();
    assert!(table.lines().next().unwrap().contains("ref_detected"));
    assert!(table.contains("accuracy"), "{table}");

    // An override reaches the LM: one neighbour and a huge minimum changes the outcome.
    let mut options = ReplayOptions::default();
    options.set("terminal.min_eval_steps=400").unwrap();
    let slow = replay::run(&path, &options).unwrap();
    assert!(slow
        .per_episode
        .iter()
        .all(|e| e.terminal_state != learning_module::TerminalState::Match));
    let mut bad = ReplayOptions::default();
    bad.set("lm.max_neighbours=3").unwrap();
    let err = replay::run(&path, &bad).unwrap_err();
    assert!(err.to_string().contains("lm.max_neighbours"), "{err}");
}

#[test]
fn several_lms_and_bad_lines_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("five.jsonl");
    let mut w = StreamWriter::new(Vec::new());
    w.write(&header(5, &LearnerConfig::default(), &LmConfig::default()))
        .unwrap();
    std::fs::write(&path, w.finish().unwrap()).unwrap();
    let err = replay::run(&path, &ReplayOptions::default()).unwrap_err();
    assert!(
        matches!(err, ReplayError::Unsupported { line: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("5 LMs"), "{err}");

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
