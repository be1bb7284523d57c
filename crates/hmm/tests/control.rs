//! Stopping a fit from the observer, the model kept when the objective decreases, M-step
//! solver failures, termination names, and per-step log-likelihoods.

use crate::common;

use std::ops::ControlFlow;

use common::ArEmission;
use hmm::{BaumWelchParams, FitWarning, Hmm, RowMatrix, Termination};

fn model(overshoot: bool, solver_fails: bool) -> Hmm<ArEmission> {
    let mut em = ArEmission::new(vec![0.5, -0.3], vec![0.0, 2.0], vec![1.0, 0.7]);
    em.overshoot = overshoot;
    em.solver_fails = solver_fails;
    let a = RowMatrix::from_rows(&[vec![0.9, 0.1], vec![0.2, 0.8]]).unwrap();
    Hmm::new(vec![0.6, 0.4], a, em).unwrap()
}

fn data() -> Vec<Vec<f64>> {
    let truth = model(false, false);
    (0..3)
        .map(|i| truth.sample_seeded(150, 40 + i).unwrap().sequence)
        .collect()
}

#[test]
fn an_observer_stops_the_fit_and_the_report_says_so() {
    let seqs = data();
    let fitter = BaumWelchParams::new()
        .tol(0.0)
        .max_iter(50)
        .build()
        .unwrap();
    let mut calls = 0;
    let (fitted, report) = fitter
        .fit(model(false, false), &seqs, |p| {
            calls += 1;
            if p.iteration == 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        })
        .unwrap();
    assert_eq!(report.termination, Termination::Stopped);
    assert_eq!(report.iterations, 3);
    assert_eq!(calls, 4, "no evaluation after the stop");
    // the returned model is the last one evaluated
    let s: f64 = fitted.score_sequences(&seqs).unwrap().iter().sum();
    assert_eq!(s, report.log_likelihood);

    // `false` stops too. Restarts run in parallel and a stop reaches them asynchronously:
    // the restart that reported is stopped, nothing reaches the observer after the stop, and
    // restarts that had not started do not run
    for n_init in [3, 8] {
        let fitter = BaumWelchParams::new()
            .n_init(n_init)
            .tol(0.0)
            .max_iter(100_000)
            .build()
            .unwrap();
        let mut after_stop = 0;
        let mut stopped = false;
        let (_, report) = fitter
            .fit_from_data::<ArEmission, _, _, _>(&(), 2, &seqs, |p| {
                if stopped {
                    after_stop += 1;
                }
                stopped |= p.restart == 1;
                p.restart != 1
            })
            .unwrap();
        assert_eq!(after_stop, 0);
        assert_eq!(report.termination, Termination::Stopped);
        assert!(report.restarts.len() >= 2);
        assert_eq!(report.restarts[1].termination, Termination::Stopped);
        assert!(report.restarts[1].iterations < 100_000);
    }
}

#[test]
fn a_decrease_of_the_objective_returns_the_model_before_it() {
    let seqs = data();
    let start = model(true, false);
    let before: f64 = start.score_sequences(&seqs).unwrap().iter().sum();
    let (fitted, report) = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(start.clone(), &seqs, |_| {})
        .unwrap();
    assert_eq!(report.termination, Termination::ObjectiveDecreased);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| matches!(w, FitWarning::ObjectiveDecreased { iteration: 1, .. }))
    );
    assert_eq!(report.history, vec![before]);
    assert_eq!(fitted.emission().s, start.emission().s);
    let after: f64 = fitted.score_sequences(&seqs).unwrap().iter().sum();
    assert_eq!(after, before);
}

#[test]
fn solver_failures_are_reported_and_end_a_stuck_fit() {
    let seqs = data();
    let (_, report) = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(model(false, true), &seqs, |_| {})
        .unwrap();
    assert_eq!(report.termination, Termination::MStepFailed);
    assert_eq!(report.iterations, 1);
    let failures = report
        .warnings
        .iter()
        .filter(|w| {
            matches!(w, FitWarning::MStepSolverFailed { moved: false, reason, .. }
                if reason == "stub solver gave up")
        })
        .count();
    assert_eq!(failures, 2, "one per state");
}

#[test]
fn termination_names_round_trip() {
    for t in Termination::ALL {
        assert_eq!(t.to_string().parse::<Termination>(), Ok(t));
    }
    assert_eq!(
        "max_iter".parse::<Termination>(),
        Ok(Termination::MaxIterations)
    );
    assert!("done".parse::<Termination>().is_err());
    assert_eq!(Termination::MaxIterations.to_string(), "max-iter");
}

#[test]
fn step_log_likelihoods_sum_to_the_score_and_match_prefix_scores() {
    let seqs = data();
    let m = model(false, false);
    let seq = &seqs[0][..40];
    let steps = m.step_scores(seq).unwrap();
    assert_eq!(steps.len(), 40);
    let total: f64 = steps.iter().sum();
    let score = m.score(seq).unwrap();
    assert!((total - score).abs() <= 1e-10 * score.abs());
    // independent truth: differences of the scores of prefixes
    for n in [1usize, 2, 17, 40] {
        let prefix = m.score(&seq[..n]).unwrap();
        let summed: f64 = steps[..n].iter().sum();
        assert!(
            (prefix - summed).abs() <= 1e-10 * prefix.abs(),
            "prefix {n}"
        );
    }
}
