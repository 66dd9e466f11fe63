//! Training: the model files of a training setup (keyed by the setup and each
//! object's data), training with per-object checkpoints (a killed training resumes), and
//! loading cached models, checked against the experiment's objects.

mod checkpoints;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use environment::config::{EnvConfig, SensorSpec};
use learning_module::ModelStore;
use rayon::prelude::*;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::config::{ExperimentConfig, ObjectSourceKind};
use crate::episode::{learn_episodes, training_episode, training_sm_config, RecordedEpisode};
pub use crate::setup::checkpoint_dir;
use crate::setup::{
    env_config, eval_env_config, file_err, objects, with_env, Progress, RunError, RunPaths,
};
use crate::shard::Shard;
pub(crate) use checkpoints::Setup;

/// Each object's `source_digest`, importing it into the asset cache first if needed (in
/// parallel): a missing or damaged source file is reported here, before any training.
pub fn object_digests(env_config: &EnvConfig, objects: &[String]) -> Result<Vec<String>, RunError> {
    objects
        .par_iter()
        .map(|o| Ok(env_config.object_asset(o)?.source_digest))
        .collect()
}

#[derive(Serialize)]
struct TrainingKey<'a> {
    format: u32,
    source: ObjectSourceKind,
    objects: &'a [String],
    /// Each object's `source_digest`: models trained on other data get other keys.
    data: &'a [String],
    training: &'a crate::config::TrainingConfig,
    motor: &'a motor_system::MotorConfig,
    sm: sensor_module::SensorModuleConfig,
    /// Without `max_depth_m`: it changes no pixel the sensor modules read.
    sensors: Vec<SensorSpec>,
    /// Chunked and whole meshes can differ at rare exact depth ties, so models trained
    /// with chunks get keys of their own (whole-mesh keys are as they were).
    #[serde(skip_serializing_if = "Option::is_none")]
    render_chunk_m: Option<f64>,
    /// Likewise the chunks' size rule (`EnvConfig::render_chunk_triangles`), when
    /// meshes are chunked.
    #[serde(skip_serializing_if = "Option::is_none")]
    render_chunk_triangles: Option<u32>,
    /// The backend, when it is not MuJoCo (MuJoCo keys are as they were): models
    /// trained on other images get keys of their own.
    #[serde(skip_serializing_if = "Option::is_none")]
    backend: Option<&'static str>,
}

/// The training environment: the central patch, or with per-LM models one patch per LM.
pub fn training_env_config(
    config: &ExperimentConfig,
    paths: &RunPaths,
) -> Result<EnvConfig, RunError> {
    if config.training_patch_ids().len() > 1 {
        eval_env_config(config, config.training.agent, paths)
    } else {
        env_config(config, config.training.agent, paths)
    }
}

