//! Baum–Welch: monotonicity, determinism across thread counts, restarts, dead states, reports.

use crate::common;

use common::{ArEmission, random_stochastic, random_transition};
use hmm::{
    BaumWelchParams, EmissionStage, FitReport, FitWarning, GaussianEmission, GaussianInit, Hmm,
    HmmError, Pairwise, RowMatrix, Termination,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_gaussian_model(
    k: usize,
    d: usize,
    spread: f64,
    rng: &mut ChaCha8Rng,
) -> Hmm<GaussianEmission> {
    let means: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..d).map(|_| rng.random_range(-spread..spread)).collect())
        .collect();
    let covs: Vec<RowMatrix> = (0..k)
        .map(|_| {
            // Σ = B Bᵀ + 0.2 I
            let b: Vec<f64> = (0..d * d).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut c = RowMatrix::zeros(d, d);
            for i in 0..d {
                for j in 0..d {
                    c[(i, j)] = (0..d).map(|l| b[i * d + l] * b[j * d + l]).sum::<f64>()
                        + if i == j { 0.2 } else { 0.0 };
                }
            }
            c
        })
        .collect();
    let em = GaussianEmission::new(&RowMatrix::from_rows(&means).unwrap(), &covs).unwrap();
    Hmm::new(random_stochastic(k, rng), random_transition(k, rng), em).unwrap()
}

fn sample_sequences<E: hmm::Emission>(
    model: &Hmm<E>,
    lens: &[usize],
    seed: u64,
) -> Vec<E::SequenceBuf> {
    lens.iter()
        .enumerate()
        .map(|(i, &n)| {
            model
                .sample_seeded(n, seed * 1000 + i as u64)
                .unwrap()
                .sequence
        })
        .collect()
}

/// `objective_history` non-decreasing to 1e-9 relative, and every entry finite.
fn assert_monotone(report: &FitReport, what: &str) {
    assert!(
        report.objective_history.iter().all(|v| v.is_finite()),
        "{what}: non-finite"
    );
    for (i, w) in report.objective_history.windows(2).enumerate() {
        assert!(
            w[1] >= w[0] - 1e-9 * w[0].abs(),
            "{what}: objective decreased at iteration {}: {} -> {}",
            i + 1,
            w[0],
            w[1]
        );
    }
    assert!(
        !report
            .warnings
            .iter()
            .any(|w| matches!(w, FitWarning::ObjectiveDecreased { .. })),
        "{what}"
    );
}

fn log_prior(model: &Hmm<GaussianEmission>, c: f64) -> f64 {
    let pos = |p: &f64| if *p > 0.0 { p.ln() } else { 0.0 };
    c * (model.initial_probs().iter().map(pos).sum::<f64>()
        + model
            .transition_matrix()
            .as_slice()
            .iter()
            .map(pos)
            .sum::<f64>())
}

#[test]
fn em_is_monotone_on_random_gaussian_data_and_starts() {
    for seed in 0..16u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let k = 2 + (seed as usize % 3);
        let d = 1 + (seed as usize / 3) % 3;
        let truth = random_gaussian_model(k, d, 3.0, &mut rng);
        let seqs = sample_sequences(&truth, &[150, 80, 40], seed);
        let pseudo = [0.0, 0.5, 2.0][seed as usize % 3];
        let fitter = BaumWelchParams::new()
            .max_iter(40)
            .tol(0.0)
            .pseudo_count(pseudo)
            .seed(seed)
            .n_init(2)
            .build()
            .unwrap();
        let (model, report) = fitter
            .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), k, &seqs, |_| {})
            .unwrap();
        assert_monotone(&report, &format!("seed {seed} from data"));
        // The report's numbers are the returned model's.
        let total: f64 = model.score_sequences(&seqs).unwrap().iter().sum();
        assert!((total - report.log_likelihood).abs() <= 1e-12 * total.abs());
        let lp = log_prior(&model, pseudo);
        assert!((report.log_prior - lp).abs() <= 1e-12 * lp.abs().max(1.0));
        assert_eq!(
            *report.objective_history.last().unwrap(),
            report.log_likelihood + report.log_prior
        );
        // And from a random (wrong) model as starting point.
        let start = random_gaussian_model(k, d, 3.0, &mut rng);
        let (_, report) = fitter.fit(start, &seqs, |_| {}).unwrap();
        assert_monotone(&report, &format!("seed {seed} from random model"));
    }
}

