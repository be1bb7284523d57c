//! The readers' error type.

use std::fmt;
use std::path::Path;

/// What a reader error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ReadErrorKind {
    /// The request cannot be met (a selection naming no column, a `--skip-frames` list of the
    /// wrong length, no input files): the caller's settings, not the file, are at fault.
    Request,
    /// A file's content is malformed or unsuitable.
    Data,
    /// A file cannot be read or written.
    Io,
}

/// An error of the readers and writers: one line that names the file and, where there is
/// one, the line or field, and what was expected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadError {
    kind: ReadErrorKind,
    message: String,
}

impl ReadError {
    /// A request error.
    pub fn usage(message: impl Into<String>) -> Self {
        Self {
            kind: ReadErrorKind::Request,
            message: message.into(),
        }
    }

    /// A data error.
    pub fn input(message: impl Into<String>) -> Self {
        Self {
            kind: ReadErrorKind::Data,
            message: message.into(),
        }
    }

    /// A data error at `file:line`.
    pub fn at_line(file: &str, line: u64, message: impl fmt::Display) -> Self {
        Self::input(format!("{file}:{line}: {message}"))
    }

    /// A data error about a whole file.
    pub fn in_file(file: &str, message: impl fmt::Display) -> Self {
        Self::input(format!("{file}: {message}"))
    }

    /// An I/O error on `path` while doing `action` ("read it", "write it", …).
    pub fn io(path: &Path, action: &str, e: &std::io::Error) -> Self {
        Self {
            kind: ReadErrorKind::Io,
            message: format!("{}: cannot {action}: {e}", path.display()),
        }
    }

    /// A model-layer error about `context` (a file or sequence name).
    pub fn from_lfm(context: &str, e: &crate::LfmError) -> Self {
        Self::in_file(context, e)
    }

    /// The kind.
    pub fn kind(&self) -> ReadErrorKind {
        self.kind
    }

    /// The message (one line).
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for ReadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ReadError {}