/// The model files for the experiment's training setup, one per LM that learns
/// (`-lm{i}` suffixes when there are several): the same setup in any config maps to the
/// same files.
pub fn model_paths(
    config: &ExperimentConfig,
    objects: &[String],
    data: &[String],
    env_config: &EnvConfig,
    models_dir: &Path,
) -> Vec<PathBuf> {
    let base = model_path(config, objects, data, env_config, models_dir);
    let n = config.training_patch_ids().len();
    if n == 1 {
        return vec![base];
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (0..n)
        .map(|i| base.with_file_name(format!("{stem}-lm{i}.tbsm")))
        .collect()
}

/// The model file for the experiment's training setup: the same setup in any config, on
/// the same data (`data`: each object's `source_digest`, see [`object_digests`]), maps to
/// the same file.
pub fn model_path(
    config: &ExperimentConfig,
    objects: &[String],
    data: &[String],
    env_config: &EnvConfig,
    models_dir: &Path,
) -> PathBuf {
    // The saccade parameters act at evaluation only; at their defaults they are not
    // serialised, so leaving them out keeps every key as it was.
    let motor = motor_system::MotorConfig {
        salience: Default::default(),
        ..config.motor.clone()
    };
    // The checkpoints change no model of this setup; the epochs are part of the key only
    // when they leave rotations out.
    let training = crate::config::TrainingConfig {
        epochs: config.training_epochs_below_all(),
        checkpoints: Vec::new(),
        ..config.training.clone()
    };
    let key = TrainingKey {
        format: 2,
        source: config.objects.source,
        objects,
        data,
        training: &training,
        motor: &motor,
        sm: training_sm_config(config.training.agent),
        sensors: env_config
            .sensors
            .iter()
            .map(|s| SensorSpec {
                max_depth_m: None,
                ..s.clone()
            })
            .collect(),
        render_chunk_m: env_config.render_chunk_m,
        render_chunk_triangles: env_config
            .render_chunk_triangles
            .filter(|_| env_config.render_chunk_m.is_some()),
        backend: match config.environment.training() {
            crate::config::BackendKind::Mujoco => None,
            other => Some(other.name()),
        },
    };
    let json = serde_json::to_vec(&key).expect("training keys serialise");
    let digest = Sha256::digest(&json);
    let hex: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
    models_dir.join(
        format!(
            "{:?}-{:?}-{}obj-{hex}.tbsm",
            config.objects.source,
            config.training.agent,
            objects.len()
        )
        .to_lowercase(),
    )
}

/// Trained models, with the training episodes' States when recording.
#[derive(Debug)]
pub struct Trained {
    /// The models, one store per LM (one for all LMs when they share the central
    /// patch's models).
    pub stores: Vec<Arc<ModelStore>>,
    /// Training wall time, seconds (0 for a cache hit).
    pub secs: f64,
    /// Per object (in order), its recorded training episodes.
    pub recorded: Vec<Vec<RecordedEpisode>>,
}

/// Loads a cached model file or checkpoint. One that is damaged or of another format
/// version (anything but an IO error) is moved aside as `NAME.corrupt` (`.corrupt.1`, ...
/// when that exists) with a warning naming both files, and `None` says to train again.
fn load_or_set_aside(path: &Path) -> Result<Option<ModelStore>, RunError> {
    let error = match ModelStore::load(path) {
        Ok(store) => return Ok(Some(store)),
        Err(e @ learning_module::StoreError::Io { .. }) => return Err(e.into()),
        Err(e) => e,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let aside = (0..)
        .map(|i| match i {
            0 => path.with_file_name(format!("{name}.corrupt")),
            i => path.with_file_name(format!("{name}.corrupt.{i}")),
        })
        .find(|p| !p.exists())
        .expect("some name is free");
    std::fs::rename(path, &aside).map_err(|e| {
        file_err(
            path,
            format!(
                "{error}; moving it aside to {} failed: {e}",
                aside.display()
            ),
        )
    })?;
    tracing::warn!(
        "{error}: moved it aside to {} and training these models again",
        aside.display()
    );
    Ok(None)
}

/// A model file (or checkpoint) must hold exactly the models of `objects`, in order:
/// one found under this setup's name but trained on other objects is never used.
fn check_objects(store: &ModelStore, objects: &[String], path: &Path) -> Result<(), RunError> {
    let held: Vec<&str> = store.object_ids().collect();
    if held.iter().copied().eq(objects.iter().map(String::as_str)) {
        return Ok(());
    }
    Err(file_err(
        path,
        format!(
            "holds the models of {held:?}, not of this experiment's objects {objects:?}: it was \
             trained on other data; delete it (or pass another --models-dir) to retrain"
        ),
    ))
}

/// Trains (or loads from the cache) the models of `config`.
pub fn train(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Trained, RunError> {
    paths.check_backends(config)?;
    let setup = Setup::of(config, paths)?;
    let path = setup.model_files[0].clone();
    let record = paths.record.is_some();
    // A checkpoint of `[training] checkpoints` is written by the full training.
    if let (Some(epochs), false) = (config.training.epochs, setup.model_files_exist() || record) {
        if config.training.checkpoints.contains(&epochs) {
            let mut full = config.clone();
            full.training.epochs = None;
            let trained = train(&full, paths, progress)?;
            let loaded = load_trained(config, paths, &|_| {})?;
            return Ok(Trained {
                secs: trained.secs,
                ..loaded
            });
        }
    }
    if setup.model_files_exist() && !record {
        // Checkpoints asked for after these models were trained: each is trained as
        // the setup of its epochs (the same bytes), not the whole training again.
        for earlier in setup.earlier_missing() {
            train(&Setup::earlier_config(config, earlier), paths, progress)?;
        }
        // None: a damaged file was moved aside, so train again.
        if let Some(stores) = load_all(&setup.model_files, &setup.objects)? {
            progress(Progress::ModelsCached { path });
            return Ok(Trained {
                stores: stores.into_iter().map(Arc::new).collect(),
                secs: 0.0,
                recorded: Vec::new(),
            });
        }
    }
    // Held while this setup's (and the earlier epochs') checkpoints and model files are
    // written.
    let _models = setup.lock_all(false)?;
    // Each object's models are checkpointed as soon as they are finished, so a killed
    // run trains only the objects it had not finished. Recording needs every episode's
    // States, so it trains every object again.
    progress(Progress::TrainingStarted {
        objects: setup.objects.len(),
        done: if record {
            0
        } else {
            setup.objects.len() - setup.unfinished().len()
        },
    });
    setup.create_checkpoint_dirs()?;
    let started = Instant::now();
    let per_object: Vec<(Vec<ModelStore>, Vec<RecordedEpisode>)> = (0..setup.objects.len())
        .into_par_iter()
        .map(|i| setup.object_models(config, paths, i, !record, progress))
        .collect::<Result<_, RunError>>()?;
    let (stores, recorded) = merge(per_object, setup.model_files.len());
    setup.save_earlier(paths, config.flops.count)?;
    if config.flops.count {
        setup.save_training_flops()?;
    }
    save_models(&setup, &stores, paths)?;
    Ok(Trained {
        stores: stores.into_iter().map(Arc::new).collect(),
        secs: started.elapsed().as_secs_f64(),
        recorded,
    })
}

/// The operation counts of `config`'s training (`MODEL.flops.json` beside its first
/// model file), when a counting run trained it.
pub fn training_flops(
    config: &ExperimentConfig,
    paths: &RunPaths,
) -> Result<Option<crate::flops::TrainingFlops>, RunError> {
    let setup = Setup::of(config, paths)?;
    crate::flops::read(&crate::flops::beside_model(&setup.model_files[0]))
}

/// Writes the model files and removes the checkpoints they make redundant (a failure to
/// remove them costs disk space only).
pub(crate) fn save_models(
    setup: &Setup,
    stores: &[ModelStore],
    paths: &RunPaths,
) -> Result<(), RunError> {
    std::fs::create_dir_all(&paths.models_dir).map_err(|e| file_err(&paths.models_dir, e))?;
    (stores.iter().zip(&setup.model_files)).try_for_each(|(store, path)| store.save(path))?;
    let _ = std::fs::remove_dir_all(&setup.checkpoint_dir);
    Ok(())
}

/// Trains shard `shard`'s objects of `config` (those whose index is congruent to the
/// shard's mod the number of shards) into their per-object checkpoints, resuming the
/// ones a killed run finished; the model file is assembled later from every shard's
/// checkpoints ([`load_trained`], [`assemble_models`]). Nothing is trained when the
/// model file exists. Returns the training's wall time, seconds (0 when every object of
/// the shard was trained before).
pub fn train_shard(
    config: &ExperimentConfig,
    paths: &RunPaths,
    shard: Shard,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<f64, RunError> {
    paths.check_backends(config)?;
    let setup = Setup::of(config, paths)?;
    if let (Some(epochs), false) = (config.training.epochs, setup.model_files_exist()) {
        if config.training.checkpoints.contains(&epochs) {
            let mut full = config.clone();
            full.training.epochs = None;
            return train_shard(&full, paths, shard, progress);
        }
    }
    if setup.model_files_exist() {
        let mut secs = 0.0;
        for earlier in setup.earlier_missing() {
            let fewer = Setup::earlier_config(config, earlier);
            secs += train_shard(&fewer, paths, shard, progress)?;
        }
        progress(Progress::ModelsCached {
            path: setup.model_files[0].clone(),
        });
        return Ok(secs);
    }
    // Shared with the other shards; no unsharded training of this setup meanwhile.
    let _models = setup.lock_all(true)?;
    setup.create_checkpoint_dirs()?;
    let mine: Vec<usize> = (0..setup.objects.len())
        .filter(|&i| shard.holds(i))
        .collect();
    let unfinished = setup.unfinished();
    let todo = (mine.iter())
        .filter(|&&i| unfinished.contains(&setup.objects[i].as_str()))
        .count();
    progress(Progress::TrainingStarted {
        objects: mine.len(),
        done: mine.len() - todo,
    });
    let started = Instant::now();
    mine.par_iter()
        .map(|&i| {
            setup
                .object_models(config, paths, i, true, progress)
                .map(drop)
        })
        .collect::<Result<(), RunError>>()?;
    // Only a training that trained something has a time (the merge's training span).
    Ok(if todo == 0 {
        0.0
    } else {
        started.elapsed().as_secs_f64()
    })
}

/// The trained models of `config`, without training: from the model files, or (after a
/// sharded training) from every object's checkpoints; an error naming the objects not
/// trained yet otherwise.
pub fn load_trained(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Trained, RunError> {
    let setup = Setup::of(config, paths)?;
    let loaded = if setup.model_files_exist() {
        load_all(&setup.model_files, &setup.objects)?
    } else {
        None
    };
    let stores = match loaded {
        Some(stores) => {
            progress(Progress::ModelsCached {
                path: setup.model_files[0].clone(),
            });
            stores
        }
        None => {
            // Held while reading: no assembly removes the checkpoints meanwhile.
            let _model = crate::lock::lock_model_shared(&setup.model_files[0])?;
            match load_all(&setup.model_files, &setup.objects) {
                // Assembled since the check above.
                Ok(Some(stores)) if setup.model_files_exist() => stores,
                _ => from_checkpoints(&setup)?,
            }
        }
    };
    Ok(Trained {
        stores: stores.into_iter().map(Arc::new).collect(),
        secs: 0.0,
        recorded: Vec::new(),
    })
}

/// Every object's checkpoints merged into one store per LM (what the model files will
/// hold), or an error naming the objects not trained yet.
fn from_checkpoints(setup: &Setup) -> Result<Vec<ModelStore>, RunError> {
    let unfinished = setup.unfinished();
    if !unfinished.is_empty() {
        return Err(RunError::NotTrained {
            model: setup.model_files[0].clone(),
            checkpoints: setup.checkpoint_dir.clone(),
            missing: unfinished.join(", "),
        });
    }
    let per_object = (setup.objects.iter().zip(&setup.checkpoints))
        .map(|(object, files)| {
            let stores = load_all(files, std::slice::from_ref(object))?;
            // A damaged checkpoint was moved aside: its object must be trained again.
            stores.map(|s| (s, Vec::new())).ok_or(RunError::NotTrained {
                model: setup.model_files[0].clone(),
                checkpoints: setup.checkpoint_dir.clone(),
                missing: object.clone(),
            })
        })
        .collect::<Result<Vec<_>, RunError>>()?;
    Ok(merge(per_object, setup.model_files.len()).0)
}

/// Whether each object of `config` is trained: all when the model files exist, else
/// those with every checkpoint.
pub fn trained_objects(config: &ExperimentConfig, paths: &RunPaths) -> Result<Vec<bool>, RunError> {
    let setup = Setup::of(config, paths)?;
    let all = setup.model_files_exist();
    Ok((setup.checkpoints.iter())
        .map(|files| all || files.iter().all(|p| p.is_file()))
        .collect())
}

/// After a sharded training: writes `config`'s model files from every object's
/// checkpoints (the same bytes an unsharded training writes) and removes the
/// checkpoints. Nothing to do when the model files exist. Returns the first model file.
pub fn assemble_models(config: &ExperimentConfig, paths: &RunPaths) -> Result<PathBuf, RunError> {
    let setup = Setup::of(config, paths)?;
    let path = setup.model_files[0].clone();
    if setup.model_files_exist() && setup.earlier_missing().next().is_none() {
        return Ok(path);
    }
    // Refused while a training shard still writes checkpoints.
    let _models = setup.lock_all(false)?;
    setup.save_earlier(paths, config.flops.count)?;
    if !setup.model_files_exist() {
        let stores = from_checkpoints(&setup)?;
        if config.flops.count {
            setup.save_training_flops()?;
        }
        save_models(&setup, &stores, paths)?;
    }
    Ok(path)
}

/// Loads the model files (or checkpoints) `files`, each checked to hold the models of
/// `objects`; `None` when one was damaged and moved aside (train again).
pub(crate) fn load_all(
    files: &[PathBuf],
    objects: &[String],
) -> Result<Option<Vec<ModelStore>>, RunError> {
    let loaded = files
        .iter()
        .map(|p| load_or_set_aside(p))
        .collect::<Result<Vec<_>, RunError>>()?;
    let Some(stores) = loaded.into_iter().collect::<Option<Vec<_>>>() else {
        return Ok(None);
    };
    for (store, p) in stores.iter().zip(files) {
        check_objects(store, objects, p)?;
    }
    Ok(Some(stores))
}

/// The training of one object.
pub(crate) struct ObjectTraining<'a> {
    pub(crate) backend: &'a dyn environment::Backend,
    pub(crate) config: &'a ExperimentConfig,
    pub(crate) env_config: &'a EnvConfig,
    pub(crate) object: &'a str,
    /// Its index in the experiment's object list (it seeds the episodes).
    pub(crate) index: usize,
    pub(crate) record: bool,
}

impl ObjectTraining<'_> {
    /// Runs the object's episodes at `rotations`, learns them and checkpoints the
    /// models in `files` (one per LM). The episodes of one object run in parallel too,
    /// so no worker idles while the last objects finish; they are learned in epoch
    /// order. `earlier`: (epochs, files) of the checkpoints after fewer epochs, written from the
    /// models learned from the first episodes.
    fn train(
        &self,
        rotations: &[[f64; 3]],
        files: &[PathBuf],
        earlier: &[(usize, &[PathBuf])],
    ) -> Result<(Vec<ModelStore>, Vec<RecordedEpisode>), RunError> {
        let episodes = self.episodes(rotations)?;
        let after: Vec<usize> = earlier.iter().map(|(e, _)| *e).collect();
        let (stores, recorded, snapshots, flops) = learn_episodes(self.object, episodes, &after);
        // Each checkpoint's counts first: a checkpoint without them is trained again by
        // a counting run.
        for ((snapshot, counted), (epochs, files)) in snapshots.iter().zip(earlier) {
            crate::flops::write_object(&files[0], self.object, *epochs, *counted)?;
            for (store, file) in snapshot.iter().zip(*files) {
                store.save(file)?;
            }
        }
        crate::flops::write_object(&files[0], self.object, rotations.len(), flops)?;
        for (store, file) in stores.iter().zip(files) {
            store.save(file)?;
        }
        Ok((stores, recorded))
    }

    /// Runs the object's episodes at `rotations` (in parallel: they do not depend on
    /// each other), in epoch order.
    pub(crate) fn episodes(
        &self,
        rotations: &[[f64; 3]],
    ) -> Result<Vec<crate::episode::TrainingEpisode>, RunError> {
        let object = self.object;
        rotations
            .par_iter()
            .enumerate()
            .map(|(epoch, rotation)| {
                with_env(self.backend, self.env_config, |env| {
                    let (config, index, record) = (self.config, self.index, self.record);
                    training_episode(env, config, object, index, epoch, *rotation, record).map_err(
                        |source| RunError::Episode {
                            context: format!("training '{object}', epoch {epoch}"),
                            source,
                        },
                    )
                })
            })
            .collect()
    }
}

/// Every object's models merged into one store per LM, in object order, and the
/// objects' recorded episodes.
fn merge(
    per_object: Vec<(Vec<ModelStore>, Vec<RecordedEpisode>)>,
    lms: usize,
) -> (Vec<ModelStore>, Vec<Vec<RecordedEpisode>>) {
    let mut stores: Vec<ModelStore> = (0..lms).map(|_| ModelStore::new()).collect();
    let mut recorded = Vec::new();
    for (singles, episodes) in per_object {
        for (store, single) in stores.iter_mut().zip(singles) {
            for model in single.models() {
                store.insert(model.clone());
            }
        }
        recorded.push(episodes);
    }
    (stores, recorded)
}

/// The checkpoint files of object `index` (one per training LM).
fn object_checkpoints(dir: &Path, index: usize, object: &str, lms: usize) -> Vec<PathBuf> {
    let name: String = object
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    (0..lms)
        .map(|lm| dir.join(format!("{index:03}-{name}-lm{lm}.tbsm")))
        .collect()
}
