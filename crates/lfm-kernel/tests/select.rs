//! Model selection (`lfm_kernel::select`) against independent truth: the folds partition the
//! sequences, each table entry equals a fit and a score done by hand, the choice follows the
//! documented rule, the result does not depend on the thread count, and on data drawn from a
//! 3-state model the held-out criterion prefers 3 states to 1.

use crate::common;

use common::thesis::{generating_model, sample_set};
use lfm_kernel::select::{Row, Summary, Task, TaskResult, run_task, summarise};
use lfm_kernel::{Criterion, FitOptions, HmmLfm, LfmError, Plan, Termination, select};

fn options() -> FitOptions {
    FitOptions::new()
        .n_init(1)
        .max_iter(8)
        .seed(5)
        .split_trials(0)
}

#[test]
fn plans_are_checked() {
    let bad = |r: Result<Plan, LfmError>, word: &str| {
        let e = r.expect_err("an invalid plan").to_string();
        assert!(e.contains(word), "{e}");
    };
    bad(Plan::new(&[], &[1], 2, Criterion::HeldOut, 4), "n_states");
    bad(
        Plan::new(&[2, 0], &[1], 2, Criterion::HeldOut, 4),
        "n_states",
    );
    bad(Plan::new(&[2], &[0], 2, Criterion::HeldOut, 4), "n_forces");
    bad(
        Plan::new(&[2], &[1], 5, Criterion::HeldOut, 4),
        "from 2 to 4",
    );
    bad(
        Plan::new(&[2], &[1], 1, Criterion::HeldOut, 4),
        "from 2 to 4",
    );
    bad(
        Plan::new(&[2], &[1], 2, Criterion::HeldOut, 1),
        "at least 2 sequences",
    );
    // BIC needs no folds; grids are sorted and made unique
    let p = Plan::new(&[4, 2, 4], &[3, 1], 99, Criterion::Bic, 1).unwrap();
    assert_eq!(
        (p.states.clone(), p.forces.clone(), p.folds),
        (vec![2, 4], vec![1, 3], 0)
    );
    assert_eq!(p.points(), vec![(2, 1), (2, 3), (4, 1), (4, 3)]);
    assert!(
        p.tasks()
            .iter()
            .all(|t| t.fold.is_none() && t.test.is_empty())
    );
    assert_eq!("heldout".parse::<Criterion>().unwrap(), Criterion::HeldOut);
    assert!(
        "aic"
            .parse::<Criterion>()
            .unwrap_err()
            .to_string()
            .contains("heldout or bic")
    );
}

#[test]
fn folds_hold_out_every_sequence_exactly_once() {
    for (n, folds) in [(2, 2), (7, 3), (9, 9), (10, 4)] {
        let p = Plan::new(&[1, 3], &[1, 2], folds, Criterion::HeldOut, n).unwrap();
        let tasks = p.tasks();
        assert_eq!(tasks.len(), 4 * folds);
        for (k, q) in p.points() {
            let mine: Vec<&Task> = tasks
                .iter()
                .filter(|t| (t.states, t.forces) == (k, q))
                .collect();
            let mut held: Vec<usize> = mine.iter().flat_map(|t| t.test.clone()).collect();
            held.sort_unstable();
            assert_eq!(held, (0..n).collect::<Vec<_>>(), "n {n} folds {folds}");
            for t in mine {
                assert!(!t.test.is_empty() && !t.train.is_empty());
                let mut all: Vec<usize> = t.train.iter().chain(&t.test).copied().collect();
                all.sort_unstable();
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "train and test partition");
                assert!(t.test.iter().all(|i| i % folds == t.fold.unwrap()));
            }
        }
    }
}

fn result(states: usize, forces: usize, fold: Option<usize>, ll: f64, used: usize) -> TaskResult {
    TaskResult {
        task: Task {
            states,
            forces,
            fold,
            train: vec![],
            test: vec![],
        },
        train_log_likelihood: 0.0,
        bic: -ll,
        n_free_params: 1,
        n_segments: 1,
        heldout_log_likelihood: ll,
        heldout_frames: 10,
        states_used: used,
        iterations: 1,
        termination: Termination::Converged,
        seconds: 1.0,
    }
}