#[test]
fn em_is_monotone_for_autoregressive_emission() {
    for seed in 0..8u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(50 + seed);
        let k = 2 + seed as usize % 2;
        let truth = Hmm::new(
            random_stochastic(k, &mut rng),
            random_transition(k, &mut rng),
            ArEmission::new(
                (0..k).map(|_| rng.random_range(-0.9..0.9)).collect(),
                (0..k).map(|_| rng.random_range(-3.0..3.0)).collect(),
                (0..k).map(|_| rng.random_range(0.2..1.0)).collect(),
            ),
        )
        .unwrap();
        let seqs = sample_sequences(&truth, &[200, 120], seed);
        let fitter = BaumWelchParams::new()
            .max_iter(30)
            .tol(0.0)
            .pseudo_count(if seed % 2 == 0 { 0.0 } else { 1.0 })
            .seed(seed)
            .build()
            .unwrap();
        let (_, report) = fitter
            .fit_from_data::<ArEmission, _, _, _>(&(), k, &seqs, |_| {})
            .unwrap();
        assert_monotone(&report, &format!("ar seed {seed}"));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Arbitrary (not model-generated) data and arbitrary seeds.
    #[test]
    fn em_is_monotone_on_arbitrary_data(
        data in prop::collection::vec(prop::collection::vec(-5.0f64..5.0, 2), 20..120),
        split in 1usize..19,
        k in 1usize..4,
        seed in any::<u64>(),
        pseudo in prop::sample::select(vec![0.0, 0.1, 3.0]),
    ) {
        let seqs = vec![data[..split].to_vec(), data[split..].to_vec()];
        let fitter = BaumWelchParams::new().max_iter(15).tol(0.0).pseudo_count(pseudo)
            .seed(seed).build().unwrap();
        let (_, report) = fitter
            .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), k, &seqs, |_| {})
            .unwrap();
        assert_monotone(&report, "proptest");
    }
}

fn bits(model: &Hmm<GaussianEmission>) -> Vec<u64> {
    let mut v: Vec<u64> = model.initial_probs().iter().map(|x| x.to_bits()).collect();
    v.extend(
        model
            .transition_matrix()
            .as_slice()
            .iter()
            .map(|x| x.to_bits()),
    );
    for k in 0..model.n_states() {
        v.extend(model.emission().mean(k).iter().map(|x| x.to_bits()));
        v.extend(model.emission().covariance(k).iter().map(|x| x.to_bits()));
    }
    v
}

#[test]
fn same_seed_same_model_with_one_and_two_threads() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = random_gaussian_model(4, 3, 2.0, &mut rng);
    // Many sequences (parallel E-step) and a long one (parallel emission evaluation).
    let mut lens = vec![60; 12];
    lens.push(9000);
    let seqs = sample_sequences(&truth, &lens, 11);
    let fit = || {
        BaumWelchParams::new()
            .max_iter(25)
            .n_init(2)
            .seed(3)
            .pseudo_count(0.5)
            .build()
            .unwrap()
            .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 4, &seqs, |_| {})
            .unwrap()
    };
    let run = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(fit)
    };
    let (m1, r1) = run(1);
    let (m2, r2) = run(2);
    assert_eq!(bits(&m1), bits(&m2));
    let h = |r: &FitReport| r.history.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(h(&r1), h(&r2));
    assert_eq!(r1, r2);
    // And the same seed again gives the same model; another seed a different start.
    let (m3, _) = run(2);
    assert_eq!(bits(&m1), bits(&m3));
}

