//! Helpers shared by the end-to-end tests.

#![allow(dead_code, clippy::print_stderr)]

pub mod thesis;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `../shared` folder beside the project root (or `$HMMLFM_SHARED`), or `None` (with a
/// `SKIPPED:` message) when it is absent. With `HMMLFM_REQUIRE_SHARED=1` (CI) its absence is a
/// test failure instead.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("HMMLFM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared"));
    if dir.join("data/cmu").is_dir() {
        return Some(dir);
    }
    if std::env::var("HMMLFM_REQUIRE_SHARED").as_deref() == Ok("1") {
        panic!(
            "HMMLFM_REQUIRE_SHARED=1 but the shared folder {} is missing",
            dir.display()
        );
    }
    // written to the process's stderr, not through the test harness's capture, so that
    // `cargo test` shows which tests passed without checking anything
    let test = std::thread::current()
        .name()
        .unwrap_or("a test")
        .to_string();
    let _ = std::io::Write::write_all(
        &mut std::io::stderr(),
        format!(
            "SKIPPED {test}: the shared folder {} is not there (set HMMLFM_SHARED to point at \
             it); the test checks nothing\n",
            dir.display()
        )
        .as_bytes(),
    );
    None
}

/// The real binary.
pub fn hmmlfm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hmmlfm"))
}

/// Runs the binary with `args`, returning its output.
pub fn run<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    hmmlfm().args(args).output().expect("run hmmlfm")
}

/// Runs the binary and asserts success; returns stdout.
pub fn run_ok<I, S>(args: I) -> String
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let args: Vec<std::ffi::OsString> = args.into_iter().map(|a| a.as_ref().into()).collect();
    let out = run(&args);
    assert!(
        out.status.success(),
        "hmmlfm {:?} failed ({:?}):\n{}",
        args,
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// Stderr as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A CSV file parsed into its header and rows of cells.
pub fn read_csv(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines
        .next()
        .expect("header")
        .split(',')
        .map(String::from)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

/// The Viterbi states of every sequence from segmentation CSV, in order of appearance.
pub fn states_by_sequence(csv: &str) -> Vec<(String, Vec<usize>)> {
    let (header, rows) = read_csv(csv);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let (cs, cz) = (col("sequence"), col("state"));
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    for r in rows {
        let z: usize = r[cz].parse().expect("state");
        match out.last_mut() {
            Some((name, v)) if *name == r[cs] => v.push(z),
            _ => out.push((r[cs].clone(), vec![z])),
        }
    }
    out
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write test file");
    p
}