#[test]
fn the_choice_is_the_best_point_that_uses_all_its_states() {
    let plan = Plan::new(&[2, 3, 4], &[1], 2, Criterion::HeldOut, 2).unwrap();
    let with_tasks = |v: Vec<TaskResult>| -> Vec<TaskResult> {
        let tasks = plan.tasks();
        v.into_iter()
            .map(|mut r| {
                r.task = tasks
                    .iter()
                    .find(|t| {
                        (t.states, t.forces, t.fold) == (r.task.states, r.task.forces, r.task.fold)
                    })
                    .unwrap()
                    .clone();
                r
            })
            .collect()
    };
    // per frame: K=2 → (−2, −4) mean −3; K=3 → (−1, −2) mean −1.5; K=4 → (0, −1) but a fold
    // left a state empty.
    let results = with_tasks(vec![
        result(2, 1, Some(0), -20.0, 2),
        result(2, 1, Some(1), -40.0, 2),
        result(3, 1, Some(0), -10.0, 3),
        result(3, 1, Some(1), -20.0, 3),
        result(4, 1, Some(0), 0.0, 4),
        result(4, 1, Some(1), -10.0, 3),
    ]);
    let s: Summary = summarise(&plan, &results).unwrap();
    let row = |i: usize| -> &Row { &s.rows[i] };
    assert_eq!(
        (row(0).score, row(1).score, row(2).score),
        (-3.0, -1.5, -0.5)
    );
    assert_eq!(row(0).per_fold, vec![-2.0, -4.0]);
    assert!(
        (row(0).sd.unwrap() - 2f64.sqrt()).abs() < 1e-15,
        "sample sd of (−2, −4)"
    );
    assert_eq!(row(2).states_used, 3);
    assert_eq!((s.best, s.uses_all_states), (1, true));
    // in any order
    let mut rev = results.clone();
    rev.reverse();
    assert_eq!(summarise(&plan, &rev).unwrap(), s);
    // when no point uses all its states, the best overall, flagged
    let none: Vec<TaskResult> = results
        .iter()
        .cloned()
        .map(|mut r| {
            r.states_used = 1;
            r
        })
        .collect();
    let s = summarise(&plan, &none).unwrap();
    assert_eq!((s.best, s.uses_all_states), (2, false));
    // a missing result is named
    let e = summarise(&plan, &results[1..]).unwrap_err().to_string();
    assert!(
        e.contains("2 states x 1 force, fold 1") && e.contains("found 0"),
        "{e}"
    );
    // BIC: smaller is better
    let bic = Plan::new(&[2, 3], &[1], 0, Criterion::Bic, 2).unwrap();
    let r = vec![result(2, 1, None, -5.0, 2), result(3, 1, None, -7.0, 3)];
    let r: Vec<TaskResult> = r
        .into_iter()
        .zip(bic.tasks())
        .map(|(mut r, t)| {
            r.task = t;
            r
        })
        .collect();
    let s = summarise(&bic, &r).unwrap();
    assert_eq!((s.rows[0].score, s.rows[1].score, s.best), (5.0, 7.0, 0));
    assert!(s.rows[0].sd.is_none() && s.rows[0].per_fold.is_empty());
}

