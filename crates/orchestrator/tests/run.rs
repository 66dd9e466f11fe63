//! Whole-experiment behaviour on the real environment with two built-in objects:
//! parallel results equal serial ones, a finished run resumes without re-running, and a
//! killed training resumes from its per-object checkpoints.
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::path::Path;

use orchestrator::config::ExperimentConfig;
use orchestrator::run::{checkpoint_dir, interim_summaries, run_experiment, train, Progress};

mod support;
use support::{outcome, run_paths as paths};

const CONFIG: &str = r#"
name = "tiny"
seed = 7
traced_episodes = 0
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "full"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 40, max_total_steps = 300 }
"#;

#[test]
fn parallel_equals_serial_and_a_finished_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny.toml")).unwrap();
    let serial_paths = paths(dir.path(), "serial");
    let serial = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| run_experiment(&config, &serial_paths, &|_| {}))
        .unwrap();
    let parallel = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| run_experiment(&config, &paths(dir.path(), "parallel"), &|_| {}))
        .unwrap();
    assert_eq!(serial.episodes.len(), 2);
    let a: Vec<String> = serial.episodes.iter().map(outcome).collect();
    let b: Vec<String> = parallel.episodes.iter().map(outcome).collect();
    assert_eq!(a, b);
    // The models were trained once and reused by the second run (same training setup).
    assert_eq!(
        std::fs::read_dir(dir.path().join("models"))
            .unwrap()
            .count(),
        1
    );
    assert_eq!(parallel.summaries[0].train_secs, 0.0);

    // Resuming a finished run re-runs nothing and reports the same episodes.
    let lines_before =
        std::fs::read_to_string(serial_paths.out_dir.join("episodes.jsonl")).unwrap();
    let resumed = run_experiment(&config, &serial_paths, &|_| {}).unwrap();
    let lines_after = std::fs::read_to_string(serial_paths.out_dir.join("episodes.jsonl")).unwrap();
    assert_eq!(lines_before, lines_after);
    let c: Vec<String> = resumed.episodes.iter().map(outcome).collect();
    assert_eq!(a, c);

    // A killed run leaves a cut-off last line: that episode runs again, the rest is kept.
    let mut lines: Vec<&str> = lines_before.lines().collect();
    let last = lines.pop().unwrap();
    let cut = format!("{}\n{}", lines.join("\n"), &last[..last.len() / 2]);
    std::fs::write(serial_paths.out_dir.join("episodes.jsonl"), cut).unwrap();
    let repaired = run_experiment(&config, &serial_paths, &|_| {}).unwrap();
    let d: Vec<String> = repaired.episodes.iter().map(outcome).collect();
    assert_eq!(a, d);

    // An interim report of the folder summarises the same episodes (run time unknown).
    let (interim, interim_episodes) = interim_summaries(&config, &serial_paths.out_dir).unwrap();
    assert_eq!(interim.len(), 1);
    let (i, r) = (&interim[0], &repaired.summaries[0]);
    assert_eq!(
        (
            i.episodes,
            i.accuracy_pct,
            i.median_match_steps,
            i.rotation_error_mean_deg
        ),
        (
            r.episodes,
            r.accuracy_pct,
            r.median_match_steps,
            r.rotation_error_mean_deg
        )
    );
    assert_eq!(i.wall_secs, 0.0);
    assert!(i.options.contains("interim"), "{}", i.options);
    assert_eq!(interim_episodes.iter().map(outcome).collect::<Vec<_>>(), a);

    // A changed config is refused in the same results folder, by a run and a report.
    let mut changed = config.clone();
    changed.seed = 8;
    let err = run_experiment(&changed, &serial_paths, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("config changed"), "{err}");
    let err = interim_summaries(&changed, &serial_paths.out_dir)
        .unwrap_err()
        .to_string();
    assert!(err.contains("another version of the config"), "{err}");
}

