//! The observation stream of STREAM.md, format version 1: JSON Lines with a `header`,
//! then episodes of `episode_start`, `state` and `episode_end` lines. It is the file
//! between a run that records (`orchestrator::record`), the replay through the learning
//! modules alone (`orchestrator::replay`) and Monty's Python learning modules.
//!
//! Invariant: the format only: the line types ([`lines`]), the episode outcome and its
//! classes ([`outcome`]), the reader and the writer. No module logic (how a detection is
//! scored is `learning_module::outcome`) and no file opened here (callers hand in a
//! reader or writer).
//!
//! Reading ignores unknown keys, rejects a different major version and reports every
//! problem with its line number. Writing emits the keys in the order STREAM.md lists;
//! floats are the shortest round-tripping decimal and absent values `null`.
//! Gzip-compressed streams (`.jsonl.gz`) are not read here: decompress them first.

pub mod lines;
pub mod outcome;
pub mod reader;
pub mod writer;

pub use lines::{
    rotation_of, EpisodeEnd, EpisodeStart, GroundTruth, Header, Line, LmEntry, Mode, Producer,
    StateLine,
};
pub use outcome::{Outcome, Performance, TerminalState};
pub use reader::StreamReader;
pub use writer::StreamWriter;

use thiserror::Error;

/// The `format` value of the header.
pub const FORMAT: &str = "tbs-observation-stream";
/// The version this crate writes.
pub const VERSION: &str = "1.0";

