//! Variable-length segments (`lfm_kernel::semi`): the segment table against direct densities
//! of the leading blocks, the fixed-length model as a special case, monotone EM, and recovery
//! of a variable-duration model from scratch.

#![allow(clippy::print_stderr, clippy::needless_range_loop)]

use crate::common;

use common::thesis::{best_permutation_accuracy, generating_model};
use lfm_kernel::semi::{Durations, FixedStart, SemiFitOptions, SemiLfm, with_emission};
use lfm_kernel::{
    Cholesky, FirstPoint, InitStrategy, LfmEmission, LfmInit, MStepOptions, PriorChoice,
    Trajectory, kyy_grid,
};

/// The thesis' three primitives on `max` sample locations spaced as the thesis' 20 over
/// 0.1…5.1.
fn emission(max: usize, start: bool) -> LfmEmission {
    let truth = generating_model();
    let dt = 5.0 / 19.0;
    let chi: Vec<f64> = (0..max).map(|i| 0.1 + dt * i as f64).collect();
    let mut states = truth.emission().states().to_vec();
    if start {
        for s in &mut states {
            s.start = Some(lfm_kernel::emission::StartDist {
                mean: vec![0.1, -0.2, 0.0, 0.3],
                var: vec![0.05; 4],
            });
        }
    }
    LfmEmission::new(chi, FirstPoint::Condition, states).unwrap()
}

fn model(min: usize, max: usize, start: bool) -> SemiLfm {
    let mut m = with_emission(
        emission(max, start),
        Durations::uniform(3, min, max).unwrap(),
    );
    m.initial = vec![0.2, 0.3, 0.5];
    m.transition = vec![
        vec![0.1, 0.6, 0.3],
        vec![0.3, 0.1, 0.6],
        vec![0.6, 0.3, 0.1],
    ];
    m
}

#[test]
fn every_duration_has_the_density_of_its_leading_block() {
    let m = model(4, 9, true);
    let (t, _) = m.sample(6, 11).unwrap();
    let table = m.segment_table(&t).unwrap();
    let chi = m.emission.sample_locations().to_vec();
    let d = 4;
    for (b, frames, k) in [
        (0, 4, 0),
        (0, 9, 2),
        (5, 6, 1),
        (12, 9, 0),
        (t.n_frames() - 5, 5, 2),
    ] {
        let st = &m.emission.states()[k];
        let kyy = kyy_grid(&st.params, &st.noise, &chi[..frames]).unwrap();
        let chol = Cholesky::new(kyy.as_ref()).unwrap();
        let r: Vec<f64> = (0..frames * d)
            .map(|j| t.frame(b + j / d)[j % d] - t.frame(b)[j % d])
            .collect();
        let mut want = chol.log_density(&r).unwrap()
            + 0.5 * (chol.log_det_leading(d) + d as f64 * (2.0 * std::f64::consts::PI).ln());
        if b == 0 {
            want += st.start.as_ref().unwrap().log_density(t.frame(0));
        }
        let got = table.get(b, frames, k);
        assert!(
            (got - want).abs() < 1e-9 * want.abs().max(1.0),
            "({b}, {frames}, {k}): {got} vs {want}"
        );
    }
    // too long for what is left of the trajectory
    assert_eq!(table.get(t.n_frames() - 3, 4, 0), f64::NEG_INFINITY);
}

/// `t` with values deleted: output 1 of frame 0 (the start), a few segment-start frames,
/// a whole frame, and a scattering of single values.
fn holed(t: &Trajectory) -> Trajectory {
    let d = t.n_outputs();
    let mut v = t.as_slice().to_vec();
    let nan = f64::NAN;
    v[1] = nan;
    for f in [4, 8, 12, 16] {
        v[f * d + (f / 4) % d] = nan;
    }
    for o in 0..d {
        v[10 * d + o] = nan;
    }
    for (i, x) in v.iter_mut().enumerate() {
        if i > d && (i * 7919) % 13 == 0 {
            *x = nan;
        }
    }
    Trajectory::new(d, v).unwrap()
}