#[test]
fn selection_equals_fits_by_hand_prefers_the_true_state_count_and_ignores_threads() {
    let truth = generating_model(); // 3 states, 4 outputs, 1 force
    let (data, _) = sample_set(&truth, 4, 12, 17);
    let plan = Plan::new(&[1, 3], &[1], 2, Criterion::HeldOut, data.len()).unwrap();
    let opts = options();
    let in_pool = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| select(&data, &opts, &plan, |_| ()).unwrap())
    };
    let sel = in_pool(2);

    // each fold's entry is a fit on the other sequences and a score of the held-out ones
    for r in &sel.results {
        let fold = r.task.fold.unwrap();
        let train: Vec<_> = (0..4)
            .filter(|i| i % 2 != fold)
            .map(|i| data[i].clone())
            .collect();
        let (m, rep) = HmmLfm::fit(&train, &opts.clone().n_states(r.task.states), |_| ()).unwrap();
        let (mut ll, mut frames) = (0.0, 0);
        for i in (0..4).filter(|i| i % 2 == fold) {
            let s = m.score_details(&data[i]).unwrap();
            ll += s.log_likelihood;
            frames += s.n_frames;
        }
        assert_eq!((r.heldout_log_likelihood, r.heldout_frames), (ll, frames));
        assert_eq!(
            (r.train_log_likelihood, r.bic),
            (rep.log_likelihood, rep.bic)
        );
    }
    let rows = &sel.summary.rows;
    assert_eq!((rows[0].states, rows[1].states), (1, 3));
    assert!(
        rows[1].score > rows[0].score + 0.5,
        "3 states explain held-out data of a 3-state model better than 1: {} vs {}",
        rows[1].score,
        rows[0].score
    );
    assert_eq!(sel.summary.best, 1, "{:?}", sel.summary);
    assert_eq!((sel.chosen.task.fold, sel.chosen.task.states), (None, 3));
    // the chosen model is the fit of the chosen point to all the data
    let (all, _) = HmmLfm::fit(&data, &opts.clone().n_states(3), |_| ()).unwrap();
    assert_eq!(sel.model.to_json(), all.to_json());

    // one thread: the same numbers apart from timings
    let one = in_pool(1);
    let strip = |s: &Summary| {
        let mut s = s.clone();
        s.rows.iter_mut().for_each(|r| r.seconds = 0.0);
        s
    };
    assert_eq!(strip(&one.summary), strip(&sel.summary));
    assert_eq!(one.model.to_json(), sel.model.to_json());
    // results travel as JSON unchanged
    let text = serde_json::to_string(&sel.results).unwrap();
    let back: Vec<TaskResult> = serde_json::from_str(&text).unwrap();
    assert_eq!(back, sel.results);
}

#[test]
fn run_task_checks_its_indices_and_the_observer_stops_a_selection() {
    let truth = generating_model();
    let (data, _) = sample_set(&truth, 3, 4, 3);
    let t = Task {
        states: 2,
        forces: 1,
        fold: Some(0),
        train: vec![0, 5],
        test: vec![1],
    };
    let e = run_task(&data, &options(), &t, |_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("sequence 5") && e.contains("below 3"), "{e}");
    let t = Task {
        states: 2,
        forces: 1,
        fold: None,
        train: vec![],
        test: vec![],
    };
    assert!(run_task(&data, &options(), &t, |_| ()).is_err());

    let plan = Plan::new(&[1, 2], &[1], 3, Criterion::HeldOut, 3).unwrap();
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let r = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| {
            select(&data, &options(), &plan, |p| {
                assert_eq!(p.total, 7);
                calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                std::ops::ControlFlow::Break(())
            })
        });
    assert!(matches!(r, Err(LfmError::Stopped)), "{r:?}");
    assert_eq!(
        calls.into_inner(),
        1,
        "one thread: no task starts after the stop"
    );

    // a fit that fails names its grid point and fold (a second lengthscale exists only at Q = 2)
    let fixed: lfm_kernel::constraints::Fixed = "lengthscale[1]=2".parse().unwrap();
    let opts = options().constraints(lfm_kernel::Constraints {
        fixed: vec![fixed],
        tied: vec![],
    });
    let plan = Plan::new(&[1], &[2, 1], 3, Criterion::HeldOut, 3).unwrap();
    let e = select(&data, &opts, &plan, |_| ()).unwrap_err();
    assert!(matches!(e, LfmError::InTask { .. }), "{e:?}");
    let e = e.to_string();
    assert!(
        e.starts_with("1 state x 1 force, fold 1: ") && e.contains("lengthscale[1]"),
        "{e}"
    );
}
