//! Fits a model with the default settings to a CSV of trajectories (a `sequence` column and
//! one column per output, e.g. `shared/vectors/model/toy/train.csv`) and prints the time,
//! iterations and log-likelihood. A stand-in for `hmmlfm fit` until the command line exists.
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example fit_csv -- ../shared/vectors/model/toy/train.csv
//! ```

#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::time::Instant;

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
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        eprintln!("{path}: {e}");
        std::process::exit(2)
    });
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let skip = header
        .iter()
        .take_while(|h| ["sequence", "frame", "time", "state", "segment"].contains(h))
        .count();
    let mut seqs: Vec<(String, Vec<Vec<f64>>)> = Vec::new();
    for (ln, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let id = if header[0] == "sequence" {
            cells[0].to_string()
        } else {
            String::new()
        };
        let row: Vec<f64> = cells[skip..]
            .iter()
            .map(|c| {
                c.trim().parse().unwrap_or_else(|_| {
                    eprintln!("{path}:{}: not a number: {c:?}", ln + 2);
                    std::process::exit(2)
                })
            })
            .collect();
        match seqs.last_mut() {
            Some((last, rows)) if *last == id => rows.push(row),
            _ => seqs.push((id, vec![row])),
        }
    }
    let trajs: Vec<Trajectory> = seqs
        .iter()
        .map(|(_, r)| Trajectory::from_rows(r).expect("trajectory"))
        .collect();
    let opts = FitOptions {
        seed,
        outputs: Some(header[skip..].iter().map(|s| s.to_string()).collect()),
        ..FitOptions::default()
    };
    let t0 = Instant::now();
    let (model, report) = HmmLfm::fit(&trajs, &opts, |_| {}).unwrap_or_else(|e| {
        eprintln!("fit failed: {e}");
        std::process::exit(1)
    });
    println!(
        "{} trajectories, {} segments: fit in {:.2} s, {} iterations ({:?}), log-likelihood {:.4}, BIC {:.1}",
        trajs.len(),
        trajs.iter().map(|t| t.n_segments(20)).sum::<usize>(),
        t0.elapsed().as_secs_f64(),
        report.iterations,
        report.termination,
        report.log_likelihood,
        report.bic
    );
    let _ = model;
}