/// With missing values every entry of the table is the exact marginal density of what the
/// segment observes: the fixed-length emission's density of that segment (tested against the
/// joint Gaussian in `crate::missing`), on the first sample locations, where the segment is
/// one of a fixed-length cut of the trajectory.
#[test]
fn segments_with_missing_values_have_the_fixed_length_marginal_density() {
    use hmm::Emission;
    let m = model(4, 9, true);
    let (t, _) = m.sample(6, 21).unwrap();
    let t = holed(&t);
    assert!(t.n_missing() > 10);
    let table = m.segment_table(&t).unwrap();
    let chi = m.emission.sample_locations().to_vec();
    let mut checked = 0;
    for frames in 4..=9 {
        let fixed = LfmEmission::new(
            chi[..frames].to_vec(),
            FirstPoint::Condition,
            m.emission.states().to_vec(),
        )
        .unwrap();
        let n_seg = fixed.n_steps(&t);
        let mut out = hmm::RowMatrix::zeros(n_seg, 3);
        fixed.log_likelihoods(&t, &mut out).unwrap();
        for n in 0..n_seg {
            for k in 0..3 {
                let want = out.row(n)[k];
                let got = table.get(n * (frames - 1), frames, k);
                assert!(
                    (got - want).abs() < 1e-9 * want.abs().max(1.0),
                    "segment {n} of {frames} frames, state {k}: {got} vs {want}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "{checked}");
}

/// Missing values: the model's segmentation of a holed recording is (nearly) its segmentation
/// of the complete one, and EM on holed data is monotone.
#[test]
fn missing_values_keep_the_segmentation_and_em_monotone() {
    let truth = model(6, 12, false);
    let (mut same, mut total) = (0, 0);
    for i in 0..4 {
        let (t, _) = truth.sample(12, 950 + i).unwrap();
        let h = holed(&t);
        let (a, b) = (truth.segment(&t).unwrap(), truth.segment(&h).unwrap());
        let (fa, fb) = (
            frame_states(&a.segments, t.n_frames()),
            frame_states(&b.segments, t.n_frames()),
        );
        same += fa.iter().zip(&fb).filter(|(x, y)| x == y).count();
        total += fa.len();
    }
    let agreement = same as f64 / total as f64;
    eprintln!(
        "holed against complete: {:.1} % of frames in the same state",
        100.0 * agreement
    );
    assert!(agreement >= 0.9, "{agreement}");
    let train: Vec<Trajectory> = (0..4)
        .map(|i| holed(&truth.sample(12, 300 + i).unwrap().0))
        .collect();
    let mut options = fit_options(&truth, 1, 12, 2);
    options.init.learn_start = true;
    let (_, report) = SemiLfm::fit(&train, &options, &mut |_| false).unwrap();
    assert!(report.iterations >= 5, "{}", report.iterations);
    assert_monotone(&report.objective);
}

#[test]
fn one_duration_is_the_fixed_length_model() {
    let truth = generating_model();
    let mut m = with_emission(
        truth.emission().clone(),
        Durations::uniform(3, 20, 20).unwrap(),
    );
    m.initial = truth.hmm().initial_probs().to_vec();
    m.transition = truth.hmm().transition_matrix().to_rows();
    let (t, states) = truth.sample(7, 5).unwrap();
    let (semi, end) = m.score(&t).unwrap();
    assert_eq!(end, t.n_frames() - 1);
    let fixed = truth.score(&t).unwrap();
    assert!(
        (semi - fixed).abs() < 1e-9 * fixed.abs(),
        "{semi} vs {fixed}"
    );
    let path = m.segment(&t).unwrap();
    let got: Vec<usize> = path.segments.iter().map(|s| s.state).collect();
    assert_eq!(got, truth.segment(&t).unwrap().states);
    assert_eq!(got.len(), states.len());
}

/// The settings of the fits below: `n_states` and durations of `truth`, one force, default
/// priors and repairs, no pseudo-count on `π` and `A`.
fn fit_options(truth: &SemiLfm, n_init: usize, max_iter: usize, seed: u64) -> SemiFitOptions {
    SemiFitOptions {
        n_states: truth.initial.len(),
        min: truth.durations.min,
        max: truth.durations.max,
        init: LfmInit {
            n_forces: 1,
            sample_locations: truth.emission.sample_locations().to_vec(),
            first_point: FirstPoint::Condition,
            strategy: InitStrategy::Cluster,
            m_step: MStepOptions::default(),
            constraints: Default::default(),
            priors: PriorChoice::Default,
            learn_start: false,
            sensitivity_units: None,
        },
        n_init,
        max_iter,
        tol: 1e-6,
        seed,
        duration_pseudo_count: 0.1,
        pseudo_count: 0.0,
        fixed_start: Some(FixedStart {
            tol: lfm_kernel::semi::FIXED_START_TOL,
            repair_share: lfm_kernel::defaults::REPAIR_SHARE,
            max_repairs: lfm_kernel::defaults::MAX_REPAIRS,
            split_trials: lfm_kernel::defaults::SPLIT_TRIALS,
        }),
        accelerate: true,
        screen_iter: lfm_kernel::defaults::SCREEN_ITER,
        screen_keep: lfm_kernel::semi::SCREEN_KEEP,
        class_ratio: lfm_kernel::semi::CLASS_RATIO,
    }
}

/// EM's objective never decreases (to roundoff).
fn assert_monotone(objective: &[f64]) {
    assert!(
        objective
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-8 * w[0].abs()),
        "EM decreased: {objective:?}"
    );
}

/// Frame labels of a segmentation (a shared frame takes the later segment's state).
fn frame_states(segments: &[hmm::semi::Segment], n: usize) -> Vec<usize> {
    let mut out = vec![0; n];
    for s in segments {
        for f in s.start..(s.start + s.frames).min(n) {
            out[f] = s.state;
        }
    }
    out
}

#[test]
fn em_recovers_a_variable_duration_model_from_scratch() {
    let (min, max) = (10, 40);
    let mut truth = model(min, max, false);
    // peaked durations: state 0 short, 1 medium, 2 long
    let centres = [14.0, 25.0, 35.0];
    truth.durations.pmf = centres
        .iter()
        .map(|&c| {
            let w: Vec<f64> = (min..=max)
                .map(|d| (-0.5 * ((d as f64 - c) / 2.5).powi(2)).exp())
                .collect();
            let s: f64 = w.iter().sum();
            w.iter().map(|x| x / s).collect()
        })
        .collect();
    let data: Vec<(Trajectory, Vec<hmm::semi::Segment>)> =
        (0..8).map(|i| truth.sample(14, 100 + i).unwrap()).collect();
    let train: Vec<Trajectory> = data.iter().map(|x| x.0.clone()).collect();
    let options = fit_options(&truth, 2, 60, 3);
    let truth_ll: f64 = train.iter().map(|t| truth.score(t).unwrap().0).sum();
    let t0 = std::time::Instant::now();
    let (fitted, report) = SemiLfm::fit(&train, &options, &mut |_| false).unwrap();
    eprintln!(
        "fit: {} iterations ({} extrapolations), converged {}, {:.1} s, log-likelihood {:.1} (the true model: {truth_ll:.1})",
        report.iterations,
        report.extrapolations,
        report.converged,
        t0.elapsed().as_secs_f64(),
        report.history.last().unwrap()
    );
    assert_monotone(&report.objective);
    // held-out sequences
    let test: Vec<(Trajectory, Vec<hmm::semi::Segment>)> =
        (0..4).map(|i| truth.sample(14, 900 + i).unwrap()).collect();
    let mut decoded = Vec::new();
    let mut want = Vec::new();
    let mut boundary_errors = Vec::new();
    for (t, segs) in &test {
        let path = fitted.segment(t).unwrap();
        let n = t.n_frames();
        decoded.push(frame_states(&path.segments, n));
        want.push(frame_states(segs, n));
        for s in &segs[1..] {
            let e = path
                .segments
                .iter()
                .map(|p| (p.start as i64 - s.start as i64).abs())
                .min()
                .unwrap();
            boundary_errors.push(e);
        }
    }
    let (acc, perm) = best_permutation_accuracy(&decoded, &want, 3);
    boundary_errors.sort_unstable();
    let median = boundary_errors[boundary_errors.len() / 2];
    let means = fitted.durations.means();
    eprintln!(
        "frames right {:.1} %, median boundary error {median}, mean durations {:?} (truth {:?} after relabelling {:?})",
        100.0 * acc,
        means,
        centres,
        perm
    );
    // Each restart starts from a fixed-length fit on 10-frame segments (`FixedStart`), in the
    // longest grid's sensitivity units, to its own tolerance (`FIXED_START_TOL`). Seeds 0-7
    // of this set (2026-12-24, the defaults): 98.0-99.1 % of frames, median boundary error 0,
    // log-likelihood 17873.6 at all eight seeds, the durations 15.0, 25.6 and 33.0 for 14, 25
    // and 35, 4.6-9.9 s (4.4-7.8 s with 1e-4); with the start to the fit's 1e-6, the same in 7.5-14.4 s; preconditioned in the fixed-length start too but undamped, 3
    // seeds failed (86.4 % and 92.9 % of frames, the long state's mean 24.1). Plain, with the
    // length classes: 97.2-99.1 % of frames, median boundary error 0, the short and medium
    // durations within 1 of the truth at all eight seeds (15.0 and 25.5-25.6 for 14 and 25;
    // the long ones 33.0-33.1 for 35), 4.0-10.4 s (4.5-14.5 s on the day of the first). With one class: the same frames right but
    // seed 5's medium 22.4 (with the M-step's L-BFGS-B stopping rules and chained repairs,
    // 2026-12-23); before, 97.1-99.1 %
    // (six seeds within 1); before the sensitivities' units (2026-12-22) 97.8-98.0 %. With the fixed start in its own (10-frame) units, 4 of 8 seeds
    // fell below 95 %. From the clusters
    // of 10-frame segments alone (`fixed_start: None`), seeds 0-3 gave 82.7-94.6 %.
    assert!(acc >= 0.95, "{acc}");
    assert!(median <= 1, "{median}");
    let fitted_means: Vec<f64> = perm.iter().map(|&k| means[k]).collect();
    for (got, want) in fitted_means.iter().zip(&centres).take(2) {
        assert!(
            (got - want).abs() < 3.0,
            "mean durations {fitted_means:?}, truth {centres:?}"
        );
    }
    assert!(
        fitted_means[2] > fitted_means[1],
        "mean durations {fitted_means:?}, truth {centres:?}"
    );
}

/// Accelerated EM (SQUAREM) keeps the objective monotone and takes extrapolated steps; off,
/// the fit is plain EM. Here (deterministic data and seed) it also ends higher after the same
/// number of EM iterations.
#[test]
fn accelerated_em_is_monotone_and_gets_further() {
    let truth = model(4, 9, false);
    let train: Vec<Trajectory> = (0..3)
        .map(|i| truth.sample(10, 500 + i).unwrap().0)
        .collect();
    let mut options = SemiFitOptions {
        tol: 0.0,
        ..fit_options(&truth, 1, 30, 4)
    };
    let (_, fast) = SemiLfm::fit(&train, &options, &mut |_| false).unwrap();
    options.accelerate = false;
    let (_, plain) = SemiLfm::fit(&train, &options, &mut |_| false).unwrap();
    let (a, b) = (
        *fast.objective.last().unwrap(),
        *plain.objective.last().unwrap(),
    );
    eprintln!(
        "accelerated: {a:.4} ({} extrapolations), plain: {b:.4}, after {} iterations",
        fast.extrapolations, plain.iterations
    );
    assert_monotone(&fast.objective);
    assert_monotone(&plain.objective);
    assert_eq!((fast.iterations, plain.iterations), (30, 30));
    assert_eq!(plain.extrapolations, 0);
    assert!(fast.extrapolations > 0);
    assert!(a > b, "{a} against {b}");
}

/// `HmmLfm::fit` settings of the small variable-length fits below: one restart, the grid of
/// `model(_, max, _)` (`times` spans its `max` frames), a fixed input scale, seed 4.
fn small_fit(max: usize, max_iter: usize, tol: f64) -> lfm_kernel::FitOptions {
    lfm_kernel::FitOptions::new()
        .times((0.1, 0.1 + 5.0 / 19.0 * (max - 1) as f64))
        .n_init(1)
        .max_iter(max_iter)
        .tol(tol)
        .scale(lfm_kernel::Scale::Value(2.0))
        .seed(4)
}

/// Preconditioning (`MStepOptions::precondition`) in the fit users call: with its default,
/// `VariableLength`, a variable-length fit's fixed-length start is the plain one (`Never`) to
/// the bit and its EM over segmentations is not; `Always` preconditions the start as well; a
/// fixed-length fit with the default is the plain one, to the bit. Every fit climbs
/// monotonically, and the fitted model keeps the setting it was asked for.
#[test]
fn variable_length_fits_precondition_em_over_segmentations_by_default() {
    use lfm_kernel::{FitStage, HmmLfm, Precondition};
    let (min, max) = (4, 9);
    let truth = model(min, max, false);
    let train: Vec<Trajectory> = (0..3)
        .map(|i| truth.sample(10, 500 + i).unwrap().0)
        .collect();
    let base = |precondition: Precondition| {
        small_fit(max, 8, 0.0).m_step(MStepOptions {
            precondition,
            ..MStepOptions::default()
        })
    };
    // the objectives reported in the fixed-length start and over segmentations
    let fit = |precondition: Precondition| {
        let opts = base(precondition).segment_lengths(min, max);
        let (mut start, mut em) = (Vec::new(), Vec::new());
        let (model, report) = HmmLfm::fit(&train, &opts, |p| match p.stage {
            FitStage::FixedStart => start.push(p.objective),
            _ => em.push(p.objective),
        })
        .unwrap();
        assert_eq!(model.emission().m_step().precondition, precondition);
        assert_monotone(&report.objective_history);
        assert!(start.len() > 2 && em.len() > 2, "{start:?} {em:?}");
        (start, em)
    };
    assert_eq!(
        MStepOptions::default().precondition,
        Precondition::VariableLength
    );
    let (default_start, default_em) = fit(Precondition::VariableLength);
    let (never_start, never_em) = fit(Precondition::Never);
    let (always_start, _) = fit(Precondition::Always);
    assert_eq!(default_start, never_start);
    assert_ne!(always_start, never_start);
    assert_eq!(default_em[0], never_em[0]);
    let (a, b) = (default_em.last().unwrap(), never_em.last().unwrap());
    assert_ne!(a, b);
    eprintln!("objective at the end, preconditioned {a:.3}, plain {b:.3}");
    // fixed-length: the default is plain
    let fixed = |precondition: Precondition| {
        let opts = base(precondition).segment_len(max);
        HmmLfm::fit(&train, &opts, |_| {})
            .unwrap()
            .1
            .objective_history
    };
    let plain = fixed(Precondition::Never);
    assert_eq!(fixed(Precondition::VariableLength), plain);
    assert_ne!(fixed(Precondition::Always), plain);
}

/// Length classes: EM with every length its own class (nothing padded), with two classes and
/// with one (every segment padded to the longest) climbs monotonically (a wrong M-step
/// objective, e.g. a block's weight counted twice, breaks this).
#[test]
fn length_classes_keep_em_monotone() {
    let truth = model(4, 9, false);
    let train: Vec<Trajectory> = (0..3)
        .map(|i| truth.sample(10, 500 + i).unwrap().0)
        .collect();
    let mut ends = Vec::new();
    for ratio in [1.0, 2.0, f64::INFINITY] {
        let options = SemiFitOptions {
            tol: 0.0,
            accelerate: false,
            class_ratio: ratio,
            ..fit_options(&truth, 1, 12, 4)
        };
        let (_, rep) = SemiLfm::fit(&train, &options, &mut |_| false).unwrap();
        assert_monotone(&rep.objective);
        assert_eq!(rep.iterations, 12);
        assert!(rep.objective[12] > rep.objective[0]);
        ends.push(rep.objective[12]);
    }
    eprintln!("objective after 12 iterations, ratio 1, 2, infinite: {ends:?}");
}

/// Screening: every restart runs its start and one evaluation over segmentations; the
/// `screen_keep` best there run `screen_iter` EM iterations; the best of those then goes on,
/// the others are reported as screened; the one that goes on ends exactly where it ends when
/// every restart runs to the end (resuming repeats nothing), and `screen_iter >= max_iter` is
/// the fit of every restart.
#[test]
fn screening_continues_the_best_restart_exactly() {
    use std::collections::BTreeMap;
    let truth = model(4, 9, false);
    let train: Vec<Trajectory> = (0..3)
        .map(|i| truth.sample(10, 600 + i).unwrap().0)
        .collect();
    let options = SemiFitOptions {
        tol: 0.0,
        screen_iter: 3,
        screen_keep: 2,
        ..fit_options(&truth, 4, 10, 2)
    };
    // each restart's objective at its first evaluation and after its screening iterations,
    // as the observer saw them
    let mut at_first: BTreeMap<usize, f64> = BTreeMap::new();
    let mut at_screen: BTreeMap<usize, f64> = BTreeMap::new();
    let (_, screened) = SemiLfm::fit(&train, &options, &mut |p| {
        if p.stage == lfm_kernel::semi::SemiStage::Em {
            match p.iteration {
                0 => at_first.insert(p.restart, p.objective),
                3 => at_screen.insert(p.restart, p.objective),
                _ => None,
            };
        }
        false
    })
    .unwrap();
    let full_options = SemiFitOptions {
        screen_iter: 10,
        ..options.clone()
    };
    let (_, full) = SemiLfm::fit(&train, &full_options, &mut |_| false).unwrap();
    assert_eq!(at_first.len(), 4);
    // the two best first evaluations went on to the screening iterations
    let mut by_first: Vec<usize> = at_first.keys().copied().collect();
    by_first.sort_by(|a, b| at_first[b].total_cmp(&at_first[a]));
    let mut went_on: Vec<usize> = at_screen.keys().copied().collect();
    let mut best_two = by_first[..2].to_vec();
    best_two.sort_unstable();
    went_on.sort_unstable();
    assert_eq!(went_on, best_two, "{at_first:?}");
    let kept = screened.restart;
    let best_at_screen = at_screen
        .iter()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(r, _)| *r)
        .unwrap();
    assert_eq!(kept, best_at_screen, "{at_screen:?}");
    for (i, r) in screened.restarts.iter().enumerate() {
        if i == kept {
            assert!(!r.screened);
            assert_eq!(r.iterations, 10);
        } else if at_screen.contains_key(&i) {
            assert!(r.screened, "restart {i}");
            assert_eq!(r.iterations, 3);
            assert_eq!(r.objective, at_screen[&i]);
        } else {
            assert!(r.screened, "restart {i}");
            assert_eq!(r.iterations, 0);
            assert_eq!(r.objective, at_first[&i]);
        }
        assert!(r.objective <= screened.restarts[kept].objective);
    }
    assert_monotone(&screened.objective);
    assert_eq!(screened.objective.len(), 11);
    // resumed exactly: the same restart run without a pause ends on the same bits
    assert_eq!(
        full.restarts[kept].objective,
        screened.restarts[kept].objective
    );
    assert_eq!(
        full.restarts[kept].extrapolations,
        screened.restarts[kept].extrapolations
    );
    assert!(
        full.restarts
            .iter()
            .all(|r| !r.screened && r.iterations == 10)
    );
    // and so is a fit that keeps one restart after the first evaluations: the best of them
    let one = SemiFitOptions {
        screen_keep: 1,
        ..options.clone()
    };
    let (_, single) = SemiLfm::fit(&train, &one, &mut |_| false).unwrap();
    assert_eq!(single.restart, by_first[0]);
    assert_eq!(
        single.restarts[by_first[0]].objective,
        full.restarts[by_first[0]].objective
    );
    assert!(
        single
            .restarts
            .iter()
            .enumerate()
            .all(|(i, r)| i == by_first[0] || (r.screened && r.iterations == 0))
    );
    // a stop during the screening ends the fit: the restarts it paused and the one that
    // stopped are reported as stopped, none as screened
    let second = if kept == went_on[0] {
        went_on[1]
    } else {
        went_on[0]
    };
    let (_, cut) = SemiLfm::fit(&train, &options, &mut |p| {
        p.stage == lfm_kernel::semi::SemiStage::Em && p.restart == second && p.iteration == 2
    })
    .unwrap();
    assert!(cut.stopped);
    assert_eq!(cut.restarts.len(), 4);
    assert!(cut.restarts.iter().all(|r| r.stopped && !r.screened));
    assert_eq!(cut.restarts[second].iterations, 2);
    assert!(cut.restarts.iter().all(|r| r.iterations <= 3));
    // and a stop after the screening leaves the others screened
    let (_, late) = SemiLfm::fit(&train, &options, &mut |p| {
        p.stage == lfm_kernel::semi::SemiStage::Em && p.iteration == 6
    })
    .unwrap();
    assert!(late.stopped);
    assert_eq!(late.restart, kept);
    for (i, r) in late.restarts.iter().enumerate() {
        assert_eq!(
            (r.stopped, r.screened),
            (i == kept, i != kept),
            "restart {i}"
        );
    }
}

/// Each restart begins with its fixed-length start (reported as such, in the fixed-length
/// model's values), then EM over segmentations; EM is monotone from either start; a stop in
/// the start ends the fit with the one evaluation of the model it reached.
#[test]
fn restarts_begin_with_a_fixed_length_fit_or_clusters() {
    use lfm_kernel::semi::{SemiProgress, SemiStage};
    let truth = model(4, 9, false);
    let train: Vec<Trajectory> = (0..3).map(|i| truth.sample(8, 70 + i).unwrap().0).collect();
    let mut options = SemiFitOptions {
        max_iter: 6,
        tol: 1e-9,
        ..fit_options(&truth, 2, 6, 1)
    };
    options.init.learn_start = true;
    for fixed in [true, false] {
        if !fixed {
            options.fixed_start = None;
        }
        let mut seen: Vec<SemiProgress> = Vec::new();
        let (_, report) = SemiLfm::fit(&train, &options, &mut |p| {
            seen.push(*p);
            false
        })
        .unwrap();
        for r in 0..2 {
            let stages: Vec<SemiStage> = seen
                .iter()
                .filter(|p| p.restart == r)
                .map(|p| p.stage)
                .collect();
            let n_start = stages
                .iter()
                .filter(|&&s| s == SemiStage::FixedStart)
                .count();
            let first_em = stages.iter().position(|&s| s == SemiStage::Em).unwrap();
            // the start's reports, all before EM's (iterations 0..=6 of the start's EM)
            assert_eq!(first_em, n_start, "{stages:?}");
            if fixed {
                assert!((2..=7).contains(&n_start), "{stages:?}");
            } else {
                assert_eq!(n_start, 0);
            }
        }
        assert_monotone(&report.objective);
    }
    // stopped during the first restart's start (the restarts run in parallel, so the other
    // may be further): its one evaluation, nothing reported after the stop
    options.fixed_start = fit_options(&truth, 2, 6, 1).fixed_start;
    let (mut calls, mut asked) = (0, false);
    let (_, report) = SemiLfm::fit(&train, &options, &mut |p| {
        assert!(!asked, "reported after the stop: {p:?}");
        if p.restart == 0 {
            assert_eq!(p.stage, SemiStage::FixedStart);
            calls += 1;
        }
        asked = p.restart == 0 && p.iteration == 2;
        asked
    })
    .unwrap();
    assert!(report.stopped);
    assert_eq!(calls, 3);
    assert_eq!(report.history.len(), 1);
    assert!((1..=2).contains(&report.restarts.len()));
    assert!(report.restarts.iter().all(|r| r.stopped));
    assert_eq!(report.restarts[0].iterations, 0);
}

/// The fixed-length start converges at its own tolerance (`FixedStart::tol`): without repairs
/// or split trials, its objectives are a tighter start's up to the first iteration that gains
/// less than the tolerance (relative), where it stops and EM over segmentations begins. In
/// `HmmLfm::fit` the start's tolerance is `FIXED_START_TOL` or the fit's, whichever is looser.
#[test]
fn the_fixed_length_start_converges_at_its_own_tolerance() {
    use lfm_kernel::semi::{FIXED_START_TOL, SemiStage};
    use lfm_kernel::{FitStage, HmmLfm};
    let (min, max) = (4, 9);
    let truth = model(min, max, false);
    let train: Vec<Trajectory> = (0..3)
        .map(|i| truth.sample(10, 600 + i).unwrap().0)
        .collect();
    let start = |tol: f64| {
        let mut options = fit_options(&truth, 1, 60, 2);
        options.fixed_start = Some(FixedStart {
            tol,
            repair_share: 0.0,
            max_repairs: 0,
            split_trials: 0,
        });
        let (mut start, mut em) = (Vec::new(), 0);
        SemiLfm::fit(&train, &options, &mut |p| {
            match p.stage {
                SemiStage::FixedStart => start.push(p.objective),
                SemiStage::Em => em += 1,
            }
            false
        })
        .unwrap();
        assert!(em > 0);
        start
    };
    let tight = start(1e-12);
    let rel = |w: &[f64]| (w[1] - w[0]) / w[0].abs();
    for tol in [1e-3, 1e-4] {
        let loose = start(tol);
        let stop = 1 + tight
            .windows(2)
            .position(|w| rel(w) < tol)
            .expect("the tight start passes below the tolerance");
        assert!(stop >= 2 && stop + 1 < tight.len(), "{tight:?}");
        assert_eq!(loose, tight[..=stop], "tolerance {tol}");
    }
    // through HmmLfm::fit: the start's reports are the same for every fit tolerance at or
    // below FIXED_START_TOL and differ for a looser one
    let fit_start = |tol: f64| {
        let opts = small_fit(max, 30, tol)
            .repair_share(0.0)
            .split_trials(0)
            .segment_lengths(min, max);
        let mut start = Vec::new();
        HmmLfm::fit(&train, &opts, |p| {
            if p.stage == FitStage::FixedStart {
                start.push(p.objective);
            }
        })
        .unwrap();
        start
    };
    let default = fit_start(lfm_kernel::defaults::TOL);
    // converged before its 30 iterations (so a start at the fit's own tolerance would differ)
    assert!(default.len() < 31, "{default:?}");
    assert_eq!(fit_start(0.0), default);
    assert_eq!(fit_start(FIXED_START_TOL), default);
    let looser = fit_start(10.0 * FIXED_START_TOL);
    assert!(looser.len() < default.len(), "{looser:?} {default:?}");
    assert_eq!(looser, default[..looser.len()]);
}

/// The model type users call: `FitOptions::segment_lengths` fits variable-length segments;
/// the model segments with start and end frames, scores in the data's units, saves and loads
/// with its durations; `segment_lengths(S, S)` is the fixed-length fit, to the bit.
#[test]
fn hmm_lfm_fits_segments_scores_and_saves_variable_lengths() {
    use lfm_kernel::{FitOptions, HmmLfm, Scale};
    let (min, max) = (6, 14);
    let truth = model(min, max, false);
    let train: Vec<Trajectory> = (0..4)
        .map(|i| truth.sample(10, 40 + i).unwrap().0)
        .collect();
    let opts = FitOptions::new()
        .segment_lengths(min, max)
        .times((0.1, 0.1 + 5.0 / 19.0 * (max - 1) as f64))
        .n_init(1)
        .max_iter(15)
        .scale(Scale::Value(2.0))
        .seed(4);
    let (m, report) = HmmLfm::fit(&train, &opts, |_| {}).unwrap();
    let d = m.durations().expect("variable-length model");
    assert_eq!((d.min, d.max), (min, max));
    assert_eq!(m.emission().segment_len(), max);
    assert!(
        report
            .objective_history
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-8 * w[0].abs())
    );
    // the reported log-likelihood is the sum of the scores, in the data's units
    let total: f64 = train.iter().map(|t| m.score(t).unwrap()).sum();
    assert!((total - report.log_likelihood).abs() < 1e-8 * total.abs());
    let t = &train[0];
    let seg = m.segment(t).unwrap();
    assert_eq!(seg.start_frames[0], 0);
    assert_eq!(*seg.end_frames.last().unwrap(), t.n_frames() - 1);
    for i in 0..seg.states.len() {
        let frames = seg.end_frames[i] + 1 - seg.start_frames[i];
        assert!((min..=max).contains(&frames));
        if i > 0 {
            assert_eq!(seg.start_frames[i], seg.end_frames[i - 1]);
        }
    }
    let details = m.score_details(t).unwrap();
    // every frame after the first, and the first under the learned start (on by default)
    assert_eq!(details.n_values, t.n_frames() * 4);
    let json = lfm_kernel::io::model_json(&m);
    assert!(json.contains("\"family\": \"categorical\""));
    let again = lfm_kernel::io::parse_model("m.json", json.as_bytes()).unwrap();
    assert_eq!(again.score(t).unwrap(), m.score(t).unwrap());
    assert_eq!(again.segment(t).unwrap(), seg);
    assert!(m.posteriors(t).is_err());
    let (sampled, segs) = m.sample_segments(5, 1).unwrap();
    assert_eq!(
        sampled.n_frames(),
        segs.last().map(|x| x.start + x.frames).unwrap()
    );

    // a segmentation that cannot end on the last frame: the history ends at the reported
    // log-likelihood (the values it covers counted the same way)
    let short: Vec<Trajectory> = train
        .iter()
        .map(|t| Trajectory::new(4, t.as_slice()[..(t.n_frames() - 3) * 4].to_vec()).unwrap())
        .collect();
    let (_, rep) = HmmLfm::fit(&short, &opts.clone().max_iter(2), |_| {}).unwrap();
    let last = *rep.history.last().unwrap();
    assert!(
        (last - rep.log_likelihood).abs() < 1e-8 * last.abs(),
        "{last} vs {}",
        rep.log_likelihood
    );
    // no trajectory holds a longest segment: a clear error, not "constant data"
    let tiny: Vec<Trajectory> = train
        .iter()
        .map(|t| Trajectory::new(4, t.as_slice()[..10 * 4].to_vec()).unwrap())
        .collect();
    let e = HmmLfm::fit(&tiny, &opts, |_| {}).unwrap_err().to_string();
    assert!(
        e.contains("no trajectory holds a segment of 14 frames (the longest has 10)"),
        "{e}"
    );
    // models with different segment lengths are not compared
    let fixed_opts = FitOptions::new().segment_len(14).n_init(1).max_iter(1);
    let fixed_model = HmmLfm::fit(&train, &fixed_opts, |_| {}).unwrap().0;
    assert!(lfm_kernel::classify::difference(&m, &fixed_model).is_some());
    // segment_len undoes segment_lengths
    assert_eq!(opts.clone().segment_len(8).get_max_segment_len(), None);

    // one length: the fixed-length fit exactly
    let fixed = FitOptions::new()
        .segment_len(8)
        .n_init(1)
        .max_iter(3)
        .seed(2);
    let same = fixed.clone().segment_lengths(8, 8);
    let (a, _) = HmmLfm::fit(&train, &fixed, |_| {}).unwrap();
    let (b, _) = HmmLfm::fit(&train, &same, |_| {}).unwrap();
    assert!(b.durations().is_none());
    assert_eq!(
        lfm_kernel::io::model_json(&a),
        lfm_kernel::io::model_json(&b)
    );
}

/// `LfmInit::sensitivity_units` (what a variable-length fit hands its fixed-length start): given
/// units are the emission's, computed ones follow the data's units, and units that do not fit
/// the data are an error naming the field.
#[test]
fn sensitivity_units_are_given_or_follow_the_data() {
    use hmm::LearnEmission;
    use rand::SeedableRng;
    let truth = generating_model();
    let (ys, _) = common::thesis::sample_set(&truth, 2, 6, 5);
    let scaled: Vec<Trajectory> = ys.iter().map(|y| y.scaled(8.0)).collect();
    let init = |units: Option<Vec<f64>>| LfmInit {
        n_forces: 1,
        sample_locations: truth.emission().sample_locations().to_vec(),
        first_point: FirstPoint::Condition,
        strategy: InitStrategy::Random,
        m_step: MStepOptions::default(),
        constraints: Default::default(),
        priors: PriorChoice::Default,
        learn_start: false,
        sensitivity_units: units,
    };
    let build = |data: &[Trajectory], units: Option<Vec<f64>>| {
        let refs: Vec<&Trajectory> = data.iter().collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        LfmEmission::initialize(&init(units), &refs, 3, &mut rng)
    };
    let own = build(&ys, None).unwrap();
    let eight = build(&scaled, None).unwrap();
    for (a, b) in own
        .sensitivity_units()
        .iter()
        .zip(eight.sensitivity_units())
    {
        assert!(*a > 0.0 && (b - 8.0 * a).abs() <= 1e-12 * b, "{a} vs {b}");
    }
    let given = vec![0.5, 1.0, 2.0, 4.0];
    let em = build(&ys, Some(given.clone())).unwrap();
    assert_eq!(em.sensitivity_units(), given.as_slice());
    for bad in [
        vec![1.0; 3],
        vec![1.0, 1.0, 0.0, 1.0],
        vec![1.0, f64::NAN, 1.0, 1.0],
    ] {
        let e = build(&ys, Some(bad)).unwrap_err().to_string();
        assert!(e.contains("sensitivity_units"), "{e}");
    }
}