/// A training killed after its first object resumes from that object's checkpoint: only
/// the second object is trained, and the model file equals an uninterrupted run's.
#[test]
fn a_killed_training_resumes_from_its_object_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny.toml")).unwrap();
    let whole_paths = paths(dir.path().join("whole").as_path(), "out");
    let whole = train(&config, &whole_paths, &|_| {}).unwrap();
    let files: Vec<_> = std::fs::read_dir(&whole_paths.models_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    // A finished training leaves its model file and no checkpoints.
    assert_eq!(files.len(), 1, "{files:?}");
    let model_file = &files[0];
    assert!(!checkpoint_dir(model_file).exists());
    let models = whole.stores[0].models();
    assert_eq!(models.len(), 2);

    // What a run killed after finishing the mug leaves: the mug's checkpoint only.
    let resumed_paths = paths(dir.path().join("resumed").as_path(), "out");
    let name = model_file.file_name().unwrap();
    let checkpoints = checkpoint_dir(&resumed_paths.models_dir.join(name));
    std::fs::create_dir_all(&checkpoints).unwrap();
    let mug = models.iter().find(|m| m.id() == "mug").unwrap();
    let mut first = learning_module::ModelStore::new();
    first.insert(mug.clone());
    first.save(&checkpoints.join("000-mug-lm0.tbsm")).unwrap();

    let events = std::sync::Mutex::new(Vec::new());
    train(&config, &resumed_paths, &|e| {
        let label = match e {
            Progress::TrainingStarted { objects, done } => format!("start {objects} {done}"),
            Progress::ObjectTrained => "trained".to_owned(),
            _ => "other".to_owned(),
        };
        events.lock().unwrap().push(label);
    })
    .unwrap();
    assert_eq!(*events.lock().unwrap(), ["start 2 1", "trained"]);
    assert_eq!(
        std::fs::read(resumed_paths.models_dir.join(name)).unwrap(),
        std::fs::read(model_file).unwrap(),
        "the resumed training's model file differs from the uninterrupted one"
    );
    assert!(!checkpoints.exists());
}

/// Training episodes run in parallel, those of one object too, and are learned in epoch
/// order: the model file is the one a single worker writes. The surface agent, whose
/// motor-only steps skip the curvature fit, and the distant agent's spiral scan.
#[test]
fn parallel_training_writes_the_serial_model_file() {
    for agent in ["surface", "distant"] {
        let text = format!(
            "name = \"t\"\nseed = 3\n[objects]\nsource = \"builtin\"\nlist = \"custom\"\n\
             names = [\"mug\", \"banana\"]\n[training]\nagent = \"{agent}\"\n\
             rotations = \"custom\"\n\
             rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0], [90.0, 0.0, 0.0]]\n\
             num_exploratory_steps = 150\n[[evaluation]]\nagent = \"{agent}\"\n\
             rotations = \"evaluation_5\"\n"
        );
        let config = ExperimentConfig::parse(&text, Path::new("t.toml")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let model = |threads: usize, name: &str| {
            let mut p = paths(dir.path(), name);
            p.models_dir = dir.path().join(format!("models-{name}"));
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| train(&config, &p, &|_| {}))
                .unwrap();
            let file = std::fs::read_dir(&p.models_dir)
                .unwrap()
                .next()
                .unwrap()
                .unwrap()
                .path();
            std::fs::read(file).unwrap()
        };
        assert!(
            model(1, "serial") == model(2, "parallel"),
            "{agent}: the two-worker training wrote another model file"
        );
    }
}

/// A quick experiment on the built-in objects `names` (a TOML array): one training
/// rotation, one evaluation rotation near it.
fn one_rotation_config(names: &str) -> ExperimentConfig {
    let text = format!(
        "name = \"t\"\n[objects]\nsource = \"builtin\"\nlist = \"custom\"\nnames = {names}\n\
         [training]\nagent = \"distant\"\nrotations = \"custom\"\n\
         rotations_euler_xyz_deg = [[0.0, 0.0, 0.0]]\n[[evaluation]]\nagent = \"distant\"\n\
         rotations = \"custom\"\nrotations_euler_xyz_deg = [[0.0, 10.0, 0.0]]\n"
    );
    ExperimentConfig::parse(&text, Path::new("t.toml")).unwrap()
}

