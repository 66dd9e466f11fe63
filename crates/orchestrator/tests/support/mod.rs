//! Helpers shared by the orchestrator's integration tests (each test file uses a part).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use orchestrator::config::BackendKind;
use orchestrator::results::EpisodeResult;
use orchestrator::run::RunPaths;
use stream::{Line, Mode, StreamReader};

/// The parts of a result that do not depend on timing (the rotation error to a
/// micro-degree).
pub fn outcome(r: &EpisodeResult) -> String {
    format!(
        "{} {} {} {:?} {:?} {} {} {} {} {:?}",
        r.episode,
        r.object,
        r.terminal_state,
        r.performance,
        r.detected_object,
        r.matching_steps,
        r.env_steps,
        r.jumps,
        r.jumps_succeeded,
        r.rotation_error_deg.map(|e| (e * 1e6).round())
    )
}

/// The per-step timings of `r` were measured and fit in the episode: every median is
/// positive, at least half of the steps take the median or longer (so half the count
/// times the median is at most the episode's wall time), and the LM's mean times its
/// processed steps is at most the wall time. Fails on a unit slip (seconds for
/// milliseconds), a step timed twice or a part not timed.
pub fn assert_timings_fit_the_episode(r: &EpisodeResult) {
    let wall_ms = r.episode_secs * 1e3;
    let parts = [
        ("render", r.render_step_ms_median, r.env_steps),
        ("sensor module", r.sm_step_ms_median, r.env_steps),
        ("policy", r.policy_step_ms_median, r.env_steps),
        ("learning module", r.lm_step_ms_median, r.matching_steps),
    ];
    for (name, median_ms, steps) in parts {
        assert!(median_ms > 0.0, "{name}: no time measured: {r:?}");
        assert!(
            median_ms * steps as f64 / 2.0 <= wall_ms,
            "{name}: median {median_ms} ms x {steps} steps / 2 exceeds the episode's {wall_ms} ms"
        );
    }
    assert!(
        r.lm_step_ms_mean * r.matching_steps as f64 <= wall_ms,
        "LM mean {} ms x {} steps exceeds the episode's {wall_ms} ms",
        r.lm_step_ms_mean,
        r.matching_steps
    );
}

/// The read-only YCB objects beside the checkout (`../shared/ycb`).
pub fn ycb_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"))
}

/// Run paths under `root` (asset cache, model cache, results in `root/out`), without
/// YCB objects and without recording; tests set those fields as they need.
pub fn run_paths(root: &Path, out: &str) -> RunPaths {
    RunPaths {
        // MuJoCo where the build has it (the tests that need it require the feature).
        backend: orchestrator::backends::backend(BackendKind::Mujoco)
            .unwrap_or_else(|_| std::sync::Arc::new(env_raycast::RaycastBackend)),
        train_backend: None,
        ycb_dir: None,
        cache_dir: root.join("cache"),
        models_dir: root.join("models"),
        out_dir: root.join(out),
        record: None,
    }
}

/// The median distance between LM_0's consecutive sensed locations in the evaluation
/// episodes of a recorded run.
pub fn median_lm0_step_m(stream: &Path) -> f64 {
    let file = std::fs::File::open(stream).unwrap();
    let (_, mut reader) = StreamReader::new(std::io::BufReader::new(file)).unwrap();
    let (mut eval, mut last) = (false, None::<[f64; 3]>);
    let mut steps = Vec::new();
    while let Some(line) = reader.next_line().unwrap() {
        let s = match line {
            Line::EpisodeStart(e) => {
                eval = e.mode == Mode::Eval;
                last = None;
                continue;
            }
            Line::State(s) => s,
            _ => continue,
        };
        let (true, Some(x)) = (eval && s.lm == "LM_0" && s.on_object, s.location) else {
            continue;
        };
        if let Some(y) = last {
            steps.push(
                ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt(),
            );
        }
        last = Some(x);
    }
    steps.sort_by(f64::total_cmp);
    steps[steps.len() / 2]
}

/// Saccades move the sensed point far more per step than the 5-degree walk: the median
/// steps of a saccade run and of a walk run (from [`median_lm0_step_m`]), printed, and the
/// first at least twice the second.
pub fn assert_saccades_outpace_the_walk(saccade_step_m: f64, walk_step_m: f64) {
    eprintln!(
        "median step of the sensed point: saccades {:.1} mm, random walk {:.1} mm",
        saccade_step_m * 1e3,
        walk_step_m * 1e3
    );
    assert!(
        saccade_step_m > 2.0 * walk_step_m,
        "{saccade_step_m} vs {walk_step_m}"
    );
}
