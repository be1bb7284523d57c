//! Helpers shared by the integration tests.

#![allow(dead_code, clippy::print_stderr)]

#[cfg(feature = "model")]
pub mod thesis;

use std::path::PathBuf;

/// The `../shared` folder beside the project root, or `None` (with a message) when it is
/// absent. With `HMMLFM_REQUIRE_SHARED=1` (CI) its absence is a test failure instead.
pub fn shared_dir() -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = std::env::var_os("HMMLFM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared"));
    if dir.join("vectors").is_dir() {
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

/// Sorted `*.json` files of a folder.
pub fn json_files(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    v.sort();
    v
}

/// A JSON number, or the strings "nan"/"inf"/"-inf" used by the reference files.
pub fn num(v: &serde_json::Value) -> f64 {
    match v {
        serde_json::Value::Number(n) => n.as_f64().expect("f64"),
        serde_json::Value::String(s) => match s.as_str() {
            "nan" => f64::NAN,
            "inf" => f64::INFINITY,
            "-inf" => f64::NEG_INFINITY,
            other => panic!("unexpected string {other}"),
        },
        other => panic!("expected a number, got {other}"),
    }
}

pub fn vec_f(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(num).collect()
}

pub fn mat_f(v: &serde_json::Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(vec_f).collect()
}

pub fn vec_u(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("index") as usize)
        .collect()
}

pub fn params_of(v: &serde_json::Value) -> lfm_kernel::LfmParams {
    lfm_kernel::LfmParams::new(
        vec_f(&v["spring"]),
        vec_f(&v["damper"]),
        mat_f(&v["sensitivity"]),
        vec_f(&v["lengthscale"]),
    )
    .expect("valid params")
}

/// `max|a − b| / max|b|` over two matrices of equal shape.
pub fn rel_err(a: &faer::Mat<f64>, b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.nrows(), b.len());
    let mut m: f64 = 0.0;
    let mut e: f64 = 0.0;
    for (i, row) in b.iter().enumerate() {
        assert_eq!(a.ncols(), row.len());
        for (j, &x) in row.iter().enumerate() {
            m = m.max(x.abs());
            e = e.max((a[(i, j)] - x).abs());
        }
    }
    e / m
}
