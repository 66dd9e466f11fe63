//! Writing a stream: [`StreamWriter`] writes one JSON object per line, with the keys in
//! the order STREAM.md lists (the field order of the line types).

use std::io::Write;

use crate::{Line, StreamError};

/// Writes stream lines.
#[derive(Debug)]
pub struct StreamWriter<W: Write> {
    writer: W,
}

impl<W: Write> StreamWriter<W> {
    /// A writer; call [`Self::write`] with the header first.
    pub fn new(writer: W) -> Self {
        Self { writer }
    }

    /// Writes one line.
    pub fn write(&mut self, line: &Line) -> Result<(), StreamError> {
        let io = |source| StreamError::Io { line: 0, source };
        serde_json::to_writer(&mut self.writer, line).map_err(|e| io(e.into()))?;
        self.writer.write_all(b"\n").map_err(io)
    }

    /// Flushes what is buffered to the inner writer.
    pub fn flush(&mut self) -> Result<(), StreamError> {
        self.writer
            .flush()
            .map_err(|source| StreamError::Io { line: 0, source })
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> Result<W, StreamError> {
        self.writer
            .flush()
            .map_err(|source| StreamError::Io { line: 0, source })?;
        Ok(self.writer)
    }
}
