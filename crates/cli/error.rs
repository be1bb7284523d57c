//! The command line's error type: a message that names the file and line or field, and the
//! exit code it maps to (2 for usage and input errors, 1 for internal failures).

use std::fmt;

use lfm_kernel::LfmError;
use lfm_kernel::io::{ReadError, ReadErrorKind};

/// What kind of failure an error is, which decides the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// A bad flag or flag combination (exit code 2).
    Usage,
    /// Unreadable, malformed or unsuitable input, or an output that cannot be written
    /// (exit code 2).
    Input,
    /// Something that should not happen on valid input (exit code 1).
    Internal,
}

/// An error of the command line: one line of text and its kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CliError {
    kind: ErrorKind,
    message: String,
}

impl CliError {
    /// A usage error.
    pub fn usage(message: impl Into<String>) -> Self {
        Self {
            kind: ErrorKind::Usage,
            message: message.into(),
        }
    }

    /// An input error.
    pub fn input(message: impl Into<String>) -> Self {
        Self {
            kind: ErrorKind::Input,
            message: message.into(),
        }
    }

    /// An internal failure.
    pub fn internal(message: impl Into<String>) -> Self {
        Self {
            kind: ErrorKind::Internal,
            message: message.into(),
        }
    }

    /// An input error about a whole file.
    pub fn in_file(file: &str, message: impl fmt::Display) -> Self {
        Self::input(format!("{file}: {message}"))
    }

    /// A library error, with `context` (usually a file or sequence name) in front and the
    /// chain of its causes after it. Bad data or options (also when an engine error wraps
    /// them) are input errors; numerical and engine failures are internal.
    pub fn from_lfm(context: &str, e: &LfmError) -> Self {
        match e {
            // an option is named as the command line spells it
            LfmError::InvalidOption(o) => {
                return Self::usage(o.message_with(o.option.flag()));
            }
            LfmError::Read(r) => return Self::from(r.clone()),
            // one fit of a selection: its grid point, then its own error as usual
            LfmError::InTask { task, source } => {
                let inner = Self::from_lfm("", source);
                let message = if context.is_empty() {
                    format!("{task}: {}", inner.message)
                } else {
                    format!("{context}: {task}: {}", inner.message)
                };
                return Self {
                    kind: inner.kind,
                    message,
                };
            }
            _ => {}
        }
        let mut message = if context.is_empty() {
            e.to_string()
        } else {
            format!("{context}: {e}")
        };
        let kind = if e.is_input_error() {
            ErrorKind::Input
        } else {
            ErrorKind::Internal
        };
        let mut last = e.to_string();
        let mut source = std::error::Error::source(e);
        while let Some(s) = source {
            let text = s.to_string();
            if text != last {
                message.push_str(": ");
                message.push_str(&text);
            }
            last = text;
            source = s.source();
        }
        Self { kind, message }
    }

    /// The process exit code: 2 for usage and input errors, 1 for internal failures.
    pub fn exit_code(&self) -> i32 {
        match self.kind {
            ErrorKind::Usage | ErrorKind::Input => 2,
            ErrorKind::Internal => 1,
        }
    }
}

impl From<ReadError> for CliError {
    fn from(e: ReadError) -> Self {
        let kind = match e.kind() {
            ReadErrorKind::Request => ErrorKind::Usage,
            _ => ErrorKind::Input,
        };
        Self {
            kind,
            message: e.message().to_string(),
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CliError {}