#[test]
fn restarts_keep_the_best() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = random_gaussian_model(3, 2, 3.0, &mut rng);
    let seqs = sample_sequences(&truth, &[200, 100], 21);
    let fitter = BaumWelchParams::new()
        .n_init(4)
        .seed(9)
        .max_iter(30)
        .build()
        .unwrap();
    let mut seen = Vec::new();
    let (_, report) = fitter
        .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 3, &seqs, |p| {
            seen.push((p.restart, p.iteration))
        })
        .unwrap();
    assert_eq!(report.restarts.len(), 4);
    let best = report
        .restarts
        .iter()
        .map(|r| r.objective)
        .fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(report.restarts[report.restart].objective, best);
    assert_eq!(*report.objective_history.last().unwrap(), best);
    // The observer saw every evaluation of every restart, each restart's in order (restarts
    // run in parallel, so their reports interleave).
    let total: usize = report.restarts.iter().map(|r| r.iterations + 1).sum();
    assert_eq!(seen.len(), total);
    for (r, summary) in report.restarts.iter().enumerate() {
        let mine: Vec<usize> = seen.iter().filter(|s| s.0 == r).map(|s| s.1).collect();
        assert_eq!(mine, (0..=summary.iterations).collect::<Vec<_>>());
    }
    // the kept restart agrees with itself; the others' agreement is a share
    for (r, summary) in report.restarts.iter().enumerate() {
        if r == report.restart {
            assert_eq!(summary.agreement, 1.0);
        }
        assert!((0.0..=1.0).contains(&summary.agreement));
    }
}

#[test]
fn confirmation_restarts_run_until_the_best_is_reached_twice() {
    // a landscape with several optima: 5 states on data from 3, few iterations per restart
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let truth = random_gaussian_model(3, 2, 2.0, &mut rng);
    let seqs = sample_sequences(&truth, &[150, 80], 41);
    let fit = |n_init: usize, max_init: usize, seed: u64| {
        BaumWelchParams::new()
            .n_init(n_init)
            .max_init(max_init)
            .seed(seed)
            .max_iter(40)
            .build()
            .unwrap()
            .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 5, &seqs, |_| {})
            .unwrap()
    };
    // two objectives within CONFIRM_TOL of the best
    let confirmed = |objectives: &[f64]| {
        let best = objectives.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        objectives
            .iter()
            .filter(|&&o| (best - o) / o.abs() <= hmm::CONFIRM_TOL)
            .count()
            >= 2
    };
    let mut extended = 0;
    for seed in 0..6 {
        let (model, report) = fit(2, 10, seed);
        let n = report.restarts.len();
        let objectives: Vec<f64> = report.restarts.iter().map(|r| r.objective).collect();
        // whole batches of n_init, stopping at the first batch that confirms the best
        assert!(n % 2 == 0 && (2..=10).contains(&n), "{n} restarts");
        assert!(
            confirmed(&objectives) || n == 10,
            "seed {seed}: stopped unconfirmed"
        );
        let best = objectives[report.restart];
        let reached = objectives
            .iter()
            .filter(|&&o| (best - o) / o.abs() <= hmm::CONFIRM_TOL)
            .count();
        assert_eq!(report.best_reached, reached);
        for end in (2..n).step_by(2) {
            assert!(
                !confirmed(&objectives[..end]),
                "seed {seed}: ran a batch after confirmation"
            );
        }
        if n > 2 {
            extended += 1;
        }
        // the same as a plain fit of as many restarts
        let (plain, plain_report) = fit(n, 0, seed);
        assert_eq!(plain_report.restarts.len(), n);
        assert_eq!(plain_report.log_likelihood, report.log_likelihood);
        assert_eq!(format!("{plain:?}"), format!("{model:?}"));
    }
    assert!(
        extended > 0,
        "no seed needed a second batch: the test shows nothing"
    );
    // off by default and at max_init <= n_init
    assert_eq!(fit(3, 0, 1).1.restarts.len(), 3);
    assert_eq!(fit(3, 2, 1).1.restarts.len(), 3);
}

