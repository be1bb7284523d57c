//! HMM-LFM learning end to end: recovery of the thesis' synthetic primitives, monotone EM,
//! determinism across thread counts, sampling/prediction, and the thesis' trained walking
//! model.

#![allow(clippy::print_stderr, clippy::needless_range_loop)]

mod common;

use common::thesis::{best_permutation_accuracy, generating_model, sample_set, walking_model};
use common::*;
use lfm_kernel::{FirstPoint, FitOptions, HmmLfm, Scale, Trajectory, linspace};

fn monotone(history: &[f64]) -> bool {
    history.windows(2).all(|w| w[1] >= w[0] - 1e-9 * w[0].abs())
}

#[test]
fn recovers_the_thesis_primitives_from_scratch() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 10, 20, 1001);
    let (test, test_states) = sample_set(&truth, 10, 20, 2001);
    let opts = FitOptions {
        seed: 1,
        ..FitOptions::default()
    };
    let (model, report) = HmmLfm::fit(&train, &opts, |_| {}).expect("fit");
    assert!(
        monotone(&report.history),
        "EM decreased: {:?}",
        report.history
    );
    assert!(report.history.iter().all(|v| v.is_finite()));
    let decoded: Vec<Vec<usize>> = test
        .iter()
        .map(|t| model.segment(t).expect("viterbi").states)
        .collect();
    let (acc, perm) = best_permutation_accuracy(&decoded, &test_states, 3);
    eprintln!(
        "held-out accuracy {:.1} % ({} iterations, {:?})",
        100.0 * acc,
        report.iterations,
        report.termination
    );
    assert!(acc >= 0.98, "held-out accuracy {acc}");
    // the best-identified state (the thesis' state 1) is close to the truth
    let fit0 = &model.emission().states()[perm[0]];
    let true0 = &truth.emission().states()[0];
    for (a, b) in fit0.params.spring().iter().zip(true0.params.spring()) {
        assert!((a / b).ln().abs() < 0.5, "spring {a} vs {b}");
    }
}

#[test]
fn em_is_monotone_and_finite_in_both_modes_and_with_restarts() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 3, 8, 77);
    for fp in [FirstPoint::Condition, FirstPoint::Joint] {
        let opts = FitOptions {
            first_point: fp,
            n_init: 2,
            max_iter: 15,
            seed: 5,
            ..FitOptions::default()
        };
        let (model, report) = HmmLfm::fit(&train, &opts, |_| {}).expect("fit");
        assert!(monotone(&report.history), "{fp}: {:?}", report.history);
        assert_eq!(report.history.len(), report.iterations + 1);
        let s = model.score(&train[0]).expect("score");
        assert!(s.is_finite());
        assert!(report.aic.is_finite() && report.bic.is_finite());
    }
}

#[test]
fn the_same_seed_gives_the_same_model_with_one_and_two_threads() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 4, 6, 5);
    let opts = FitOptions {
        n_init: 2,
        max_iter: 5,
        seed: 9,
        ..FitOptions::default()
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| HmmLfm::fit(&train, &opts, |_| {}).expect("fit").0.to_json())
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn sampling_is_continuous_and_seeded() {
    let truth = generating_model();
    let (y, z) = truth.sample(5, 3).expect("sample");
    assert_eq!(y.n_frames(), 5 * 19 + 1);
    assert_eq!(z.len(), 5);
    assert_eq!(y.frame(0), &[0.0; 4]);
    assert_eq!(truth.sample(5, 3).unwrap().0, y);
    assert_ne!(truth.sample(5, 4).unwrap().0, y);
    assert!(truth.sample(0, 1).is_err());
}

#[test]
fn prediction_interpolates_observed_points_and_fills_a_missing_output() {
    let truth = generating_model();
    let (y, z) = truth.sample(1, 11).expect("sample");
    let chi = linspace(0.1, 5.1, 20);
    let start = y.frame(0).to_vec();
    // observe outputs 0..3 at every sample, output 3 nowhere
    let mut obs = Vec::new();
    for (i, &t) in chi.iter().enumerate() {
        for d in 0..3 {
            obs.push((t, d, y.frame(i)[d]));
        }
    }
    let (mean, var) = truth.predict(z[0], &start, &obs, &chi).expect("predict");
    for (i, _) in chi.iter().enumerate().skip(1) {
        for d in 0..3 {
            let (m, v) = (mean[i * 4 + d], var[i * 4 + d]);
            // observed with noise ≤ 5e-3: the posterior is near the observation
            assert!(
                (m - y.frame(i)[d]).abs() < 4.0 * (v + 5e-3).sqrt(),
                "t{i} d{d}"
            );
        }
        // the missing output is predicted with an honest (larger) variance
        let (m3, v3) = (mean[i * 4 + 3], var[i * 4 + 3]);
        assert!(v3.is_finite() && v3 > 0.0);
        assert!(
            (m3 - y.frame(i)[3]).abs() < 5.0 * (v3 + 8e-4).sqrt(),
            "missing output at t{i}"
        );
    }
    assert!(truth.predict(0, &start, &obs, &[6.0]).is_err());
    assert!(truth.predict(7, &start, &obs, &chi).is_err());
}

