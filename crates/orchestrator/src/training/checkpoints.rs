//! A training setup's files: its model files, its objects' checkpoints, and the
//! setups of the earlier epochs its training also writes (`[training] checkpoints`).

use crate::flops;
use std::path::PathBuf;

use environment::config::EnvConfig;
use learning_module::ModelStore;

use super::*;

/// The model files of a training setup and where its per-object checkpoints go.
pub(crate) struct Setup {
    pub(crate) env_config: EnvConfig,
    pub(crate) objects: Vec<String>,
    /// The rotations trained, in epoch order.
    pub(crate) rotations: Vec<[f64; 3]>,
    /// One per LM that learns.
    pub(crate) model_files: Vec<PathBuf>,
    pub(crate) checkpoint_dir: PathBuf,
    /// Per object (in order), its checkpoint files.
    pub(crate) checkpoints: Vec<Vec<PathBuf>>,
    /// The setups of `[training] checkpoints`: this one after fewer epochs, written by
    /// this one's training (ascending epochs).
    pub(crate) earlier: Vec<Setup>,
}

impl Setup {
    pub(crate) fn of(config: &ExperimentConfig, paths: &RunPaths) -> Result<Self, RunError> {
        let env_config = training_env_config(config, paths)?;
        let objects = objects(config, &env_config)?;
        let data = object_digests(&env_config, &objects)?;
        Self::with(config, paths, env_config, objects, &data)
    }

    pub(crate) fn with(
        config: &ExperimentConfig,
        paths: &RunPaths,
        env_config: EnvConfig,
        objects: Vec<String>,
        data: &[String],
    ) -> Result<Self, RunError> {
        let model_files = model_paths(config, &objects, data, &env_config, &paths.models_dir);
        let rotations = config
            .training_rotations()
            .map_err(|m| file_err(&model_files[0], m))?;
        let checkpoint_dir = checkpoint_dir(&model_files[0]);
        let checkpoints = (objects.iter().enumerate())
            .map(|(i, o)| object_checkpoints(&checkpoint_dir, i, o, model_files.len()))
            .collect();
        let earlier = match config.training.epochs {
            Some(_) => Vec::new(),
            None => (config.training.checkpoints.iter())
                .filter(|&&e| e < rotations.len())
                .map(|&e| {
                    let mut fewer = config.clone();
                    fewer.training.epochs = Some(e);
                    fewer.training.checkpoints.clear();
                    Self::with(&fewer, paths, env_config.clone(), objects.clone(), data)
                })
                .collect::<Result<_, _>>()?,
        };
        Ok(Self {
            env_config,
            objects,
            rotations,
            model_files,
            checkpoint_dir,
            checkpoints,
            earlier,
        })
    }

    /// Whether this setup's own model files are all there.
    pub(crate) fn model_files_exist(&self) -> bool {
        self.model_files.iter().all(|p| p.is_file())
    }

    /// The earlier epochs' setups whose model files are not all there.
    pub(crate) fn earlier_missing(&self) -> impl Iterator<Item = &Setup> {
        self.earlier.iter().filter(|e| !e.model_files_exist())
    }

    /// Whether object `i` is trained: its checkpoints are there, and each earlier
    /// epochs' checkpoint too unless that setup's model files are written.
    pub(crate) fn object_done(&self, i: usize) -> bool {
        self.checkpoints[i].iter().all(|p| p.is_file())
            && (self.earlier.iter()).all(|e| e.model_files_exist() || e.object_done(i))
    }

    /// The locks of this setup's model files and the earlier epochs' (shared among a
    /// sharded training's shards, else exclusive): no other training writes or removes
    /// their checkpoints meanwhile.
    pub(crate) fn lock_all(&self, shared: bool) -> Result<Vec<crate::lock::Lock>, RunError> {
        std::iter::once(self)
            .chain(&self.earlier)
            .map(|s| {
                let path = &s.model_files[0];
                let lock = match shared {
                    true => crate::lock::lock_model_shared(path),
                    false => crate::lock::lock_model(path),
                };
                lock.map_err(RunError::from)
            })
            .collect()
    }

