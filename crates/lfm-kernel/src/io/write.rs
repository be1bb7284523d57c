//! Atomic file writes.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::ReadError;

/// Writes `bytes` to `path` atomically: a temporary file in the same folder (an ordinary
/// file, `0666` less the umask), flushed to disk, then renamed over `path`. Readers see the
/// old file or the new one, never a part; a failure leaves `path` as it was and no temporary
/// file behind.
///
/// # Errors
/// [`ReadError`] of kind [`Io`](super::ReadErrorKind::Io) naming `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReadError> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let fail = |e: std::io::Error| ReadError::io(path, "write it", &e);
    let mut builder = tempfile::Builder::new();
    builder.prefix(".hmmlfm-").suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(&dir).map_err(fail)?;
    tmp.write_all(bytes).map_err(fail)?;
    tmp.as_file().sync_all().map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_replace_whole_files_and_failures_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left");
        let missing = dir.path().join("no/such/dir/m.json");
        let e = write_atomic(&missing, b"x").unwrap_err();
        assert!(e.message().contains("no/such/dir/m.json"), "{e}");
        assert_eq!(e.kind(), super::super::ReadErrorKind::Io);
    }
}
