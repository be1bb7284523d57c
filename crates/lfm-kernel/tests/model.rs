//! HMM-LFM learning end to end: recovery of the thesis' synthetic primitives, monotone EM,
//! determinism across thread counts, sampling/prediction, and the thesis' trained walking
//! model.

#![allow(clippy::print_stderr, clippy::needless_range_loop)]

use crate::common;

use common::thesis::{best_permutation_accuracy, generating_model, sample_set, walking_model};
use common::*;
use lfm_kernel::{
    FirstPoint, FitOptions, HmmLfm, MStepOptions, PriorChoice, Scale, Termination, Trajectory,
    linspace,
};

fn monotone(history: &[f64]) -> bool {
    history.windows(2).all(|w| w[1] >= w[0] - 1e-9 * w[0].abs())
}

/// MAP-EM's objective never decreases between repairs (a repair or a kept split trial may
/// lower it at the M-step it precedes).
fn monotone_between_repairs(report: &lfm_kernel::FitReport) -> bool {
    let mut cuts: Vec<usize> = report.repairs.iter().map(|r| r.iteration).collect();
    cuts.push(report.objective_history.len());
    let mut from = 0;
    cuts.iter().all(|&to| {
        let ok = monotone(&report.objective_history[from..to]);
        from = to;
        ok
    })
}

#[test]
fn recovers_the_thesis_primitives_from_scratch() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 10, 20, 1001);
    let (test, test_states) = sample_set(&truth, 10, 20, 2001);
    let opts = FitOptions::new().seed(1);
    let (model, report) = HmmLfm::fit(&train, &opts, |_| {}).expect("fit");
    // MAP-EM: the log-likelihood plus the log prior never decreases
    assert!(
        monotone_between_repairs(&report),
        "EM decreased: {:?}",
        report.objective_history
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
fn warm_started_m_steps_save_em_iterations() {
    // The same data, seed and restart; only the M-step's memory between EM iterations differs.
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 10, 20, 1001);
    // (warm starts are of plain M-steps: preconditioned ones start afresh)
    let fit = |warm_start: bool| {
        let m_step = MStepOptions {
            warm_start,
            precondition: lfm_kernel::Precondition::Never,
            ..MStepOptions::default()
        };
        let opts = FitOptions::new().seed(1).n_init(1).m_step(m_step);
        HmmLfm::fit(&train, &opts, |_| {}).expect("fit").1
    };
    let (warm, cold) = (fit(true), fit(false));
    eprintln!(
        "warm: {} iterations ({}), log-likelihood {:.3}; cold: {} iterations ({}), {:.3}",
        warm.iterations,
        warm.termination,
        warm.log_likelihood,
        cold.iterations,
        cold.termination,
        cold.log_likelihood
    );
    assert!(
        monotone_between_repairs(&warm),
        "EM decreased: {:?}",
        warm.objective_history
    );
    assert_eq!(warm.termination, Termination::Converged);
    // (the counts depend on the EM path at rounding level: 12 against 100 when written)
    assert!(
        warm.iterations < cold.iterations,
        "warm {} vs cold {} iterations",
        warm.iterations,
        cold.iterations
    );
    assert!(
        warm.log_likelihood >= cold.log_likelihood - 1e-3 * cold.log_likelihood.abs(),
        "warm {} vs cold {}",
        warm.log_likelihood,
        cold.log_likelihood
    );
}

