//! Issue 25: a run split into shards (`run-benchmark --shard I/N`) and merged (`merge`)
//! equals the unsharded run: the same model file bytes, the same episodes in every field
//! but the timings. The merge refuses, naming it, a missing episode; bad shards and
//! results folders of mixed kinds are refused with what was expected. Renders with
//! MuJoCo (EGL).

mod support;

use std::path::Path;

use support::{episodes_without_timings, model_files, xtask};

const CONFIG: &str = r#"
name = "shards"
seed = 5
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana", "bowl", "spoon"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 20.0, 0.0], [30.0, 0.0, 0.0]]
noise = "full"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 60, max_total_steps = 300 }
"#;

fn run(config: &Path, out: &Path, models: &Path, extra: &[&str]) -> std::process::Output {
    xtask(
        &[
            &["run-benchmark", &config.to_string_lossy()],
            &["--out", &out.to_string_lossy()],
            &["--models-dir", &models.to_string_lossy()],
            &["--threads", "2"],
            extra,
        ]
        .concat(),
    )
}

fn ok(output: std::process::Output) -> String {
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(output.status.success(), "{text}");
    text
}

fn refused(output: std::process::Output) -> String {
    let text = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(
        !output.status.success(),
        "expected a refusal, got success:\n{text}"
    );
    text
}

#[test]
fn three_shards_merge_to_the_unsharded_run_and_a_missing_episode_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("shards.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let (whole, whole_models) = (dir.path().join("whole"), dir.path().join("whole-models"));
    ok(run(&config, &whole, &whole_models, &[]));
    // The same run in two stages: the evaluation stage of an unsharded run is the whole
    // evaluation, so it writes the report.
    let staged = dir.path().join("staged");
    ok(run(&config, &staged, &whole_models, &["--stage", "train"]));
    assert!(!staged.join("summary.md").exists());
    ok(run(
        &config,
        &staged,
        &whole_models,
        &["--stage", "evaluate"],
    ));
    for file in ["summary.md", "summary.json"] {
        assert!(staged.join(file).is_file(), "{file} of the staged run");
    }
    assert_eq!(
        episodes_without_timings(&staged.join("episodes.jsonl")),
        episodes_without_timings(&whole.join("episodes.jsonl"))
    );

    let (out, models) = (
        dir.path().join("sharded"),
        dir.path().join("sharded-models"),
    );
    // Shard 0 alone trains its objects (0 and 3), then cannot evaluate without the
    // others' models, and says which are missing.
    let early = refused(run(&config, &out, &models, &["--shard", "0/3"]));
    assert!(
        early.contains("the models of banana, bowl are not trained yet"),
        "{early}"
    );
    for shard in ["1/3", "2/3"] {
        ok(run(
            &config,
            &out,
            &models,
            &["--shard", shard, "--stage", "train"],
        ));
    }
    // Shard 0 again: its training resumes from its checkpoints (nothing to do), then it
    // evaluates; the others evaluate only.
    ok(run(&config, &out, &models, &["--shard", "0/3"]));
    for shard in ["1/3", "2/3"] {
        ok(run(
            &config,
            &out,
            &models,
            &["--shard", shard, "--stage", "evaluate"],
        ));
    }
    let merge = |out: &Path| {
        xtask(&[
            "merge",
            &out.to_string_lossy(),
            "--models-dir",
            &models.to_string_lossy(),
        ])
    };
    ok(merge(&out));
    assert_eq!(model_files(&models), model_files(&whole_models));
    let merged = episodes_without_timings(&out.join("episodes.jsonl"));
    assert_eq!(merged.len(), 8);
    assert_eq!(
        merged,
        episodes_without_timings(&whole.join("episodes.jsonl"))
    );
    for file in ["summary.md", "summary.json", "shards.config.json"] {
        assert!(out.join(file).is_file(), "{file}");
    }
    // Merging again gives the same; without shard 1's last episode it is refused.
    ok(merge(&out));
    assert_eq!(
        merged,
        episodes_without_timings(&out.join("episodes.jsonl"))
    );
    let shard1 = out.join("episodes.shard-1-of-3.jsonl");
    let text = std::fs::read_to_string(&shard1).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let last: serde_json::Value = serde_json::from_str(lines.pop().unwrap()).unwrap();
    std::fs::write(&shard1, lines.join("\n") + "\n").unwrap();
    let missing = refused(merge(&out));
    let expected = format!("episode {} of condition", last["episode"]);
    assert!(
        missing.contains(&expected) && missing.contains("run shard 1/3 again"),
        "{missing}"
    );
}

#[test]
fn bad_shards_and_mixed_results_folders_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("shards.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let models = dir.path().join("models");
    let out = dir.path().join("out");
    for (shard, expected) in [
        (
            "3/3",
            "the shard index must be below the number of shards (0 to 2)",
        ),
        ("0/0", "a run has at least one shard"),
        ("one/3", "expected I/N"),
    ] {
        let e = refused(run(&config, &out, &models, &["--shard", shard]));
        assert!(e.contains(expected), "--shard {shard}: {e}");
    }
    let mut outside = std::process::Command::new(env!("CARGO_BIN_EXE_xtask"));
    for var in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
    ] {
        outside.env_remove(var);
    }
    let slurm = refused(
        outside
            .args([
                "run-benchmark",
                &config.to_string_lossy(),
                "--shard",
                "slurm",
            ])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap(),
    );
    assert!(slurm.contains("SLURM_ARRAY_TASK_ID is not set"), "{slurm}");

    // A folder with shards of 3 that are not merged: no unsharded run, no shard of 2.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("shards.shard-0-of-3.config.json"), "{}").unwrap();
    let whole = refused(run(&config, &out, &models, &[]));
    assert!(whole.contains("not merged yet"), "{whole}");
    let other_count = refused(run(&config, &out, &models, &["--shard", "1/2"]));
    assert!(other_count.contains("in 3 shards"), "{other_count}");
    // A shard of another version of the config.
    let differs = refused(run(
        &config,
        &out,
        &models,
        &["--shard", "1/3", "--stage", "train"],
    ));
    assert!(
        differs.contains("another version of the config"),
        "{differs}"
    );

    // A folder with an unsharded run takes no shard.
    let unsharded = dir.path().join("unsharded");
    std::fs::create_dir_all(&unsharded).unwrap();
    std::fs::write(unsharded.join("shards.config.json"), "{}").unwrap();
    let mixed = refused(run(&config, &unsharded, &models, &["--shard", "0/3"]));
    assert!(
        mixed.contains("holds an unsharded (or already merged) run"),
        "{mixed}"
    );
    // Nothing to merge, and a merge of a folder missing a shard names it.
    let nothing = refused(xtask(&["merge", &unsharded.to_string_lossy()]));
    assert!(nothing.contains("holds no shards"), "{nothing}");
    let never = refused(xtask(&["merge", &out.to_string_lossy()]));
    assert!(never.contains("shard 2/3 of 'shards' never ran"), "{never}");

    // `slurm submit` without Slurm's commands says so before writing anything.
    let no_slurm = std::process::Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["slurm", "submit", "--shards", "2", "--out"])
        .arg(dir.path().join("never"))
        .env("PATH", dir.path().join("no-such-bin"))
        .output()
        .unwrap();
    let e = refused(no_slurm);
    assert!(e.contains("sbatch is not installed"), "{e}");
    assert!(!dir.path().join("never").exists());
}
