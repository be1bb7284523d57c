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
    os_error: Option<i32>,
    /// The file or folder of an I/O failure.
    path: Option<std::path::PathBuf>,
}

impl ReadError {
    /// A request error.
    pub fn usage(message: impl Into<String>) -> Self {
        Self {
            kind: ReadErrorKind::Request,
            message: message.into(),
            os_error: None,
            path: None,
        }
    }

    /// A data error.
    pub fn input(message: impl Into<String>) -> Self {
        Self {
            kind: ReadErrorKind::Data,
            message: message.into(),
            os_error: None,
            path: None,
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
            os_error: e.raw_os_error().or_else(|| errno_of(e.kind())),
            path: Some(path.to_path_buf()),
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

    /// The file or folder of an I/O failure, if any.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// The operating system's error code of an I/O failure, if any.
    pub fn raw_os_error(&self) -> Option<i32> {
        self.os_error
    }

    /// The message (one line).
    pub fn message(&self) -> &str {
        &self.message
    }
}

/// The POSIX error code of the common kinds, for I/O errors that lost theirs (e.g. wrapped
/// with the path by the temporary-file crate).
fn errno_of(kind: std::io::ErrorKind) -> Option<i32> {
    use std::io::ErrorKind as K;
    match kind {
        K::NotFound => Some(2),
        K::PermissionDenied => Some(13),
        K::AlreadyExists => Some(17),
        K::NotADirectory => Some(20),
        K::IsADirectory => Some(21),
        _ => None,
    }
}

impl fmt::Display for ReadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ReadError {}
