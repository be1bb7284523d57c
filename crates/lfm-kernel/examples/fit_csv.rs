//! Fits a model with the default settings to a CSV of trajectories (a `sequence` column and
//! one column per output, e.g. `examples/synthetic.csv`) and prints the time, iterations and
//! log-likelihood.
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example fit_csv -- examples/synthetic.csv [SEED]
//! ```

#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::path::PathBuf;
use std::time::Instant;

use lfm_kernel::io::{ReadOptions, read_inputs};
use lfm_kernel::{FitOptions, HmmLfm, Trajectory};

fn main() {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: fit_csv FILE.csv [SEED]");
        std::process::exit(2);
    };
    let seed: u64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let inputs =
        read_inputs(&[PathBuf::from(&path)], &ReadOptions::default()).unwrap_or_else(|e| {
            eprintln!("{e}");
            std::process::exit(2)
        });
    let trajs: Vec<Trajectory> = inputs
        .sequences
        .iter()
        .map(|s| s.trajectory.clone())
        .collect();
    let opts = FitOptions::new()
        .seed(seed)
        .outputs(Some(inputs.outputs.clone()));
    let t0 = Instant::now();
    let (_model, report) = HmmLfm::fit(&trajs, &opts, |_| {}).unwrap_or_else(|e| {
        eprintln!("fit failed: {e}");
        std::process::exit(1)
    });
    println!(
        "{} trajectories, {} segments: fit in {:.2} s, {} iterations ({}), log-likelihood {:.4}, BIC {:.1}",
        trajs.len(),
        report.n_segments,
        t0.elapsed().as_secs_f64(),
        report.iterations,
        report.termination,
        report.log_likelihood,
        report.bic
    );
}