#[test]
fn report_convergence_and_iteration_limit() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let truth = random_gaussian_model(2, 2, 4.0, &mut rng);
    let seqs = sample_sequences(&truth, &[400], 31);
    let (model, report) = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(truth.clone(), &seqs, |_| {})
        .unwrap();
    assert_eq!(report.termination, Termination::Converged);
    assert!(report.iterations < 100);
    assert_eq!(report.history.len(), report.iterations + 1);
    let w = report.history.windows(2).last().unwrap();
    assert!((w[1] - w[0]) / w[0].abs() < 1e-6);
    let p = model.n_free_params();
    assert_eq!(p, 2 * (2 + 3) + 1 + 2);
    assert_eq!(report.n_free_params, p);
    assert_eq!(report.n_observations, 400);
    assert!((report.aic - (2.0 * p as f64 - 2.0 * report.log_likelihood)).abs() < 1e-9);
    assert!((report.bic - (p as f64 * 400f64.ln() - 2.0 * report.log_likelihood)).abs() < 1e-9);
    // A limit of 2 M-steps is not an error and returns the model after them.
    let (model2, report2) = BaumWelchParams::new()
        .max_iter(2)
        .tol(0.0)
        .build()
        .unwrap()
        .fit(truth.clone(), &seqs, |_| {})
        .unwrap();
    assert_eq!(report2.termination, Termination::MaxIterations);
    assert_eq!(report2.iterations, 2);
    assert_eq!(report2.history[..], report.history[..3]);
    let s: f64 = model2.score_sequences(&seqs).unwrap().iter().sum();
    assert_eq!(s, report2.log_likelihood);
    // max_iter = 0 evaluates the start only.
    let (m0, r0) = BaumWelchParams::new()
        .max_iter(0)
        .build()
        .unwrap()
        .fit(truth.clone(), &seqs, |_| {})
        .unwrap();
    assert_eq!(r0.iterations, 0);
    assert_eq!(m0, truth);
}

#[test]
fn dead_state_keeps_its_parameters_and_is_reported() {
    // State 2 sits far from every observation: it gets no responsibility.
    let means = RowMatrix::from_rows(&[vec![0.0], vec![3.0], vec![1e6]]).unwrap();
    let covs: Vec<RowMatrix> = (0..3)
        .map(|_| RowMatrix::from_rows(&[vec![1.0]]).unwrap())
        .collect();
    let em = GaussianEmission::new(&means, &covs).unwrap();
    let start = Hmm::new(
        vec![0.4, 0.4, 0.2],
        RowMatrix::from_rows(&[
            vec![0.8, 0.1, 0.1],
            vec![0.1, 0.8, 0.1],
            vec![0.3, 0.3, 0.4],
        ])
        .unwrap(),
        em,
    )
    .unwrap();
    let truth_em = GaussianEmission::new(
        &RowMatrix::from_rows(&[vec![0.0], vec![3.0]]).unwrap(),
        &covs[..2],
    )
    .unwrap();
    let truth = Hmm::new(
        vec![0.5, 0.5],
        RowMatrix::from_rows(&[vec![0.9, 0.1], vec![0.1, 0.9]]).unwrap(),
        truth_em,
    )
    .unwrap();
    let seqs = sample_sequences(&truth, &[300, 200], 41);
    let (model, report) = BaumWelchParams::new()
        .max_iter(10)
        .build()
        .unwrap()
        .fit(start.clone(), &seqs, |_| {})
        .unwrap();
    assert!(
        report
            .warnings
            .iter()
            .any(|w| matches!(w, FitWarning::DeadState { state: 2, .. }))
    );
    assert!(
        report
            .warnings
            .iter()
            .any(|w| matches!(w, FitWarning::DeadTransitionRow { row: 2, .. }))
    );
    assert_eq!(model.emission().mean(2), start.emission().mean(2));
    assert_eq!(
        model.emission().covariance(2),
        start.emission().covariance(2)
    );
    assert_eq!(
        model.transition_matrix().row(2),
        start.transition_matrix().row(2)
    );
    // The transitions into the dead state go to zero; nothing is NaN.
    assert!(
        model
            .transition_matrix()
            .as_slice()
            .iter()
            .all(|v| v.is_finite())
    );
    assert!(model.transition_matrix()[(0, 2)] < 1e-12);
    assert_monotone(&report, "dead state");
    let post = model.posteriors(&seqs[0], Pairwise::Summed).unwrap();
    assert!(post.gamma.as_slice().iter().all(|v| v.is_finite()));
}

