//! Samples the thesis' synthetic data set (§7.1, Table 1), fits a model from scratch with the
//! default settings and reports the Viterbi accuracy on held-out trajectories and the fitted
//! parameters against the true ones.
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example synthetic [-- SEED]
//! ```

#![allow(clippy::print_stdout)]

use std::time::Instant;

use lfm_kernel::{FitOptions, HmmLfm, Scale};

#[path = "../tests/common/thesis.rs"]
mod thesis;

fn main() {
    let seed: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let truth = thesis::generating_model();
    let (train, _) = thesis::sample_set(&truth, 10, 20, 1000 + seed);
    let (test, test_states) = thesis::sample_set(&truth, 10, 20, 2000 + seed);
    let opts = FitOptions::new().scale(Scale::None).seed(seed);
    let t0 = Instant::now();
    let (model, report) = HmmLfm::fit(&train, &opts, |p| {
        println!(
            "restart {} iter {:3} loglik {:.4}",
            p.restart, p.iteration, p.log_likelihood
        );
    })
    .expect("fit");
    let secs = t0.elapsed().as_secs_f64();
    let decoded: Vec<Vec<usize>> = test
        .iter()
        .map(|t| model.segment(t).expect("viterbi").states)
        .collect();
    let (acc, perm) = thesis::best_permutation_accuracy(&decoded, &test_states, 3);
    let truth_acc = thesis::best_permutation_accuracy(
        &test
            .iter()
            .map(|t| truth.segment(t).expect("viterbi").states)
            .collect::<Vec<_>>(),
        &test_states,
        3,
    )
    .0;
    println!(
        "fit: {secs:.2} s, {} iterations ({:?}), log-likelihood {:.3}; held-out accuracy {:.1} % (true model {:.1} %)",
        report.iterations,
        report.termination,
        report.log_likelihood,
        100.0 * acc,
        100.0 * truth_acc
    );
    for (true_k, &k) in perm.iter().enumerate() {
        let s = &model.emission().states()[k];
        let t = &truth.emission().states()[true_k];
        println!("true state {true_k} ↔ fitted {k}");
        println!(
            "  spring      true {:?}\n              fit  {:.3?}",
            t.params.spring(),
            s.params.spring()
        );
        println!(
            "  damper      true {:?}\n              fit  {:.3?}",
            t.params.damper(),
            s.params.damper()
        );
        println!(
            "  lengthscale true {:?} fit {:.3?}",
            t.params.lengthscale(),
            s.params.lengthscale()
        );
        println!("  sensitivity fit {:.3?}", s.params.sensitivity_flat());
        println!(
            "  noise_var   true {:?}\n              fit  {:?}",
            t.noise.as_slice(),
            s.noise
                .as_slice()
                .iter()
                .map(|v| format!("{v:.2e}"))
                .collect::<Vec<_>>()
        );
    }
}