/// A problem reading or writing a stream.
#[derive(Debug, Error)]
pub enum StreamError {
    /// The underlying reader or writer failed.
    #[error("stream line {line}: {source}")]
    Io {
        /// 1-based line number (0 when writing).
        line: usize,
        /// The IO error.
        source: std::io::Error,
    },
    /// A line is not valid JSON or lacks a required key.
    #[error("stream line {line}: {message}")]
    Json {
        /// 1-based line number.
        line: usize,
        /// serde_json's message (names the key and column).
        message: String,
    },
    /// The first line is not a header.
    #[error("stream line {line}: expected a header line (\"t\":\"header\") first")]
    MissingHeader {
        /// 1-based line number.
        line: usize,
    },
    /// The header's format or major version is not ours.
    #[error(
        "stream line {line}: unsupported stream {what} (this reader reads {FORMAT} version 1.x)"
    )]
    Unsupported {
        /// 1-based line number.
        line: usize,
        /// What was found.
        what: String,
    },
    /// Lines out of the order STREAM.md prescribes.
    #[error("stream line {line}: {message}")]
    Order {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = r#"{"t":"header","format":"tbs-observation-stream","version":"1.3","producer":{"name":"tbs","version":"0.3.0","git":"abc"},"created":"2026-08-21T10:00:00Z","units":{},"body_frame":"mujoco: z up","seed":42,"lms":[{"id":"LM_0","sender":"patch"}],"vote_matrix":null,"config":{},"future_key":1}"#;

    fn read_all(text: &str) -> Result<Vec<Line>, StreamError> {
        let (_, mut r) = StreamReader::new(text.as_bytes())?;
        let mut out = Vec::new();
        while let Some(l) = r.next_line()? {
            out.push(l);
        }
        Ok(out)
    }

    #[test]
    fn reads_the_documented_lines_and_ignores_unknown_keys() {
        let text = [
            HEADER,
            r#"{"t":"episode_start","episode":0,"mode":"train","epoch":0,"object":"mug","rotation_quat_wxyz":[1.0,0.0,0.0,0.0],"rotation_euler_xyz_deg":[0.0,0.0,0.0],"position":[0.0,1.5,0.0],"scale":1.0}"#,
            r#"{"t":"state","episode":0,"env_step":12,"lm":"LM_0","sender":"patch","use_state":true,"location":[0.012,1.503,0.031],"on_object":true,"pose_vectors":[[0.0,0.0,1.0],[1.0,0.0,0.0],[0.0,1.0,0.0]],"pose_fully_defined":true,"hsv":[0.61,0.83,0.44],"principal_curvatures_log":[3.2,0.4],"gt":{"object":"mug","rotation_quat_wxyz":[1.0,0.0,0.0,0.0],"position":[0.0,1.5,0.0]},"extra":[1,2]}"#,
            r#"{"t":"state","episode":0,"env_step":13,"lm":"LM_0","sender":"patch","use_state":false,"location":[0.0,1.5,0.0],"on_object":false,"pose_vectors":null,"pose_fully_defined":null,"hsv":null,"principal_curvatures_log":null}"#,
            r#"{"t":"episode_end","episode":0,"mode":"train","object":"mug","outcome":null,"per_lm":null,"timing":{"train_secs":0.1}}"#,
        ]
        .join("\n");
        let lines = read_all(&text).unwrap();
        assert_eq!(lines.len(), 4);
        let Line::State(s) = &lines[1] else {
            panic!("{:?}", lines[1])
        };
        let state = s.to_state();
        assert!(state.process_features_in_lm);
        assert_eq!(
            state.non_morphological_features.hsv,
            Some([0.61, 0.83, 0.44])
        );
        let Line::State(s) = &lines[2] else { panic!() };
        assert!(!s.to_state().process_features_in_lm);
    }

    #[test]
    fn errors_name_the_line() {
        let v2 = HEADER.replace("\"1.3\"", "\"2.0\"");
        let err = read_all(&v2).unwrap_err();
        assert!(
            err.to_string().contains("line 1") && err.to_string().contains("version '2.0'"),
            "{err}"
        );
        let bad = format!("{HEADER}\n{{\"t\":\"episode_start\",\"episode\":0}}");
        let err = read_all(&bad).unwrap_err();
        assert!(err.to_string().starts_with("stream line 2:"), "{err}");
        let orphan = format!(
            "{HEADER}\n{}",
            r#"{"t":"state","episode":5,"env_step":0,"lm":"LM_0","sender":"patch","use_state":false,"location":null,"on_object":false}"#
        );
        assert!(matches!(
            read_all(&orphan),
            Err(StreamError::Order { line: 2, .. })
        ));
        assert!(matches!(
            read_all("{\"t\":\"state\"}"),
            Err(StreamError::MissingHeader { line: 1 })
        ));
        let unterminated = format!(
            "{HEADER}\n{}",
            r#"{"t":"episode_start","episode":0,"mode":"eval","epoch":0,"object":"mug","position":[0.0,1.5,0.0]}"#
        );
        assert!(matches!(
            read_all(&unterminated),
            Err(StreamError::Order { line: 2, .. })
        ));
        // Issue 22 item 4: a duplicated episode is an error, not counted twice.
        let episode = concat!(
            r#"{"t":"episode_start","episode":0,"mode":"eval","epoch":0,"object":"mug","position":[0.0,1.5,0.0]}"#,
            "\n",
            r#"{"t":"episode_end","episode":0,"mode":"eval","object":"mug"}"#
        );
        let twice = format!("{HEADER}\n{episode}\n{episode}");
        let err = read_all(&twice).unwrap_err();
        assert!(
            matches!(err, StreamError::Order { line: 4, .. })
                && err.to_string().contains("episode 0 appears a second time"),
            "{err}"
        );
        assert!(read_all(&format!("{HEADER}\n{episode}")).is_ok());
    }

    #[test]
    fn written_lines_read_back_identically() {
        let header = Header::new(
            Producer {
                name: "t".into(),
                version: "0".into(),
                git: None,
            },
            vec![LmEntry {
                id: "LM_0".into(),
                sender: "patch".into(),
            }],
            serde_json::json!({}),
        );
        let start = EpisodeStart {
            episode: 0,
            mode: Mode::Eval,
            epoch: 0,
            object: "mug".into(),
            rotation_quat_wxyz: Some([0.5, 0.5, 0.5, -0.5]),
            rotation_euler_xyz_deg: None,
            position: [0.0, 1.5, 0.0],
            scale: None,
        };
        let state = StateLine {
            episode: 0,
            env_step: 0,
            lm: "LM_0".into(),
            sender: "patch".into(),
            use_state: true,
            location: Some([0.1, 1.0 / 3.0, -3.0e-5]),
            on_object: true,
            pose_vectors: Some([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
            pose_fully_defined: Some(false),
            hsv: Some([0.1, 0.2, 0.3]),
            principal_curvatures_log: None,
            gt: None,
        };
        let end = EpisodeEnd {
            episode: 0,
            mode: Mode::Eval,
            object: "mug".into(),
            outcome: None,
            per_lm: None,
            timing: serde_json::Value::Null,
        };
        let lines = vec![
            Line::Header(header),
            Line::EpisodeStart(start),
            Line::State(state),
            Line::EpisodeEnd(end),
        ];
        let mut w = StreamWriter::new(Vec::new());
        for l in &lines {
            w.write(l).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        assert!(text.starts_with("{\"t\":\"header\",\"format\""), "{text}");
        assert!(
            text.contains("\"principal_curvatures_log\":null"),
            "absent values are null"
        );
        let back = read_all(&text).unwrap();
        assert_eq!(back, lines[1..].to_vec());
    }
}
