//! Issue 22: a run killed by SIGKILL in training and in evaluation, and resumed each
//! time, ends with the episodes and model file of an uninterrupted run. The full soak is
//! `cargo xtask kill-soak` (quick, 10 kills); this is its shortened form for the suite:
//! three built-in objects, six kills.

use std::process::Command;

const CONFIG: &str = r#"
name = "soak"
seed = 11
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana", "bowl"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 20.0, 0.0], [0.0, 100.0, 0.0], [30.0, 0.0, 0.0]]
noise = "full"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 60, max_total_steps = 300 }
"#;

#[test]
fn a_run_killed_in_training_and_evaluation_resumes_to_the_same_results() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("soak.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let soak = dir.path().join("soak");
    let output = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .arg("kill-soak")
        .arg("--config")
        .arg(&config)
        .args(["--kills", "6", "--seed", "3", "--threads", "2"])
        .arg("--dir")
        .arg(&soak)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(soak.join("soak.json")).unwrap()).unwrap();
    assert_eq!(report["episodes"], 9, "{report:#}");
    assert_eq!(report["episodes_equal"], true, "{report:#}");
    assert_eq!(report["models_equal"], true, "{report:#}");
    let phases: Vec<&str> = report["kills"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["phase"].as_str().unwrap())
        .collect();
    assert!(
        phases.contains(&"training") && phases.contains(&"evaluation"),
        "kills landed in {phases:?}"
    );
}
