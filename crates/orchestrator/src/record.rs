//! `--record`: writes a run's training and evaluation observations as an observation
//! stream (`../shared/docs/STREAM.md`, format version 1), so the run can be replayed
//! through the learning module alone (`cargo xtask replay`).

use std::io::{BufWriter, Write};
use std::path::Path;

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz};
use learning_module::replay::{header_config, voting_header_config};
use learning_module::stream::{
    EpisodeEnd, EpisodeStart, GroundTruth, Header, Line, LmEntry, Mode, Producer, StateLine,
    StreamWriter,
};
use nalgebra::UnitQuaternion;

use crate::config::ExperimentConfig;
use crate::episode::{RecordedEpisode, OBJECT_POSITION};
use crate::run::RunError;

/// The id of LM `i` in the stream.
fn lm_id(i: usize) -> String {
    format!("LM_{i}")
}

fn quat(rotation_deg: [f64; 3]) -> [f64; 4] {
    quat_to_wxyz(&UnitQuaternion::from_rotation_matrix(&from_euler_xyz_deg(
        rotation_deg,
    )))
}

/// Writes the stream atomically: train episodes (object by object) first, then the
/// evaluation episodes in order. With several LMs the header lists them (LM `i` fed by
/// patch `i`) with the vote matrix and `terminal.match_count`, and every env step has one
/// `state` line per LM that received a State.
pub fn write_stream(
    path: &Path,
    config: &ExperimentConfig,
    objects: &[String],
    train: &[Vec<RecordedEpisode>],
    eval: &[RecordedEpisode],
) -> Result<(), RunError> {
    let err = |e: &dyn std::fmt::Display| RunError::File {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let n_lms = config.patches.count.max(1);
    let shared_training = n_lms > 1 && config.training_patch_ids().len() == 1;
    safe_write::write_atomic_with(path, |file| {
        write_lines(file, config, objects, train, eval, n_lms, shared_training)
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
    .map_err(|e| err(&e))
}

/// The stream's lines into `file`.
fn write_lines(
    file: &mut std::fs::File,
    config: &ExperimentConfig,
    objects: &[String],
    train: &[Vec<RecordedEpisode>],
    eval: &[RecordedEpisode],
    n_lms: usize,
    shared_training: bool,
) -> Result<(), learning_module::stream::StreamError> {
    let mut writer = StreamWriter::new(BufWriter::new(file));
    // The LM as the evaluation runs it: the condition's terminal limits; with several
    // LMs also the vote transform and `terminal.match_count`.
    let mut lm = config.lm.clone();
    lm.terminal = config.evaluation[0].terminal.clone();
    let mut header_json = if n_lms > 1 {
        let mut voting = config.voting.clone();
        voting.min_lms_match = voting.min_lms_match.min(n_lms);
        voting_header_config(&config.training.learning, &lm, &voting, objects)
    } else {
        header_config(&config.training.learning, &lm, objects)
    };
    if let Some(map) = header_json.as_object_mut() {
        map.insert("experiment".into(), config.name.clone().into());
        map.insert(
            "agent".into(),
            serde_json::to_value(config.evaluation[0].agent).unwrap_or_default(),
        );
        map.insert(
            "sm".into(),
            serde_json::to_value(crate::episode::eval_sm_config(&config.evaluation[0]))
                .unwrap_or_default(),
        );
    }
    let senders = config.patches.ids();
    let lms: Vec<LmEntry> = (0..n_lms)
        .map(|i| LmEntry {
            id: lm_id(i),
            sender: senders[i].clone(),
        })
        .collect();
    // Who votes to whom: the configured matrix, or all-to-all.
    let vote_matrix = (n_lms > 1).then(|| {
        config
            .voting
            .lm_to_lm_vote_matrix
            .clone()
            .unwrap_or_else(|| {
                (0..n_lms)
                    .map(|r| (0..n_lms).filter(|&s| s != r).collect())
                    .collect()
            })
    });
    let mut header = Header::new(
        Producer {
            name: "tbs".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            git: None,
        },
        lms,
        header_json,
    );
    header.vote_matrix = vote_matrix;
    header.seed = Some(config.seed);
    header.body_frame = Some("mujoco: y up, -z forward".into());
    writer.write(&Line::Header(header))?;
    let mut number = 0usize;
    let mut write_episode =
        |writer: &mut StreamWriter<_>, mode: Mode, epoch: usize, episode: &RecordedEpisode| {
            let q = quat(episode.rotation_deg);
            writer.write(&Line::EpisodeStart(EpisodeStart {
                episode: number,
                mode,
                epoch,
                object: episode.object.clone(),
                rotation_quat_wxyz: Some(q),
                rotation_euler_xyz_deg: Some(episode.rotation_deg),
                position: OBJECT_POSITION,
                scale: Some(1.0),
            }))?;
            for (env_step, lm, state) in &episode.states {
                let gt = (mode == Mode::Train).then(|| GroundTruth {
                    object: episode.object.clone(),
                    rotation_quat_wxyz: q,
                    position: OBJECT_POSITION,
                });
                // LMs sharing the central patch's models learn from its States.
                let receivers = if mode == Mode::Train && shared_training {
                    0..n_lms
                } else {
                    *lm..*lm + 1
                };
                for receiver in receivers {
                    writer.write(&Line::State(StateLine::from_state(
                        number,
                        *env_step,
                        &lm_id(receiver),
                        state,
                        gt.clone(),
                    )))?;
                }
            }
            writer.write(&Line::EpisodeEnd(EpisodeEnd {
                episode: number,
                mode,
                object: episode.object.clone(),
                outcome: episode.outcome.clone(),
                per_lm: if n_lms > 1 {
                    episode.per_lm.clone()
                } else {
                    None
                },
                timing: serde_json::Value::Null,
            }))?;
            number += 1;
            Ok::<(), learning_module::stream::StreamError>(())
        };
    let mut train_epoch = 0usize;
    let rounds = train.iter().map(Vec::len).max().unwrap_or(0);
    // Monty's order: epoch e shows every object at rotation e.
    for round in 0..rounds {
        for per_object in train {
            if let Some(episode) = per_object.get(round) {
                write_episode(&mut writer, Mode::Train, train_epoch, episode)?;
                train_epoch += 1;
            }
        }
    }
    for (epoch, episode) in eval.iter().enumerate() {
        write_episode(&mut writer, Mode::Eval, epoch, episode)?;
    }
    let mut inner = writer.finish()?;
    inner
        .flush()
        .map_err(|source| learning_module::stream::StreamError::Io { line: 0, source })?;
    Ok(())
}
