//! Continual learning (the paper's Fig. 7b, ALGORITHM.md 8.8): the objects are learned
//! one per task, in alphabetical order, into one memory; after task `t` the memory holds
//! the first `t + 1` objects, and a continual condition evaluates it on them.
//!
//! Learning an object changes only that object's model (the test
//! `tests/continual.rs` checks it, and that the memory after the last task is the
//! batch-trained one), so the memory after task `t` is also the batch models of the
//! first `t + 1` objects. The task-by-task training writes each task's model as the
//! per-object checkpoint the batch training writes, and the same model file at the end:
//! either training resumes or reuses the other's.

use std::sync::Arc;
use std::time::Instant;

use learning_module::ModelStore;

use crate::config::{task_order, ExperimentConfig};
use crate::episode::learn_into;
use crate::setup::{file_err, Progress, RunError, RunPaths};
use crate::training::{load_all, save_models, train, ObjectTraining, Setup, Trained};

/// The memory after task `task`: the models of the first `task + 1` objects of `order`,
/// in the order they were learned.
pub fn memory_after_task(store: &ModelStore, order: &[String], task: usize) -> ModelStore {
    let mut memory = ModelStore::new();
    for object in &order[..=task] {
        if let Some(model) = store.get(object) {
            memory.insert(model.clone());
        }
    }
    memory
}

/// Trains `config`'s objects task by task, in [`task_order`], into one memory, writing
/// each task's model as its object's checkpoint (a killed training resumes after the
/// last finished task) and at the end the model file of `config`'s training setup, in
/// the object list's order (the file [`train`] writes). A cached model file is loaded
/// instead.
pub fn train_tasks(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Trained, RunError> {
    paths.check_backends(config)?;
    let setup = Setup::of(config, paths)?;
    if setup.model_files_exist() || paths.record.is_some() {
        return train(config, paths, progress);
    }
    if setup.model_files.len() != 1 {
        let m = "continual learning is implemented for one learning module";
        return Err(file_err(&setup.model_files[0], m));
    }
    let _model = crate::lock::lock_model(&setup.model_files[0])?;
    let done = (setup.checkpoints.iter())
        .filter(|files| files.iter().all(|p| p.is_file()))
        .count();
    progress(Progress::TrainingStarted {
        objects: setup.objects.len(),
        done,
    });
    setup.create_checkpoint_dirs()?;
    let started = Instant::now();
    let mut memory = vec![ModelStore::new()];
    for object in task_order(&setup.objects) {
        let index = (setup.objects.iter())
            .position(|o| *o == object)
            .expect("the task order holds the objects");
        let files = &setup.checkpoints[index];
        // A counting run trains again a task checkpointed without its counts.
        let counted = !config.flops.count || crate::flops::beside_model(&files[0]).is_file();
        let finished = match files.iter().all(|p| p.is_file()) && counted {
            true => load_all(files, std::slice::from_ref(&object))?,
            false => None,
        };
        if let Some(stores) = finished {
            for model in stores[0].models() {
                memory[0].insert(model.clone());
            }
            continue;
        }
        let training = ObjectTraining {
            backend: paths.training_backend(),
            config,
            env_config: &setup.env_config,
            object: &object,
            index,
            record: false,
        };
        let episodes = training.episodes(&setup.rotations)?;
        let (_, _, flops) = learn_into(&mut memory, &object, episodes, &[]);
        crate::flops::write_object(&files[0], &object, setup.rotations.len(), flops)?;
        let mut task = ModelStore::new();
        task.insert(
            memory[0]
                .get(&object)
                .expect("a task's object is learned")
                .clone(),
        );
        task.save(&files[0])?;
        progress(Progress::ObjectTrained);
    }
    let in_list_order = in_order(&memory[0], &setup.objects);
    if config.flops.count {
        setup.save_training_flops()?;
    }
    save_models(&setup, std::slice::from_ref(&in_list_order), paths)?;
    Ok(Trained {
        stores: vec![Arc::new(in_list_order)],
        secs: started.elapsed().as_secs_f64(),
        recorded: Vec::new(),
    })
}

/// The models of `memory` in the order of `objects` (the batch training's).
fn in_order(memory: &ModelStore, objects: &[String]) -> ModelStore {
    let mut store = ModelStore::new();
    for object in objects {
        if let Some(model) = memory.get(object) {
            store.insert(model.clone());
        }
    }
    store
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::evaluated_tasks;

    #[test]
    fn tasks_are_alphabetical_and_evaluated_every_kth_and_last() {
        let objects: Vec<String> = ["mug", "banana", "bowl"].map(String::from).to_vec();
        assert_eq!(task_order(&objects), ["banana", "bowl", "mug"]);
        assert_eq!(evaluated_tasks(77, 1).len(), 77);
        assert_eq!(evaluated_tasks(10, 4), [3, 7, 9]);
        assert_eq!(evaluated_tasks(8, 4), [3, 7]);
        assert_eq!(evaluated_tasks(3, 5), [2]);
    }
}