#[test]
fn em_is_monotone_and_finite_in_both_modes_and_with_restarts() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 3, 8, 77);
    for (fp, prior) in [
        (FirstPoint::Condition, PriorChoice::Default),
        (FirstPoint::Joint, PriorChoice::Default),
        (FirstPoint::Condition, PriorChoice::None),
    ] {
        let opts = FitOptions::new()
            .first_point(fp)
            .n_init(2)
            .max_iter(15)
            .seed(5)
            .priors(prior.clone());
        let (model, report) = HmmLfm::fit(&train, &opts, |_| {}).expect("fit");
        assert!(
            monotone_between_repairs(&report),
            "{fp}: {:?}",
            report.objective_history
        );
        if prior == PriorChoice::None {
            // maximum likelihood: the objective is the log-likelihood
            assert_eq!(report.objective_history, report.history);
        }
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
    let opts = FitOptions::new().n_init(2).max_iter(5).seed(9);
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

/// A trajectory from a `thesis_07_segments_csv` file (one row per segment of 20 frames × 4
/// outputs), read with the crate's CSV reader: each row after the first adds its last 19
/// frames (the first frame is the previous segment's last).
fn segments_csv(path: &std::path::Path) -> Trajectory {
    let bytes = std::fs::read(path).expect("read");
    let rows = lfm_kernel::io::csv::parse_csv(&path.display().to_string(), &bytes, None)
        .expect("csv")
        .remove(0);
    assert_eq!(rows.outputs.len(), 80);
    let mut data: Vec<f64> = Vec::new();
    for (n, v) in rows.values.chunks(80).enumerate() {
        data.extend_from_slice(if n == 0 { v } else { &v[4..] });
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
    assert!(HmmLfm::fit(&[flat], &opts.clone().scale(Scale::None), |_| {}).is_err());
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

/// The same model with its input scale multiplied by `c`.
fn rescaled(model: &HmmLfm, c: f64) -> HmmLfm {
    let mut v: serde_json::Value = serde_json::from_str(&model.to_json()).unwrap();
    v["input_scale"] = serde_json::json!(model.input_scale() * c);
    HmmLfm::from_json(&v.to_string()).unwrap()
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-9 * b.abs().max(1.0),
        "{what}: {a} vs {b}"
    );
}

#[test]
fn log_likelihoods_are_in_the_users_units() {
    // Multiplying the data by c and the input scale by c leaves the model-unit values alone,
    // so every reported log-likelihood moves by exactly −n ln c, n = the values covered.
    let truth = generating_model();
    let (ys, _) = sample_set(&truth, 2, 7, 17);
    for fp in [FirstPoint::Condition, FirstPoint::Joint] {
        let base = truth.clone().with_first_point(fp);
        let per_segment_values = match fp {
            FirstPoint::Condition => 19 * 4,
            FirstPoint::Joint => 20 * 4,
        };
        for c in [1e-3, 0.37, 4.0, 1e4] {
            let model = rescaled(&base, c);
            for y in &ys {
                let yc = y.scaled(c);
                let shift = |n: usize| -(n as f64) * c.ln();
                let d0 = base.score_details(y).unwrap();
                let d1 = model.score_details(&yc).unwrap();
                assert_eq!(d0.n_values, 7 * per_segment_values);
                assert_eq!(d1.n_values, d0.n_values);
                assert_eq!(d0.n_frames * 4, d0.n_values);
                close(
                    d1.log_likelihood,
                    d0.log_likelihood + shift(d0.n_values),
                    "score",
                );
                close(
                    model.score(&yc).unwrap(),
                    d1.log_likelihood,
                    "score vs details",
                );
                let summed: f64 = d1.per_segment.iter().sum();
                close(summed, d1.log_likelihood, "per-segment sum");
                for (a, b) in d1.per_segment.iter().zip(&d0.per_segment) {
                    close(*a, b + shift(per_segment_values), "per segment");
                }
                let (v0, v1) = (base.segment(y).unwrap(), model.segment(&yc).unwrap());
                assert_eq!(v0.states, v1.states);
                close(
                    v1.log_probability,
                    v0.log_probability + shift(d0.n_values),
                    "viterbi",
                );
                let (e0, e1) = (
                    base.emission_log_densities(y).unwrap(),
                    model.emission_log_densities(&yc).unwrap(),
                );
                for (a, b) in e1.as_slice().iter().zip(e0.as_slice()) {
                    close(*a, b + shift(per_segment_values), "emission density");
                }
            }
        }
    }
    // a fit at scale s on Y and at scale c·s on c·Y is the same fit in model units; its
    // reported log-likelihoods move by −n ln c (c a power of two, so that the model-unit data
    // are the same to the bit and so is the fit)
    let c = 32.0;
    let opts = FitOptions::new().n_init(1).max_iter(3).seed(2);
    let scaled: Vec<Trajectory> = ys.iter().map(|y| y.scaled(c)).collect();
    let (m0, r0) = HmmLfm::fit(&ys, &opts.clone().scale(Scale::Value(2.0)), |_| {}).unwrap();
    let (m1, r1) = HmmLfm::fit(&scaled, &opts.scale(Scale::Value(2.0 * c)), |_| {}).unwrap();
    let n = r0.n_values;
    // 2 trajectories of 7 segments, 19 values per output each, plus each first frame (the
    // learned start)
    assert_eq!(n, 2 * 7 * 19 * 4 + 2 * 4);
    let shift = -(n as f64) * c.ln();
    close(
        r1.log_likelihood,
        r0.log_likelihood + shift,
        "fit log-likelihood",
    );
    for (a, b) in r1.history.iter().zip(&r0.history) {
        close(*a, b + shift, "history");
    }
    close(r1.bic, r0.bic - 2.0 * shift, "bic");
    let info = m1.fit_info().unwrap();
    assert_eq!(info.n_values, Some(n));
    assert_eq!(info.units, "data");
    close(info.log_likelihood, r1.log_likelihood, "fit info");
    // and the fit's figure is the score of its training data
    let total: f64 = scaled.iter().map(|y| m1.score(y).unwrap()).sum();
    close(total, r1.log_likelihood, "fit vs score");
    let total0: f64 = ys.iter().map(|y| m0.score(y).unwrap()).sum();
    close(total0, r0.log_likelihood, "fit vs score at scale 2");
}

#[test]
fn a_fit_in_other_units_is_the_same_fit() {
    // Without input scaling the fit sees c·Y in the data's own units. The model is equivariant
    // (sensitivities × c, noise × c², the priors, floor and starting points alike) and so must
    // be the search: every coordinate the M-step moves is a logarithm or a sensitivity in a
    // unit of the data, so the fits agree up to rounding (c not a power of two). Rounding is
    // all, but the line search amplifies it from one M-step to the next (a flipped acceptance
    // test), so the check covers one EM iteration from random states; with the sensitivities
    // optimised as they are, that first M-step already differs by hundreds of nats.
    let truth = generating_model();
    let (ys, _) = sample_set(&truth, 2, 7, 23);
    let c = 37.3;
    let scaled: Vec<Trajectory> = ys.iter().map(|y| y.scaled(c)).collect();
    let opts = FitOptions::new()
        .n_init(1)
        .max_iter(1)
        .seed(4)
        .init(lfm_kernel::InitStrategy::Random)
        .scale(Scale::None);
    let (m0, r0) = HmmLfm::fit(&ys, &opts, |_| {}).unwrap();
    let (m1, r1) = HmmLfm::fit(&scaled, &opts, |_| {}).unwrap();
    let shift = -(r0.n_values as f64) * c.ln();
    let near = |a: f64, b: f64, what: &str| {
        assert!((a - b).abs() <= 1e-6 * b.abs(), "{what}: {a} vs {b}");
    };
    assert_eq!(r0.history.len(), r1.history.len());
    for (a, b) in r1.history.iter().zip(&r0.history) {
        near(*a, b + shift, "history");
    }
    for (y0, y1) in ys.iter().zip(&scaled) {
        assert_eq!(
            m0.segment(y0).unwrap().states,
            m1.segment(y1).unwrap().states
        );
    }
    for (s0, s1) in m0.emission().states().iter().zip(m1.emission().states()) {
        for o in 0..s0.params.n_outputs() {
            let (a, b) = (s1.params.spring()[o], s0.params.spring()[o]);
            assert!((a - b).abs() <= 1e-5 * b, "spring: {a} vs {b}");
            for f in 0..s0.params.n_forces() {
                let (a, b) = (s1.params.sensitivity(o, f), s0.params.sensitivity(o, f));
                assert!(
                    (a - c * b).abs() <= 1e-5 * (c * b).abs(),
                    "sensitivity: {a} vs {}",
                    c * b
                );
            }
        }
    }
}

#[test]
fn options_are_checked_once_with_their_names_and_ranges() {
    use lfm_kernel::{FitOption, LfmError};
    let cases: Vec<(FitOptions, FitOption, &str)> = vec![
        (
            FitOptions::new().n_states(0),
            FitOption::NStates,
            "n_states = 0",
        ),
        (
            FitOptions::new().n_forces(0),
            FitOption::NForces,
            "n_forces = 0",
        ),
        (
            FitOptions::new().segment_len(1),
            FitOption::SegmentLen,
            ">= 2",
        ),
        (FitOptions::new().times((2.0, 1.0)), FitOption::Times, "2:1"),
        (
            FitOptions::new().scale(Scale::Value(-1.0)),
            FitOption::Scale,
            "-1",
        ),
        (FitOptions::new().n_init(0), FitOption::NInit, "n_init = 0"),
        (FitOptions::new().tol(f64::NAN), FitOption::Tol, "NaN"),
        (
            FitOptions::new().pseudo_count(-1.0),
            FitOption::PseudoCount,
            ">= 0",
        ),
        (
            FitOptions::new().m_step(MStepOptions {
                memory: 0,
                ..MStepOptions::default()
            }),
            FitOption::MStepMemory,
            "m_step.memory = 0",
        ),
    ];
    let truth = generating_model();
    let (ys, _) = sample_set(&truth, 1, 3, 5);
    for (opts, option, text) in cases {
        let Err(LfmError::InvalidOption(e)) = opts.check() else {
            panic!("{option:?} accepted")
        };
        assert_eq!(e.option, option);
        assert!(e.to_string().contains(text), "{e}");
        assert!(e.to_string().contains("expected"), "{e}");
        // the fit calls the same check before any work
        let Err(LfmError::InvalidOption(f)) = HmmLfm::fit(&ys, &opts, |_| {}) else {
            panic!("fit accepted {option:?}")
        };
        assert_eq!(f, e);
    }
    assert!(FitOptions::new().check().is_ok());
}

#[test]
fn a_fit_stops_when_the_observer_says_so() {
    use std::ops::ControlFlow;
    let truth = generating_model();
    let (ys, _) = sample_set(&truth, 2, 5, 8);
    let mut seen = Vec::new();
    let (model, report) = HmmLfm::fit(&ys, &FitOptions::new().n_init(3).tol(0.0), |p| {
        seen.push((p.restart, p.iteration));
        if p.restart == 1 && p.iteration == 2 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap();
    assert_eq!(report.termination, lfm_kernel::Termination::Stopped);
    // restarts run in parallel: restart 1 stopped, nothing was reported after the stop, and
    // restarts not started by then never ran
    assert!((2..=3).contains(&report.restarts.len()));
    assert_eq!(
        report.restarts[1].termination,
        lfm_kernel::Termination::Stopped
    );
    assert_eq!(*seen.last().unwrap(), (1, 2));
    let info = model.fit_info().unwrap();
    assert_eq!(info.termination, lfm_kernel::Termination::Stopped);
    let again = HmmLfm::from_json(&model.to_json()).unwrap();
    assert_eq!(again.fit_info(), Some(info));
    assert!(model.to_json().contains("\"termination\": \"stopped\""));
}

#[test]
fn version_1_files_still_load() {
    let truth = generating_model();
    let mut v: serde_json::Value = serde_json::from_str(&truth.to_json()).unwrap();
    assert_eq!(v["version"], 2);
    v["version"] = 1.into();
    v["fit"] = serde_json::json!({
        "log_likelihood": -12.5, "iterations": 3, "termination": "max_iter",
        "history": [-20.0, -15.0, -13.0, -12.5], "seed": 4, "aic": 1.0, "bic": 2.0
    });
    let m = HmmLfm::from_json(&v.to_string()).unwrap();
    let info = m.fit_info().unwrap();
    assert_eq!(info.termination, lfm_kernel::Termination::MaxIterations);
    assert_eq!(info.units, "model");
    assert_eq!(info.n_values, None);
    let (y, _) = truth.sample(4, 3).unwrap();
    assert_eq!(m.score(&y).unwrap(), truth.score(&y).unwrap());
    // written back as version 2, keeping the note that the figures are in model units
    let w: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
    assert_eq!(w["version"], 2);
    assert_eq!(w["fit"]["units"], "model");
    assert_eq!(w["fit"]["termination"], "max-iter");
}

fn path(s: &str) -> lfm_kernel::ParamPath {
    s.parse().expect("a valid path")
}

#[test]
fn fixed_and_tied_parameters_hold_in_user_units_and_map_em_is_monotone() {
    use lfm_kernel::Constraints;
    use lfm_kernel::constraints::Fixed;
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 6, 20, 1001);
    // values in the user's units: the data are scaled by 2 before fitting, so a sensitivity
    // of 2 and a noise variance of 4e-3 in the data's units are 1 and 1e-3 in model units
    let c = 2.0;
    let constraints = Constraints {
        fixed: vec![
            Fixed {
                parameter: path("sensitivity"),
                value: 2.0,
            },
            Fixed {
                parameter: path("states[1].noise_var[3]"),
                value: 4e-3,
            },
        ],
        tied: vec![vec![
            path("states[0].spring[0]"),
            path("states[0].spring[1]"),
        ]],
    };
    let opts = FitOptions::new()
        .seed(1)
        .n_init(1)
        .scale(Scale::Value(c))
        .constraints(constraints.clone());
    let (model, report) = HmmLfm::fit(&train, &opts, |_| {}).expect("fit");
    let states = model.emission().states();
    for s in states {
        assert!(s.params.sensitivity_flat().iter().all(|&v| v == 1.0));
    }
    assert_eq!(states[1].noise.as_slice()[3], 1e-3);
    assert_eq!(states[0].params.spring()[0], states[0].params.spring()[1]);
    assert_ne!(states[1].params.spring()[0], states[1].params.spring()[1]);
    // free parameters: 3 states × (4 + 4 + 4 + 1 + 4 + 8 for the start) + 2 + 6 = 83, minus
    // 12 sensitivities, one noise variance and one tied spring
    assert_eq!(report.n_free_params, 83 - 12 - 1 - 1);
    // MAP-EM: the objective (log-likelihood + log prior) never decreases
    assert!(
        monotone_between_repairs(&report),
        "{:?}",
        report.objective_history
    );
    assert!(report.log_prior < 0.0);
    let last = report.history.len() - 1;
    close(
        report.objective_history[last] - report.history[last],
        report.log_prior,
        "log prior",
    );
    // the model file keeps constraints (model units) and priors; reading it back gives the
    // same model and free-parameter count
    let json = model.to_json();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["constraints"]["fixed"][0]["value"], 1.0);
    assert_eq!(v["constraints"]["fixed"][1]["value"], 1e-3);
    assert!(v["priors"]["parameters"].as_array().unwrap().len() >= 3);
    let back = HmmLfm::from_json(&json).expect("round trip");
    assert_eq!(back.to_json(), json);
    assert_eq!(back.hmm().n_free_params(), report.n_free_params);
    // a file whose state breaks its constraints is refused, naming the parameter
    let broken = {
        let mut w = v.clone();
        w["states"][1]["noise_var"][3] = serde_json::json!(0.5);
        w.to_string()
    };
    let e = HmmLfm::from_json(&broken).unwrap_err().to_string();
    assert!(
        e.contains("constraints: states[1].noise_var[3]: is 0.5"),
        "{e}"
    );
    // maximum likelihood: no prior in the objective, none in the file
    let (ml, ml_report) =
        HmmLfm::fit(&train, &opts.clone().priors(PriorChoice::None), |_| {}).expect("fit");
    assert_eq!(ml_report.log_prior, 0.0);
    assert!(!ml.to_json().contains("\"priors\""));
}

#[test]
fn constraints_that_do_not_fit_the_model_are_refused_before_any_work() {
    use lfm_kernel::constraints::Fixed;
    use lfm_kernel::{Constraints, LfmError};
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 2, 5, 1);
    for (constraints, message) in [
        (
            Constraints {
                fixed: vec![Fixed {
                    parameter: path("spring[4]"),
                    value: 1.0,
                }],
                tied: vec![],
            },
            "invalid constraint states[*].spring[4]=1: output index 4 is out of range: the \
             model has 4 outputs (0 to 3)",
        ),
        (
            Constraints {
                fixed: vec![],
                tied: vec![vec![path("lengthscale")]],
            },
            "invalid constraint states[*].lengthscale[*]: names one parameter per state",
        ),
    ] {
        let opts = FitOptions::new().constraints(constraints);
        let e = HmmLfm::fit(&train, &opts, |_| {}).unwrap_err();
        assert!(matches!(e, LfmError::InvalidSpec { .. }), "{e:?}");
        assert!(e.to_string().starts_with(message), "{e}");
        assert!(e.is_input_error());
    }
}

#[test]
fn the_learned_start_models_the_first_frame_and_starts_samples() {
    let truth = generating_model();
    let (ys, _) = sample_set(&truth, 4, 6, 31);
    // trajectories that start away from 0
    let ys: Vec<Trajectory> = ys
        .iter()
        .enumerate()
        .map(|(i, y)| {
            let d = y.n_outputs();
            let v: Vec<f64> = y
                .as_slice()
                .iter()
                .enumerate()
                .map(|(j, x)| x + 0.3 * (i as f64 + 1.0) + 0.1 * (j % d) as f64)
                .collect();
            Trajectory::new(d, v).unwrap()
        })
        .collect();
    let c = 2.0;
    let opts = FitOptions::new()
        .n_init(1)
        .max_iter(10)
        .seed(3)
        .scale(Scale::Value(c));
    let (model, report) = HmmLfm::fit(&ys, &opts, |_| {}).expect("fit");
    assert!(model.emission().has_start());
    // every frame is covered: the first one of each trajectory too
    assert_eq!(report.n_values, 4 * 6 * 19 * 4 + 4 * 4);
    let details = model.score_details(&ys[0]).unwrap();
    assert_eq!(details.n_frames, ys[0].n_frames());
    close(
        details.per_segment.iter().sum::<f64>(),
        details.log_likelihood,
        "per-segment sum",
    );
    // the first segment's density is the model without a start plus the start's normal
    // density of the first frame (user units: minus D ln c)
    let json: serde_json::Value = serde_json::from_str(&model.to_json()).unwrap();
    let mut without = json.clone();
    without.as_object_mut().unwrap().remove("start");
    let without = HmmLfm::from_json(&without.to_string()).unwrap();
    assert!(!without.emission().has_start());
    let (e1, e0) = (
        model.emission_log_densities(&ys[0]).unwrap(),
        without.emission_log_densities(&ys[0]).unwrap(),
    );
    let y0: Vec<f64> = ys[0].as_slice()[..4].iter().map(|v| v / c).collect();
    for k in 0..3 {
        let mean = json["start"]["mean"][k].as_array().unwrap();
        let var = json["start"]["var"][k].as_array().unwrap();
        let by_hand: f64 = (0..4)
            .map(|o| {
                let (m, v) = (mean[o].as_f64().unwrap(), var[o].as_f64().unwrap());
                -0.5 * ((y0[o] - m).powi(2) / v + (2.0 * std::f64::consts::PI * v).ln())
            })
            .sum::<f64>()
            - 4.0 * c.ln();
        close(e1.row(0)[k] - e0.row(0)[k], by_hand, "start density");
        for n in 1..e1.rows() {
            assert_eq!(e1.row(n)[k], e0.row(n)[k]);
        }
    }
    // the start means sit among the first frames (model units)
    for o in 0..4 {
        let firsts: Vec<f64> = ys.iter().map(|y| y.as_slice()[o] / c).collect();
        let (lo, hi) = firsts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        for k in 0..3 {
            let m = json["start"]["mean"][k][o].as_f64().unwrap();
            assert!(m >= lo - 1e-9 && m <= hi + 1e-9, "{m} not in [{lo}, {hi}]");
        }
    }
    // samples start from it: a start pinned at 5 (model units) with a tiny variance
    let mut pinned = json.clone();
    for k in 0..3 {
        pinned["start"]["mean"][k] = serde_json::json!([5.0, 5.0, 5.0, 5.0]);
        pinned["start"]["var"][k] = serde_json::json!([1e-10, 1e-10, 1e-10, 1e-10]);
    }
    let pinned = HmmLfm::from_json(&pinned.to_string()).unwrap();
    let (y, _) = pinned.sample(3, 9).unwrap();
    for &v in &y.as_slice()[..4] {
        assert!((v - 5.0 * c).abs() < 1e-3, "{v}");
    }
    // a bad start is refused, naming the field
    let mut bad = json.clone();
    bad["start"]["var"][1] = serde_json::json!([1.0, -1.0, 1.0, 1.0]);
    let e = HmmLfm::from_json(&bad.to_string()).unwrap_err().to_string();
    assert!(
        e.contains("start.var[1][1]: -1; expected a positive number"),
        "{e}"
    );
    // off: the first frame is not modelled; joint mode never learns it
    for opts in [
        opts.clone().learn_start(false),
        opts.clone().first_point(FirstPoint::Joint),
    ] {
        let (m, r) = HmmLfm::fit(&ys, &opts, |_| {}).expect("fit");
        assert!(!m.emission().has_start());
        assert!(!m.to_json().contains("\"start\""));
        let per_segment = match opts.get_first_point() {
            FirstPoint::Condition => 19 * 4,
            FirstPoint::Joint => 20 * 4,
        };
        assert_eq!(r.n_values, 4 * 6 * per_segment);
    }
}

/// Deletes a share `p` of the values of `t` at random (`NaN`), seeded.
fn with_holes(t: &Trajectory, p: f64, seed: u64) -> Trajectory {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let data = t
        .as_slice()
        .iter()
        .map(|&v| if rng.random::<f64>() < p { f64::NAN } else { v })
        .collect();
    Trajectory::new(t.n_outputs(), data).expect("trajectory")
}

/// With a tenth of the values deleted: EM is monotone in both modes (its statistics are the
/// expected ones), the fit reports the missing values, the true model's Viterbi paths on the
/// holed data agree with those on the complete data, and a fit from scratch on holed data
/// still finds the primitives.
#[test]
fn missing_values_keep_em_monotone_and_the_segmentation() {
    let truth = generating_model();
    let (train, _) = sample_set(&truth, 10, 20, 1001);
    let (test, test_states) = sample_set(&truth, 10, 20, 2001);
    let holed: Vec<Trajectory> = train
        .iter()
        .enumerate()
        .map(|(i, t)| with_holes(t, 0.1, i as u64))
        .collect();
    let n_missing: usize = holed.iter().map(Trajectory::n_missing).sum();
    assert!(n_missing > 0);
    for fp in [FirstPoint::Condition, FirstPoint::Joint] {
        let opts = FitOptions::new()
            .first_point(fp)
            .n_init(1)
            .max_iter(8)
            .seed(3);
        let (_, report) = HmmLfm::fit(&holed[..3], &opts, |_| {}).expect("fit");
        assert!(
            monotone_between_repairs(&report),
            "{fp}: {:?}",
            report.objective_history
        );
        let in_three: usize = holed[..3].iter().map(Trajectory::n_missing).sum();
        assert_eq!(report.n_missing, in_three);
    }
    let (mut same, mut total) = (0, 0);
    for (t, h) in train.iter().zip(&holed) {
        let a = truth.segment(t).expect("viterbi").states;
        let b = truth.segment(h).expect("viterbi").states;
        same += a.iter().zip(&b).filter(|(x, y)| x == y).count();
        total += a.len();
    }
    let agreement = same as f64 / total as f64;
    eprintln!("true model, holed against complete data: {agreement:.3} of segments agree");
    assert!(agreement >= 0.95, "{agreement}");
    let (model, report) = HmmLfm::fit(&holed, &FitOptions::new().seed(1), |_| {}).expect("fit");
    assert!(monotone_between_repairs(&report));
    let decoded: Vec<Vec<usize>> = test
        .iter()
        .map(|t| with_holes(t, 0.1, 99))
        .map(|t| model.segment(&t).expect("viterbi").states)
        .collect();
    let (acc, _) = best_permutation_accuracy(&decoded, &test_states, 3);
    eprintln!(
        "fit on holed data: held-out (holed) accuracy {:.1} %, {} iterations",
        100.0 * acc,
        report.iterations
    );
    assert!(acc >= 0.95, "held-out accuracy {acc}");
}
