//! Reading and writing the model JSON (SPEC §7). The schema, its validation and the messages
//! naming the offending field are the library's ([`HmmLfm::from_json`],
//! [`HmmLfm::to_json`]); this module adds the file name and the exit-code kind.

use std::path::Path;

use lfm_kernel::HmmLfm;

use crate::error::CliError;

/// Parses a model held in memory; `file` names it in messages.
///
/// # Errors
/// Not UTF-8, not JSON, or invalid (`FILE: invalid model: states[1].spring[0]: …`).
pub fn parse_model(file: &str, bytes: &[u8]) -> Result<HmmLfm, CliError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| CliError::in_file(file, "not a model JSON: the file is not UTF-8 text"))?;
    HmmLfm::from_json(text).map_err(|e| CliError::from_lfm(file, &e))
}

/// Reads a model file.
///
/// # Errors
/// An unreadable file, or as [`parse_model`].
pub fn read_model(path: &Path) -> Result<HmmLfm, CliError> {
    let bytes = std::fs::read(path).map_err(|e| CliError::io(path, "read it", &e))?;
    parse_model(&path.display().to_string(), &bytes)
}

/// The model as JSON text with a final newline.
pub fn model_json(model: &HmmLfm) -> String {
    let mut s = model.to_json();
    s.push('\n');
    s
}