/// Issue 22 item 4: a model file found under this training setup's name but holding
/// other objects' models is an error naming the file, never loaded as this setup's.
#[test]
fn a_model_file_of_other_objects_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = paths(dir.path(), "out");
    let file = |names: &str| {
        let config = one_rotation_config(names);
        train(&config, &p, &|_| {}).unwrap();
        let mut files: Vec<_> = std::fs::read_dir(&p.models_dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|f| f.extension().is_some_and(|x| x == "tbsm"))
            .collect();
        files.sort_by_key(|f| std::fs::metadata(f).unwrap().modified().unwrap());
        (config, files.pop().unwrap())
    };
    let (_, mug_banana) = file(r#"["mug", "banana"]"#);
    let (config, mug) = file(r#"["mug"]"#);
    assert_ne!(mug, mug_banana);
    std::fs::copy(&mug_banana, &mug).unwrap();
    let Err(err) = train(&config, &p, &|_| {}) else {
        panic!("the wrong models were loaded");
    };
    let err = err.to_string();
    assert!(
        err.contains(&mug.display().to_string()) && err.contains("trained on other data"),
        "{err}"
    );
}

/// Issue 22 item 8: a damaged model file is moved aside as `NAME.corrupt` (named in a
/// warning) and the models are trained again, instead of an error that asks for the
/// file to be deleted by hand.
#[test]
fn a_damaged_model_file_is_moved_aside_and_retrained() {
    let config = one_rotation_config(r#"["mug"]"#);
    let dir = tempfile::tempdir().unwrap();
    let p = paths(dir.path(), "out");
    train(&config, &p, &|_| {}).unwrap();
    let model = std::fs::read_dir(&p.models_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|f| f.extension().is_some_and(|x| x == "tbsm"))
        .unwrap();
    let good = std::fs::read(&model).unwrap();
    let mut bad = good.clone();
    let middle = bad.len() / 2;
    bad[middle] ^= 0x55;
    std::fs::write(&model, &bad).unwrap();
    let cached = std::sync::atomic::AtomicBool::new(false);
    train(&config, &p, &|e| {
        if matches!(e, Progress::ModelsCached { .. }) {
            cached.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    })
    .unwrap();
    assert!(!cached.into_inner(), "the damaged file was used");
    let aside = model.with_file_name(format!(
        "{}.corrupt",
        model.file_name().unwrap().to_string_lossy()
    ));
    assert_eq!(std::fs::read(&aside).unwrap(), bad);
    assert_eq!(
        std::fs::read(&model).unwrap(),
        good,
        "retraining gives the same file"
    );
}

/// Issue 22 item 3: a second run on the same results folder, or training the same model
/// file, is refused at once with the holder's process id and what to do.
#[test]
fn a_second_run_on_a_held_folder_or_model_is_refused() {
    let config = one_rotation_config(r#"["mug"]"#);
    let dir = tempfile::tempdir().unwrap();
    let p = paths(dir.path(), "out");
    std::fs::create_dir_all(&p.out_dir).unwrap();
    let pid = format!("process {}", std::process::id());
    let held = orchestrator::lock::lock_results_folder(&p.out_dir).unwrap();
    let Err(err) = run_experiment(&config, &p, &|_| {}) else {
        panic!("a second run used a held results folder");
    };
    let err = err.to_string();
    assert!(err.contains(&pid) && err.contains("--out"), "{err}");
    drop(held);
    // The model file: held as while another run trains it.
    let objects = vec!["mug".to_owned()];
    let env = orchestrator::run::training_env_config(&config, &p).unwrap();
    let data = orchestrator::run::object_digests(&env, &objects).unwrap();
    let model = orchestrator::run::model_path(&config, &objects, &data, &env, &p.models_dir);
    std::fs::create_dir_all(&p.models_dir).unwrap();
    let held = orchestrator::lock::lock_model(&model).unwrap();
    let Err(err) = train(&config, &p, &|_| {}) else {
        panic!("a second training wrote a held model");
    };
    let err = err.to_string();
    assert!(err.contains(&pid) && err.contains("--models-dir"), "{err}");
    drop(held);
    run_experiment(&config, &p, &|_| {}).expect("free once released");
}

/// A copy of the real YCB mug under `root/name/025_mug`, without the files in `skip`.
fn mug_copy(root: &Path, name: &str, skip: &[&str]) -> std::path::PathBuf {
    let from = support::ycb_dir().join("025_mug/google_16k");
    let to = root.join(name).join("025_mug/google_16k");
    std::fs::create_dir_all(&to).unwrap();
    for entry in std::fs::read_dir(&from).unwrap() {
        let entry = entry.unwrap();
        if !skip.contains(&entry.file_name().to_str().unwrap()) {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
    root.join(name)
}

fn model_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|f| f.extension().is_some_and(|x| x == "tbsm"))
        .collect();
    files.sort();
    files
}

/// Issue 22 item 1: the asset and model caches follow the content of the YCB files under
/// the `--ycb-dir` given now. A copy lacking the mug's texture is reported (it used to be
/// served from the first folder's import); a copy with another texture trains models of
/// its own; an identical copy elsewhere reuses the first models.
#[test]
fn the_caches_follow_the_ycb_data_not_the_folder_first_imported() {
    let text = "name = \"t\"\n[objects]\nsource = \"ycb\"\nlist = \"custom\"\n\
                names = [\"mug\"]\n[training]\nagent = \"distant\"\nrotations = \"custom\"\n\
                rotations_euler_xyz_deg = [[0.0, 0.0, 0.0]]\n[[evaluation]]\n\
                agent = \"distant\"\nrotations = \"custom\"\n\
                rotations_euler_xyz_deg = [[0.0, 10.0, 0.0]]\n";
    let config = ExperimentConfig::parse(text, Path::new("t.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut p = paths(dir.path(), "out");
    let train_on = |p: &orchestrator::run::RunPaths| {
        let cached = std::sync::atomic::AtomicBool::new(false);
        let result = train(&config, p, &|e| {
            if matches!(e, Progress::ModelsCached { .. }) {
                cached.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        });
        result.map(|_| cached.into_inner())
    };
    p.ycb_dir = Some(mug_copy(dir.path(), "a", &[]));
    assert!(!train_on(&p).unwrap());
    let first = model_files(&p.models_dir);
    assert_eq!(first.len(), 1);

    let lacking = mug_copy(dir.path(), "b", &["texture_map.jpg"]);
    p.ycb_dir = Some(lacking.clone());
    let Err(err) = train_on(&p) else {
        panic!("a folder without the mug's texture was served from the cache");
    };
    let err = format!("{err:#}");
    assert!(
        err.contains("texture_map.jpg") && err.contains(&lacking.display().to_string()),
        "{err}"
    );
    assert_eq!(model_files(&p.models_dir), first);

    let other = mug_copy(dir.path(), "c", &["texture_map.jpg"]);
    std::fs::copy(
        support::ycb_dir().join("029_plate/google_16k/texture_map.jpg"),
        other.join("025_mug/google_16k/texture_map.jpg"),
    )
    .unwrap();
    p.ycb_dir = Some(other);
    assert!(!train_on(&p).unwrap(), "other data: trained, not loaded");
    assert_eq!(model_files(&p.models_dir).len(), 2);

    p.ycb_dir = Some(mug_copy(dir.path(), "d", &[]));
    assert!(train_on(&p).unwrap(), "the same data elsewhere: loaded");
    assert_eq!(model_files(&p.models_dir).len(), 2);
}

/// Counts the `episode_end` lines of each mode in the stream being written beside
/// `target` (its temporary file `.NAME.XXXXXX.tmp`), or `None` if there is none.
fn episodes_in_partial_stream(target: &Path) -> Option<(usize, usize)> {
    let name = target.file_name()?.to_str()?;
    let tmp = std::fs::read_dir(target.parent()?)
        .ok()?
        .map(|e| e.unwrap().path())
        .find(|p| {
            let n = p.file_name().unwrap().to_str().unwrap();
            n.starts_with(&format!(".{name}.")) && n.ends_with(".tmp")
        })?;
    let text = std::fs::read_to_string(tmp).ok()?;
    let count = |mode: &str| {
        text.lines()
            .filter(|l| l.contains("\"t\":\"episode_end\"") && l.contains(mode))
            .count()
    };
    Some((count("\"mode\":\"train\""), count("\"mode\":\"eval\"")))
}

/// Issue 22 item 2: `--record` is checked before any work and the stream is written as
/// the run goes: the training episodes when training ends, each evaluation episode by
/// the time it is reported; the target appears, whole, only at the end.
#[test]
fn the_stream_is_written_as_the_run_goes() {
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("run.jsonl");

    // A target in a missing folder is refused before anything is trained or written.
    let mut p = paths(dir.path(), "out");
    p.record = Some(dir.path().join("no/such/run.jsonl"));
    let trained = std::sync::atomic::AtomicBool::new(false);
    let Err(err) = run_experiment(&config, &p, &|e| {
        if matches!(e, Progress::TrainingStarted { .. }) {
            trained.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }) else {
        panic!("a stream into a missing folder was accepted");
    };
    assert!(err.to_string().contains("no/such"), "{err}");
    assert!(!trained.into_inner(), "training started before the check");
    assert!(!p.models_dir.exists());

    p.record = Some(target.clone());
    let seen = std::sync::Mutex::new(Vec::new());
    // One worker: the k-th reported episode is the k-th in the file.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let run = pool
        .install(|| {
            run_experiment(&config, &p, &|e| {
                if matches!(e, Progress::EpisodeFinished(_)) {
                    assert!(!target.exists(), "the target appeared before the end");
                    seen.lock()
                        .unwrap()
                        .push(episodes_in_partial_stream(&target));
                }
            })
        })
        .unwrap();
    let seen = seen.into_inner().unwrap();
    let evaluated = run.episodes.len();
    assert_eq!(
        seen,
        (1..=evaluated).map(|k| Some((4, k))).collect::<Vec<_>>(),
        "2 objects x 2 training rotations, then one more evaluation episode each time"
    );
    assert!(target.is_file());
    assert_eq!(
        episodes_in_partial_stream(&target),
        None,
        "no temporary file left"
    );
}
