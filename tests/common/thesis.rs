//! The thesis' models and helpers, shared with the library's tests: the synthetic generating
//! model (§7.1, Table 1) and the trained walking model (`MO_MOCAP_3_forces.param`) come from
//! `crates/lfm-kernel/tests/common/thesis.rs`; this file adds the CLI tests' own helpers.

#![allow(dead_code)]

use lfm_kernel::Trajectory;

#[path = "../../crates/lfm-kernel/tests/common/thesis.rs"]
mod kernel_thesis;

// Not every test binary that includes `common` uses both.
#[allow(unused_imports)]
pub use kernel_thesis::{generating_model, walking_model};

/// Fraction of segments labelled correctly under the best relabelling of the decoded states.
pub fn best_permutation_accuracy(decoded: &[Vec<usize>], truth: &[Vec<usize>], k: usize) -> f64 {
    kernel_thesis::best_permutation_accuracy(decoded, truth, k).0
}

/// The segments of a `thesis_07_segments_csv` file: one row of 80 model-unit values per
/// segment (`sKK_joint`, interleaved sample-major).
pub fn segments_csv(path: &std::path::Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).expect("read");
    text.lines()
        .skip(1)
        .map(|line| {
            let v: Vec<f64> = line
                .split(',')
                .map(|c| c.parse().expect("number"))
                .collect();
            assert_eq!(v.len(), 80);
            v
        })
        .collect()
}

/// The segments of a trajectory (`S·D` values each, time-major interleaved).
pub fn segments_of(t: &Trajectory, s: usize) -> Vec<Vec<f64>> {
    (0..t.n_segments(s))
        .map(|n| {
            (0..s)
                .flat_map(|i| t.frame(Trajectory::segment_start(n, s) + i).to_vec())
                .collect()
        })
        .collect()
}
