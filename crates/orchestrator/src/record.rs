//! `--record`: writes a run's training and evaluation observations as an observation
//! stream (`../shared/docs/STREAM.md`, format version 1), so the run can be replayed
//! through the learning module alone (`cargo xtask replay`). The stream is written as
//! the run goes (see [`StreamRecorder`]).

use std::collections::{BTreeMap, VecDeque};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz};
use nalgebra::UnitQuaternion;
use safe_write::AtomicFile;
use stream::{
    EpisodeEnd, EpisodeStart, GroundTruth, Header, Line, LmEntry, Mode, Producer, StateLine,
    StreamWriter,
};

use crate::config::ExperimentConfig;
use crate::episode::{RecordedEpisode, OBJECT_POSITION};
use crate::replay::{header_config, voting_header_config};
use crate::setup::RunError;

/// The id of LM `i` in the stream.
fn lm_id(i: usize) -> String {
    format!("LM_{i}")
}

fn quat(rotation_deg: [f64; 3]) -> [f64; 4] {
    quat_to_wxyz(&UnitQuaternion::from_rotation_matrix(&from_euler_xyz_deg(
        rotation_deg,
    )))
}

/// A stream written as the run goes (`--record`): the header when the run starts, the
/// training episodes when training ends (Monty's order, epoch `e` showing every object at
/// rotation `e`, needs every object's episodes), and each evaluation episode as soon as
/// every one before it in (condition, episode) order is written, so only episodes that
/// finished out of order wait in memory. The lines go to a temporary file beside the
/// target, which [`finish`](Self::finish) renames over it: a failed run leaves the
/// target as it was.
///
/// With several LMs the header lists them (LM `i` fed by patch `i`) with the vote matrix
/// and `terminal.match_count`, and every env step has one `state` line per LM that
/// received a State.
pub struct StreamRecorder {
    writer: StreamWriter<BufWriter<AtomicFile>>,
    path: PathBuf,
    n_lms: usize,
    shared_training: bool,
    /// The next episode's number in the file.
    number: usize,
    /// Evaluation episodes written so far.
    evals: usize,
    /// Evaluation episodes still to write, in file order.
    expected: VecDeque<(usize, usize)>,
    /// Evaluation episodes that finished before some earlier one.
    waiting: BTreeMap<(usize, usize), RecordedEpisode>,
}

impl std::fmt::Debug for StreamRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamRecorder")
            .field("path", &self.path)
            .field("episodes", &self.number)
            .field("waiting", &self.waiting.len())
            .finish_non_exhaustive()
    }
}

fn stream_err(path: &Path, e: &dyn std::fmt::Display) -> RunError {
    RunError::File {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

impl StreamRecorder {
    /// Checks the target (its folder exists; it is absent or a regular file), opens the
    /// temporary file beside it and writes the header. `config` is the first
    /// condition's; `objects` the models' object ids, in memory order.
    pub fn create(
        path: &Path,
        config: &ExperimentConfig,
        objects: &[String],
    ) -> Result<Self, RunError> {
        let file = AtomicFile::create(path).map_err(|e| stream_err(path, &e))?;
        let n_lms = config.patches.count.max(1);
        let mut recorder = Self {
            writer: StreamWriter::new(BufWriter::new(file)),
            path: path.to_owned(),
            n_lms,
            shared_training: n_lms > 1 && config.training_patch_ids().len() == 1,
            number: 0,
            evals: 0,
            expected: VecDeque::new(),
            waiting: BTreeMap::new(),
        };
        let header = header(config, objects, n_lms);
        recorder
            .writer
            .write(&Line::Header(header))
            .map_err(|e| stream_err(path, &e))?;
        Ok(recorder)
    }

    /// Writes the training episodes (per object, in order, its episodes by epoch), in
    /// Monty's order: epoch `e` shows every object at rotation `e`.
    pub fn training(&mut self, train: &[Vec<RecordedEpisode>]) -> Result<(), RunError> {
        let mut epoch = 0usize;
        let rounds = train.iter().map(Vec::len).max().unwrap_or(0);
        for round in 0..rounds {
            for per_object in train {
                if let Some(episode) = per_object.get(round) {
                    self.episode(Mode::Train, epoch, episode)?;
                    epoch += 1;
                }
            }
        }
        self.flush()
    }

    /// Announces condition `condition`'s evaluation episodes, in file order.
    pub fn expect(&mut self, condition: usize, episodes: impl IntoIterator<Item = usize>) {
        self.expected
            .extend(episodes.into_iter().map(|e| (condition, e)));
    }

    /// Takes a finished evaluation episode and writes every episode now due.
    pub fn evaluated(
        &mut self,
        condition: usize,
        episode: usize,
        recorded: RecordedEpisode,
    ) -> Result<(), RunError> {
        self.waiting.insert((condition, episode), recorded);
        let mut wrote = false;
        while let Some(due) = self
            .expected
            .front()
            .and_then(|next| self.waiting.remove(next))
        {
            self.expected.pop_front();
            self.episode(Mode::Eval, self.evals, &due)?;
            self.evals += 1;
            wrote = true;
        }
        if wrote {
            self.flush()?;
        }
        Ok(())
    }

    /// Puts the stream in place. Every announced episode must have been written.
    pub fn finish(self) -> Result<(), RunError> {
        let path = self.path;
        if let Some((condition, episode)) = self.expected.front() {
            return Err(stream_err(
                &path,
                &format!(
                    "the stream is incomplete: episode {episode} of condition {condition} \
                     was never recorded"
                ),
            ));
        }
        let buffered = self.writer.finish().map_err(|e| stream_err(&path, &e))?;
        let file = buffered
            .into_inner()
            .map_err(|e| stream_err(&path, e.error()))?;
        file.commit().map_err(|e| stream_err(&path, &e))
    }

    fn flush(&mut self) -> Result<(), RunError> {
        self.writer.flush().map_err(|e| stream_err(&self.path, &e))
    }

    /// Writes one episode: its start, its State lines and its end.
    fn episode(
        &mut self,
        mode: Mode,
        epoch: usize,
        episode: &RecordedEpisode,
    ) -> Result<(), RunError> {
        let number = self.number;
        let (n_lms, shared) = (self.n_lms, self.shared_training);
        let path = self.path.clone();
        let writer = &mut self.writer;
        let mut write = |line: &Line| writer.write(line).map_err(|e| stream_err(&path, &e));
        let q = quat(episode.rotation_deg);
        write(&Line::EpisodeStart(EpisodeStart {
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
            let receivers = if mode == Mode::Train && shared {
                0..n_lms
            } else {
                *lm..*lm + 1
            };
            for receiver in receivers {
                write(&Line::State(StateLine::from_state(
                    number,
                    *env_step,
                    &lm_id(receiver),
                    state,
                    gt.clone(),
                )))?;
            }
        }
        write(&Line::EpisodeEnd(EpisodeEnd {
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
        self.number += 1;
        Ok(())
    }
}

/// The stream header: the LM as the evaluation runs it (the first condition's terminal
/// limits; with several LMs also the vote transform and `terminal.match_count`), the
/// LMs and their senders, and who votes to whom.
fn header(config: &ExperimentConfig, objects: &[String], n_lms: usize) -> Header {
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
    header
}
