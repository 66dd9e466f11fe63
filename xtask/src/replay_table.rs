//! The replay's table (STREAM.md "Report"): one row per evaluation episode beside the
//! recording run's outcome, then the totals. Printed by `cargo xtask replay`;
//! `orchestrator::replay` only computes the report.

use std::io::Write;

use orchestrator::replay::ReplayReport;

/// Writes the per-episode table and the totals of `report` to `w`.
pub fn print(report: &ReplayReport, w: &mut impl Write) -> std::io::Result<()> {
    print_episodes(report, w)?;
    writeln!(w)?;
    print_totals(report, w)
}

fn opt(v: &Option<String>) -> String {
    v.clone().unwrap_or_else(|| "-".into())
}

fn ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// The header and one row per episode, beside the recording run's outcome.
fn print_episodes(report: &ReplayReport, w: &mut impl Write) -> std::io::Result<()> {
    writeln!(
        w,
        "{:>4}  {:<16} {:<16} {:<3} {:<9} {:>5} | {:<16} {:<12} {:>9} {:<5} | {:>9} {:>10}",
        "ep",
        "object",
        "detected",
        "ok",
        "terminal",
        "steps",
        "ref_detected",
        "ref_terminal",
        "ref_steps",
        "agree",
        "lm_ms_med",
        "lm_ms_mean"
    )?;
    for e in &report.per_episode {
        let (rd, rt, rs, agree) = match &e.reference {
            Some(r) => {
                let same = r.detected_object == e.detected_object
                    && r.terminal_state == e.terminal_state
                    && r.steps == e.steps;
                (
                    opt(&r.detected_object),
                    r.terminal_state.as_str().to_owned(),
                    r.steps.to_string(),
                    if same { "yes" } else { "no" },
                )
            }
            None => ("-".into(), "-".into(), "-".into(), "-"),
        };
        writeln!(
            w,
            "{:>4}  {:<16} {:<16} {:<3} {:<9} {:>5} | {:<16} {:<12} {:>9} {:<5} | {:>9} {:>10}{}",
            e.episode,
            e.object,
            opt(&e.detected_object),
            if e.correct { "yes" } else { "no" },
            e.terminal_state.as_str(),
            e.steps,
            rd,
            rt,
            rs,
            agree,
            ms(e.lm_step_ms_median),
            ms(e.lm_step_ms_mean),
            if e.stream_exhausted {
                "  (stream exhausted)"
            } else {
                ""
            },
        )?;
    }
    Ok(())
}

/// The totals: accuracy, steps, timings and agreement with the recording run.
fn print_totals(report: &ReplayReport, w: &mut impl Write) -> std::io::Result<()> {
    let pct = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1} %"));
    writeln!(w, "episodes              {}", report.episodes)?;
    writeln!(w, "correct               {}", report.correct)?;
    writeln!(w, "accuracy              {:.2} %", report.accuracy_pct)?;
    writeln!(
        w,
        "steps                 mean {}  median {}",
        report.mean_steps.map_or("-".into(), |v| format!("{v:.2}")),
        report.median_steps.map_or("-".into(), |v| format!("{v}"))
    )?;
    writeln!(
        w,
        "LM ms per step        median {}  mean {}",
        ms(report.lm_step_ms_median),
        ms(report.lm_step_ms_mean)
    )?;
    writeln!(
        w,
        "training s per object {}",
        report
            .train_secs_per_object
            .map_or("-".into(), |v| format!("{v:.3}"))
    )?;
    let a = &report.agreement_pct;
    writeln!(
        w,
        "agreement             detected object {}  terminal state {}  steps {}",
        pct(a.detected_object),
        pct(a.terminal_state),
        pct(a.steps)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_its_header_and_totals() {
        let report: ReplayReport = serde_json::from_value(serde_json::json!({
            "stream": "run.jsonl",
            "episodes": 1,
            "correct": 1,
            "accuracy_pct": 100.0,
            "median_steps": 12,
            "mean_steps": 12.0,
            "lm_step_ms_median": 0.5,
            "lm_step_ms_mean": 0.6,
            "train_secs_per_object": 0.1,
            "agreement_pct": {"detected_object": 100.0, "terminal_state": 100.0, "steps": 100.0},
            "per_episode": [{
                "episode": 3, "object": "mug", "detected_object": "mug", "correct": true,
                "terminal_state": "match", "performance": "correct", "steps": 12,
                "rotation_error_deg": 1.0, "lm_step_ms_median": 0.5, "lm_step_ms_mean": 0.6,
                "stream_exhausted": false,
                "ref": {"detected_object": "mug", "terminal_state": "match", "steps": 12}
            }]
        }))
        .unwrap();
        let mut out = Vec::new();
        print(&report, &mut out).unwrap();
        let table = String::from_utf8(out).unwrap();
        let mut lines = table.lines();
        assert!(lines.next().unwrap().contains("ref_detected"));
        let row = lines.next().unwrap();
        assert!(
            row.contains("mug") && row.contains("yes") && row.contains("match"),
            "{row}"
        );
        assert!(table.contains("accuracy              100.00 %"), "{table}");
        assert!(table.contains("terminal state 100.0 %"), "{table}");
    }
}