#[test]
fn emission_m_step_error_names_the_state() {
    let mut rng = ChaCha8Rng::seed_from_u64(61);
    let mut em = ArEmission::new(vec![0.5, -0.5], vec![1.0, -1.0], vec![1.0, 1.0]);
    let truth = Hmm::new(vec![0.5, 0.5], random_transition(2, &mut rng), em.clone()).unwrap();
    let seqs = sample_sequences(&truth, &[100], 61);
    em.fail_state = Some(1);
    let start = Hmm::new(vec![0.5, 0.5], random_transition(2, &mut rng), em).unwrap();
    let err = BaumWelchParams::new()
        .build()
        .unwrap()
        .fit(start, &seqs, |_| {})
        .unwrap_err();
    match &err {
        HmmError::Emission {
            stage: EmissionStage::MStep { state: 1 },
            source,
        } => {
            let src = source
                .downcast_ref::<common::ArError>()
                .expect("the stub's error");
            assert_eq!(src.state, 1);
        }
        other => panic!("unexpected error {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        "emission failed during the m-step of state 1"
    );
}

#[test]
fn fit_from_data_recovers_a_well_separated_model() {
    let means = RowMatrix::from_rows(&[vec![0.0, 0.0], vec![5.0, 0.0], vec![0.0, 5.0]]).unwrap();
    let cov = RowMatrix::from_rows(&[vec![0.5, 0.1], vec![0.1, 0.5]]).unwrap();
    let em = GaussianEmission::new(&means, &[cov.clone(), cov.clone(), cov]).unwrap();
    let a = RowMatrix::from_rows(&[
        vec![0.9, 0.05, 0.05],
        vec![0.1, 0.8, 0.1],
        vec![0.05, 0.15, 0.8],
    ])
    .unwrap();
    let truth = Hmm::new(vec![0.3, 0.3, 0.4], a.clone(), em).unwrap();
    let seqs = sample_sequences(&truth, &[1500, 1000, 700], 71);
    let (model, report) = BaumWelchParams::new()
        .n_init(3)
        .seed(1)
        .build()
        .unwrap()
        .fit_from_data::<GaussianEmission, _, _, _>(&GaussianInit::default(), 3, &seqs, |_| {})
        .unwrap();
    assert_eq!(report.termination, Termination::Converged);
    // Match states by nearest mean.
    let perm: Vec<usize> = (0..3)
        .map(|k| {
            (0..3)
                .min_by(|&i, &j| {
                    let d = |s: usize| {
                        let m = model.emission().mean(s);
                        (m[0] - means[(k, 0)]).powi(2) + (m[1] - means[(k, 1)]).powi(2)
                    };
                    d(i).total_cmp(&d(j))
                })
                .unwrap()
        })
        .collect();
    for j in 0..3 {
        for k in 0..3 {
            let est = model.transition_matrix()[(perm[j], perm[k])];
            assert!((est - a[(j, k)]).abs() < 0.05, "A[{j}][{k}] = {est}");
        }
        let m = model.emission().mean(perm[j]);
        assert!((m[0] - means[(j, 0)]).abs() < 0.1 && (m[1] - means[(j, 1)]).abs() < 0.1);
    }
}

/// Three well-separated clusters; the start puts one state on the first cluster with a
/// variance wide enough to cover the second, one on the third, and one far from everything.
fn collapsed_start() -> (Hmm<GaussianEmission>, Vec<Vec<Vec<f64>>>) {
    let one = |v: f64| RowMatrix::from_rows(&[vec![v]]).unwrap();
    let truth = Hmm::new(
        vec![1.0 / 3.0; 3],
        RowMatrix::from_rows(&[
            vec![0.9, 0.05, 0.05],
            vec![0.05, 0.9, 0.05],
            vec![0.05, 0.05, 0.9],
        ])
        .unwrap(),
        GaussianEmission::new(
            &RowMatrix::from_rows(&[vec![0.0], vec![6.0], vec![12.0]]).unwrap(),
            &[one(1.0), one(1.0), one(1.0)],
        )
        .unwrap(),
    )
    .unwrap();
    let seqs = sample_sequences(&truth, &[400, 300], 7);
    let start = Hmm::new(
        vec![0.5, 0.4, 0.1],
        RowMatrix::from_rows(&[
            vec![0.8, 0.1, 0.1],
            vec![0.1, 0.8, 0.1],
            vec![0.3, 0.3, 0.4],
        ])
        .unwrap(),
        GaussianEmission::new(
            &RowMatrix::from_rows(&[vec![0.0], vec![12.0], vec![1e6]]).unwrap(),
            &[one(16.0), one(1.0), one(1.0)],
        )
        .unwrap(),
    )
    .unwrap();
    (start, seqs)
}

#[test]
fn a_collapsed_state_is_repaired_from_the_worst_explained_half_of_the_largest() {
    let (start, seqs) = collapsed_start();
    let fit = |share: f64| {
        BaumWelchParams::new()
            .max_iter(200)
            .repair_share(share)
            .build()
            .unwrap()
            .fit(start.clone(), &seqs, |_| {})
            .unwrap()
    };
    // Without repairs the far state stays dead and the wide one covers two clusters.
    let (_, plain) = fit(0.0);
    assert!(plain.repairs.is_empty());
    assert!(
        plain
            .warnings
            .iter()
            .any(|w| matches!(w, FitWarning::DeadState { state: 2, .. }))
    );
    let (model, report) = fit(0.25);
    assert_eq!(report.repairs.len(), 1, "{:?}", report.repairs);
    let r = &report.repairs[0];
    assert_eq!((r.state, r.donor), (2, 0));
    assert!(r.moved && r.responsibility < 1e-6);
    // at convergence: the fit without repairs ran the same iterations up to there
    assert_eq!(
        report.objective_history[..r.iteration],
        plain.objective_history[..r.iteration]
    );
    assert_eq!(r.objective_before, plain.objective_history[r.iteration - 1]);
    // the donor's steps are those of the two clusters it covers; half of them are taken
    assert!(r.steps > 180 && r.steps < 300, "{}", r.steps);
    // EM is monotone from the repair on, and ends at the truth
    let after = &report.objective_history[r.iteration..];
    assert!(after[0] >= r.objective_after - 1e-9 * r.objective_after.abs());
    assert!(after.windows(2).all(|w| w[1] >= w[0] - 1e-9 * w[0].abs()));
    let mut means: Vec<f64> = (0..3).map(|k| model.emission().mean(k)[0]).collect();
    means.sort_by(f64::total_cmp);
    for (m, want) in means.iter().zip([0.0, 6.0, 12.0]) {
        assert!((m - want).abs() < 0.3, "means {means:?}");
    }
    let used = report.restarts[0]
        .state_weights
        .iter()
        .filter(|&&w| w > 100.0);
    assert_eq!(used.count(), 3, "{:?}", report.restarts[0].state_weights);
    assert!(report.log_likelihood > plain.log_likelihood + 100.0);
}

/// Four clusters; the start covers the first two with one wide state, the last two with
/// another, and puts two states far from everything: both collapse together.
fn two_collapsed_start() -> (Hmm<GaussianEmission>, Vec<Vec<Vec<f64>>>) {
    let one = |v: f64| RowMatrix::from_rows(&[vec![v]]).unwrap();
    let stay = || {
        let rows: Vec<Vec<f64>> = (0..4)
            .map(|j| (0..4).map(|i| if i == j { 0.85 } else { 0.05 }).collect())
            .collect();
        RowMatrix::from_rows(&rows).unwrap()
    };
    let means = |m: [f64; 4]| RowMatrix::from_rows(&m.map(|v| vec![v])).unwrap();
    let truth = Hmm::new(
        vec![0.25; 4],
        stay(),
        GaussianEmission::new(
            &means([0.0, 6.0, 12.0, 18.0]),
            &[one(1.0), one(1.0), one(1.0), one(1.0)],
        )
        .unwrap(),
    )
    .unwrap();
    let seqs = sample_sequences(&truth, &[500, 400], 11);
    let start = Hmm::new(
        vec![0.4, 0.4, 0.1, 0.1],
        stay(),
        GaussianEmission::new(
            &means([3.0, 15.0, 1e6, 2e6]),
            &[one(16.0), one(16.0), one(1.0), one(1.0)],
        )
        .unwrap(),
    )
    .unwrap();
    (start, seqs)
}

#[test]
fn collapsed_states_are_repaired_one_iteration_after_another() {
    let (start, seqs) = two_collapsed_start();
    let fit = |share: f64, max_repairs: usize| {
        BaumWelchParams::new()
            .max_iter(300)
            .repair_share(share)
            .max_repairs(max_repairs)
            .build()
            .unwrap()
            .fit(start.clone(), &seqs, |_| {})
            .unwrap()
    };
    let (_, plain) = fit(0.0, 10);
    let (model, report) = fit(0.25, 10);
    assert_eq!(report.repairs.len(), 2, "{:?}", report.repairs);
    let (r0, r1) = (&report.repairs[0], &report.repairs[1]);
    // the first at convergence (the plain fit's path up to there), the second right after
    // the next M-step, not at a second convergence
    assert_eq!(
        report.objective_history[..r0.iteration],
        plain.objective_history[..r0.iteration]
    );
    assert_eq!(r1.iteration, r0.iteration + 1);
    assert!(r0.moved && r1.moved && r0.state != r1.state);
    assert!(r0.responsibility < 1e-6 && r1.responsibility < 1e-6);
    let mut found: Vec<f64> = (0..4).map(|k| model.emission().mean(k)[0]).collect();
    found.sort_by(f64::total_cmp);
    for (m, want) in found.iter().zip([0.0, 6.0, 12.0, 18.0]) {
        assert!((m - want).abs() < 0.3, "means {found:?}");
    }
    assert!(report.restarts[0].state_weights.iter().all(|&w| w > 100.0));
    // with one repair allowed the chain stops there: one state stays unused
    let (_, one_repair) = fit(0.25, 1);
    assert_eq!(one_repair.repairs.len(), 1, "{:?}", one_repair.repairs);
    assert_eq!(one_repair.repairs[0], *r0);
    let unused = one_repair.restarts[0]
        .state_weights
        .iter()
        .filter(|&&w| w < 1.0);
    assert_eq!(
        unused.count(),
        1,
        "{:?}",
        one_repair.restarts[0].state_weights
    );
}

#[test]
fn repairs_stop_at_the_budget_and_bad_shares_are_refused() {
    let (start, seqs) = collapsed_start();
    let (_, report) = BaumWelchParams::new()
        .max_iter(50)
        .repair_share(0.25)
        .max_repairs(0)
        .build()
        .unwrap()
        .fit(start, &seqs, |_| {})
        .unwrap();
    assert!(report.repairs.is_empty());
    for bad in [-0.1, 1.0, f64::NAN] {
        assert!(matches!(
            BaumWelchParams::new().repair_share(bad).build(),
            Err(HmmError::InvalidSetting {
                setting: hmm::Setting::RepairShare,
                ..
            })
        ));
    }
}

/// Three clusters (0, 6, 12); a start with one wide state over the first two and two states
/// sharing the third: every state is used, so only a split trial can fix it.
fn split_start() -> (Hmm<GaussianEmission>, Vec<Vec<Vec<f64>>>) {
    let one = |v: f64| RowMatrix::from_rows(&[vec![v]]).unwrap();
    let (truth, seqs) = collapsed_start();
    let start = Hmm::new(
        vec![0.4, 0.3, 0.3],
        RowMatrix::from_rows(&[
            vec![0.8, 0.1, 0.1],
            vec![0.1, 0.8, 0.1],
            vec![0.1, 0.1, 0.8],
        ])
        .unwrap(),
        GaussianEmission::new(
            &RowMatrix::from_rows(&[vec![3.0], vec![11.5], vec![12.5]]).unwrap(),
            &[one(16.0), one(1.0), one(1.0)],
        )
        .unwrap(),
    )
    .unwrap();
    drop(truth);
    (start, seqs)
}

#[test]
fn a_split_trial_is_kept_only_when_the_objective_rises() {
    let (start, seqs) = split_start();
    let fit = |trials: usize, start: &Hmm<GaussianEmission>| {
        BaumWelchParams::new()
            .max_iter(500)
            .split_trials(trials)
            .build()
            .unwrap()
            .fit(start.clone(), &seqs, |_| {})
            .unwrap()
    };
    let (plain_model, plain) = fit(0, &start);
    assert_eq!(plain.restarts[0].rejected_splits, 0);
    // the wide state covers two clusters, the other two share the third: all in use
    assert!(plain.restarts[0].state_weights.iter().all(|&w| w > 20.0));
    assert!(plain.restarts[0].state_weights[0] > 400.0);
    let (model, report) = fit(1, &start);
    let splits: Vec<_> = report.repairs.iter().filter(|r| r.split).collect();
    assert_eq!(splits.len(), 1, "{:?}", report.repairs);
    assert_eq!(splits[0].donor, 0, "the wide state gives its worst half");
    // the trial after the accepted one finds nothing better and is undone
    assert_eq!(report.restarts[0].rejected_splits, 1);
    assert_eq!(report.termination, hmm::Termination::Converged);
    let mut means: Vec<f64> = (0..3).map(|k| model.emission().mean(k)[0]).collect();
    means.sort_by(f64::total_cmp);
    for (m, want) in means.iter().zip([0.0, 6.0, 12.0]) {
        assert!((m - want).abs() < 0.3, "means {means:?}");
    }
    assert!(report.log_likelihood > plain.log_likelihood + 100.0);
    // up to the trial, the same path as without; monotone between the trial's re-seeding and
    // the end
    let at = splits[0].iteration;
    assert_eq!(
        report.objective_history[..at],
        plain.objective_history[..at]
    );
    assert!(
        report.objective_history[at..]
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-9 * w[0].abs())
    );
    // from the truth, every trial is undone: the same model and history as without trials
    let (good, _) = fit(0, &model);
    let (again, r2) = fit(2, &model);
    assert_eq!(r2.restarts[0].rejected_splits, 2);
    assert!(r2.repairs.is_empty());
    let (_, r0) = fit(0, &model);
    assert_eq!(r2.history, r0.history);
    for k in 0..3 {
        assert_eq!(again.emission().mean(k), good.emission().mean(k));
    }
    assert_eq!(again.transition_matrix(), good.transition_matrix());
    drop(plain_model);
}