    /// The config of an earlier epochs' setup of `config` (this setup's).
    pub(crate) fn earlier_config(config: &ExperimentConfig, earlier: &Setup) -> ExperimentConfig {
        let mut fewer = config.clone();
        fewer.training.epochs = Some(earlier.rotations.len());
        fewer.training.checkpoints.clear();
        fewer
    }

    /// Object `i`'s models: from its checkpoints when `resume` and they are there (and
    /// sound), else trained and checkpointed.
    pub(crate) fn object_models(
        &self,
        config: &ExperimentConfig,
        paths: &RunPaths,
        i: usize,
        resume: bool,
        progress: &(dyn Fn(Progress) + Sync),
    ) -> Result<(Vec<ModelStore>, Vec<RecordedEpisode>), RunError> {
        let files = &self.checkpoints[i];
        let object = &self.objects[i];
        // A counting run trains again an object checkpointed without its counts (the
        // same bytes: training is deterministic).
        let counted = || {
            !config.flops.count
                || files
                    .first()
                    .is_some_and(|f| flops::beside_model(f).is_file())
        };
        if resume && self.object_done(i) && counted() {
            if let Some(stores) = load_all(files, std::slice::from_ref(object))? {
                return Ok((stores, Vec::new()));
            }
        }
        let object = ObjectTraining {
            backend: paths.training_backend(),
            config,
            env_config: &self.env_config,
            object,
            index: i,
            record: paths.record.is_some(),
        };
        let earlier: Vec<(usize, &[PathBuf])> = (self.earlier.iter())
            .map(|e| (e.rotations.len(), e.checkpoints[i].as_slice()))
            .collect();
        let trained = object.train(&self.rotations, files, &earlier)?;
        progress(Progress::ObjectTrained);
        Ok(trained)
    }

    /// Sums the objects' operation counts (written beside their checkpoints) into
    /// `MODEL.flops.json` beside the first model file; when an object was trained
    /// without counting, says so and writes nothing.
    pub(crate) fn save_training_flops(&self) -> Result<(), RunError> {
        let objects = (self.checkpoints.iter())
            .map(|files| {
                files
                    .first()
                    .map_or(Ok(None), |f| flops::read(&flops::beside_model(f)))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let model = &self.model_files[0];
        match flops::sum_objects(model, &objects) {
            Some(total) => flops::write(&flops::beside_model(model), &total),
            None => {
                tracing::warn!(
                    "{}: training operations not counted: some objects were trained by a run \
                     that did not count them (train into an empty --models-dir to count)",
                    model.display()
                );
                Ok(())
            }
        }
    }

    /// The objects whose checkpoints are not all there.
    pub(crate) fn unfinished(&self) -> Vec<&str> {
        (0..self.objects.len())
            .filter(|&i| !self.object_done(i))
            .map(|i| self.objects[i].as_str())
            .collect()
    }

    /// Creates the folders of this setup's checkpoints and the earlier epochs'.
    pub(crate) fn create_checkpoint_dirs(&self) -> Result<(), RunError> {
        let dir = &self.checkpoint_dir;
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        self.earlier
            .iter()
            .try_for_each(Self::create_checkpoint_dirs)
    }

    /// Writes the model files of the earlier epochs from their objects' checkpoints
    /// (each removes its own checkpoints; [`Self::object_done`] then reads the file).
    pub(crate) fn save_earlier(&self, paths: &RunPaths, counting: bool) -> Result<(), RunError> {
        for earlier in self.earlier_missing() {
            let stores = from_checkpoints(earlier)?;
            if counting {
                earlier.save_training_flops()?;
            }
            save_models(earlier, &stores, paths)?;
        }
        Ok(())
    }
}
