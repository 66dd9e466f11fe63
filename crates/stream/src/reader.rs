//! Reading a stream: [`StreamReader`] checks the header and the line order of STREAM.md
//! and names the line of every problem.

use std::io::BufRead;

use crate::{Header, Line, Mode, StreamError, FORMAT};

/// Reads a stream line by line, checking the header and the line order of STREAM.md.
#[derive(Debug)]
pub struct StreamReader<R> {
    reader: R,
    line: usize,
    buffer: String,
    seen_eval: bool,
    open_episode: Option<(usize, Mode)>,
    /// Every episode number so far: `episode` counts over the whole file, so a repeated
    /// number is a duplicated episode, which would be counted twice.
    seen_episodes: std::collections::HashSet<usize>,
}

impl<R: BufRead> StreamReader<R> {
    /// Reads and checks the header; the reader then yields the following lines.
    pub fn new(reader: R) -> Result<(Header, Self), StreamError> {
        let mut this = Self {
            reader,
            line: 0,
            buffer: String::new(),
            seen_eval: false,
            open_episode: None,
            seen_episodes: std::collections::HashSet::new(),
        };
        let header = this.read_header()?;
        if header.format != FORMAT {
            return Err(StreamError::Unsupported {
                line: 1,
                what: format!("format '{}'", header.format),
            });
        }
        if header.version.split('.').next() != Some("1") {
            return Err(StreamError::Unsupported {
                line: 1,
                what: format!("version '{}'", header.version),
            });
        }
        Ok((header, this))
    }

    /// The 1-based number of the last line read.
    pub fn line_number(&self) -> usize {
        self.line
    }

    fn read_header(&mut self) -> Result<Header, StreamError> {
        let n = self
            .reader
            .read_line(&mut self.buffer)
            .map_err(|source| StreamError::Io { line: 1, source })?;
        self.line = 1;
        let value: serde_json::Value =
            match serde_json::from_str(self.buffer.trim_end_matches(['\n', '\r'])) {
                Ok(v) if n > 0 => v,
                _ => return Err(StreamError::MissingHeader { line: 1 }),
            };
        if value.get("t").and_then(|t| t.as_str()) != Some("header") {
            return Err(StreamError::MissingHeader { line: 1 });
        }
        serde_json::from_value(value).map_err(|e| StreamError::Json {
            line: 1,
            message: e.to_string(),
        })
    }

    fn next_raw(&mut self) -> Result<Option<Line>, StreamError> {
        self.buffer.clear();
        let n = self
            .reader
            .read_line(&mut self.buffer)
            .map_err(|source| StreamError::Io {
                line: self.line + 1,
                source,
            })?;
        if n == 0 {
            return Ok(None);
        }
        self.line += 1;
        let text = self.buffer.trim_end_matches(['\n', '\r']);
        serde_json::from_str(text)
            .map(Some)
            .map_err(|e| StreamError::Json {
                line: self.line,
                message: e.to_string(),
            })
    }

    /// The next line after the header, checked for order; `None` at the end.
    pub fn next_line(&mut self) -> Result<Option<Line>, StreamError> {
        let Some(line) = self.next_raw()? else {
            if let Some((episode, _)) = self.open_episode {
                return Err(self.order(format!(
                    "the stream ends inside episode {episode} (no episode_end)"
                )));
            }
            return Ok(None);
        };
        match &line {
            Line::Header(_) => return Err(self.order("a second header".into())),
            Line::EpisodeStart(s) => {
                if let Some((episode, _)) = self.open_episode {
                    return Err(self.order(format!(
                        "episode_start {} inside episode {episode}",
                        s.episode
                    )));
                }
                if s.mode == Mode::Train && self.seen_eval {
                    return Err(
                        self.order(format!("train episode {} after an eval episode", s.episode))
                    );
                }
                if !self.seen_episodes.insert(s.episode) {
                    return Err(self.order(format!(
                        "episode {} appears a second time (episode numbers count over the whole file)",
                        s.episode
                    )));
                }
                self.seen_eval |= s.mode == Mode::Eval;
                self.open_episode = Some((s.episode, s.mode));
            }
            Line::State(s) => match self.open_episode {
                Some((episode, _)) if episode == s.episode => {}
                _ => {
                    return Err(self.order(format!(
                        "state of episode {} outside that episode",
                        s.episode
                    )))
                }
            },
            Line::EpisodeEnd(e) => match self.open_episode.take() {
                Some((episode, _)) if episode == e.episode => {}
                _ => {
                    return Err(self.order(format!(
                        "episode_end {} without its episode_start",
                        e.episode
                    )))
                }
            },
        }
        Ok(Some(line))
    }

    fn order(&self, message: String) -> StreamError {
        StreamError::Order {
            line: self.line,
            message,
        }
    }
}
