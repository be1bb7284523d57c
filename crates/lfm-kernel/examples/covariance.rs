//! Reads one kernel case as JSON on stdin and prints `{"K": [[...]]}` on stdout.
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example covariance < case.json
//! ```
//!
//! The case has the format of `shared/vectors/kernel/quadrature/*.json`: `params` with
//! `spring` (D), `damper` (D), `sensitivity` (D×Q), `lengthscale` (Q); times `t`, `tp` and
//! 0-based output indices `outputs_t`, `outputs_tp`. Other keys are ignored. `K[i][j]` is the
//! noise-free covariance of output `outputs_t[i]` at `t[i]` with output `outputs_tp[j]` at
//! `tp[j]`. Errors go to stderr with exit code 2.

#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::io::Read;

use lfm_kernel::{LfmParams, kff};
use serde::Deserialize;

#[derive(Deserialize)]
struct Params {
    spring: Vec<f64>,
    damper: Vec<f64>,
    sensitivity: Vec<Vec<f64>>,
    lengthscale: Vec<f64>,
}

#[derive(Deserialize)]
struct Case {
    params: Params,
    t: Vec<f64>,
    tp: Vec<f64>,
    outputs_t: Vec<usize>,
    outputs_tp: Vec<usize>,
}

fn run() -> Result<String, String> {
    let mut input = String::new();
    std::io::stdin()
        .read_to_string(&mut input)
        .map_err(|e| format!("reading stdin: {e}"))?;
    let case: Case =
        serde_json::from_str(&input).map_err(|e| format!("stdin is not a kernel case: {e}"))?;
    let p = case.params;
    let params = LfmParams::new(p.spring, p.damper, p.sensitivity, p.lengthscale)
        .map_err(|e| format!("invalid params: {e}"))?;
    let k = kff(
        &params,
        &case.t,
        &case.outputs_t,
        &case.tp,
        &case.outputs_tp,
    )
    .map_err(|e| format!("invalid case: {e}"))?;
    let rows: Vec<Vec<f64>> = (0..k.nrows())
        .map(|i| (0..k.ncols()).map(|j| k[(i, j)]).collect())
        .collect();
    serde_json::to_string(&serde_json::json!({ "K": rows })).map_err(|e| e.to_string())
}

fn main() {
    match run() {
        Ok(s) => println!("{s}"),
        Err(e) => {
            eprintln!("covariance: {e}");
            std::process::exit(2);
        }
    }
}