/// A trajectory from a `thesis_07_segments_csv` file (one row per segment, 80 columns).
fn segments_csv(path: &std::path::Path) -> Trajectory {
    let text = std::fs::read_to_string(path).expect("read");
    let mut data: Vec<f64> = Vec::new();
    for (n, line) in text.lines().skip(1).enumerate() {
        let v: Vec<f64> = line
            .split(',')
            .map(|c| c.parse().expect("number"))
            .collect();
        assert_eq!(v.len(), 80);
        data.extend_from_slice(if n == 0 { &v[..] } else { &v[4..] });
    }
    // the CSV holds model-unit values; the model's input_scale turns them back to degrees
    Trajectory::new(4, data.iter().map(|x| x * 102.121).collect()).expect("trajectory")
}

#[test]
fn the_thesis_walking_model_loads_and_scores() {
    let Some(shared) = shared_dir() else { return };
    let dir = shared.join("data/cmu/derived/thesis_07_segments_csv");
    for fp in [FirstPoint::Condition, FirstPoint::Joint] {
        let model = walking_model(&shared, fp);
        let json = model.to_json();
        let again = HmmLfm::from_json(&json).expect("round trip");
        for f in ["test0_07_10.csv", "test1_07_11.csv"] {
            let t = segments_csv(&dir.join(f));
            let s = again.score(&t).expect("score");
            let path = again.segment(&t).expect("viterbi");
            let post = again.posteriors(&t).expect("posteriors");
            assert!(s.is_finite(), "{fp} {f}: {s}");
            assert!(path.log_probability.is_finite());
            for n in 0..post.rows() {
                let sum: f64 = post.row(n).iter().sum();
                assert!((sum - 1.0).abs() < 1e-9 && post.row(n).iter().all(|p| p.is_finite()));
            }
            // π = (0, 1, 0): every path starts in state 1
            assert_eq!(path.states[0], 1);
            eprintln!("{fp} {f}: log-likelihood {s:.3}, Viterbi {:?}", path.states);
        }
    }
}

#[test]
fn bad_inputs_give_typed_errors() {
    let truth = generating_model();
    let short = Trajectory::from_rows(&vec![vec![0.0; 4]; 19]).unwrap();
    assert!(matches!(
        truth.score(&short),
        Err(lfm_kernel::LfmError::TooShort { .. })
    ));
    let wide = Trajectory::from_rows(&vec![vec![0.0; 3]; 40]).unwrap();
    assert!(truth.segment(&wide).is_err());
    let opts = FitOptions::default();
    assert!(HmmLfm::fit(&[], &opts, |_| {}).is_err());
    assert!(matches!(
        HmmLfm::fit(&[short], &opts, |_| {}),
        Err(lfm_kernel::LfmError::TooShort { .. })
    ));
    let flat = Trajectory::from_rows(&vec![vec![1.0; 4]; 40]).unwrap();
    assert!(
        HmmLfm::fit(
            &[flat],
            &FitOptions {
                scale: Scale::None,
                ..opts.clone()
            },
            |_| {}
        )
        .is_err()
    );
    for bad in ["not json", r#"{"format": "hmmlfm-model", "version": 2}"#] {
        assert!(HmmLfm::from_json(bad).is_err());
    }
    let mut v: serde_json::Value = serde_json::from_str(&truth.to_json()).unwrap();
    v["states"][1]["spring"][0] = serde_json::json!(-1.0);
    let e = HmmLfm::from_json(&v.to_string()).unwrap_err().to_string();
    assert!(e.contains("states[1].spring[0]"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&truth.to_json()).unwrap();
    v["transition_matrix"][2] = serde_json::json!([0.5, 0.5, 0.5]);
    let e = HmmLfm::from_json(&v.to_string()).unwrap_err().to_string();
    assert!(e.contains("transition_matrix[2]"), "{e}");
}
