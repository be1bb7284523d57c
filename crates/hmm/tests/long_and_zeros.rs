//! Long sequences stay finite; zeros in π and A work everywhere and stay zero under EM.

use hmm::{BaumWelchParams, GaussianEmission, Hmm, Pairwise, RowMatrix};

fn three_state(initial: Vec<f64>, a: RowMatrix) -> Hmm<GaussianEmission> {
    let means = RowMatrix::from_rows(&[vec![0.0, 0.0], vec![2.0, 1.0], vec![-1.0, 3.0]]).unwrap();
    let c = RowMatrix::from_rows(&[vec![1.0, 0.3], vec![0.3, 0.8]]).unwrap();
    let em = GaussianEmission::new(&means, &[c.clone(), c.clone(), c]).unwrap();
    Hmm::new(initial, a, em).unwrap()
}

#[test]
fn a_million_steps_give_finite_results() {
    let a = RowMatrix::from_rows(&[
        vec![0.95, 0.03, 0.02],
        vec![0.05, 0.9, 0.05],
        vec![0.02, 0.08, 0.9],
    ])
    .unwrap();
    let model = three_state(vec![0.2, 0.3, 0.5], a);
    let t = 1_000_000;
    let sample = model.sample_seeded(t, 99).unwrap();
    let ll = model.score(&sample.sequence).unwrap();
    assert!(ll.is_finite() && ll < -1e6, "log p = {ll}");
    let post = model
        .posteriors(&sample.sequence, Pairwise::Summed)
        .unwrap();
    assert_eq!(post.log_likelihood, ll);
    for row in post.gamma.iter_rows() {
        let s: f64 = row.iter().sum();
        assert!((s - 1.0).abs() < 1e-9);
    }
    let xs = post.xi_sum.unwrap();
    assert!(xs.as_slice().iter().all(|v| v.is_finite()));
    assert!((xs.as_slice().iter().sum::<f64>() - (t - 1) as f64).abs() < 1e-3);
    let vit = model.viterbi(&sample.sequence).unwrap();
    assert!(vit.log_probability.is_finite() && vit.log_probability <= ll);
    let agree = vit
        .states
        .iter()
        .zip(&sample.states)
        .filter(|(a, b)| a == b)
        .count();
    assert!(agree as f64 > 0.8 * t as f64);
    // Two EM iterations on it remain finite and monotone.
    let (_, report) = BaumWelchParams::new()
        .max_iter(2)
        .tol(0.0)
        .build()
        .unwrap()
        .fit(model, &[sample.sequence], |_| {})
        .unwrap();
    assert!(report.history.iter().all(|v| v.is_finite()));
    assert!(
        report
            .history
            .windows(2)
            .all(|w| w[1] >= w[0] - 1e-9 * w[0].abs())
    );
}

#[test]
fn left_to_right_model_keeps_its_zeros() {
    let a = RowMatrix::from_rows(&[
        vec![0.98, 0.02, 0.0],
        vec![0.0, 0.97, 0.03],
        vec![0.0, 0.0, 1.0],
    ])
    .unwrap();
    let truth = three_state(vec![1.0, 0.0, 0.0], a);
    let seqs: Vec<Vec<Vec<f64>>> = (0..4)
        .map(|i| {
            truth
                .sample_seeded(200 + 30 * i, i as u64)
                .unwrap()
                .sequence
        })
        .collect();
    let post = truth.posteriors(&seqs[0], Pairwise::PerStep).unwrap();
    assert_eq!(post.gamma.row(0), &[1.0, 0.0, 0.0]);
    let xi = post.xi.unwrap();
    for row in xi.iter_rows() {
        for (j, k) in [(0, 2), (1, 0), (2, 0), (2, 1)] {
            assert_eq!(row[j * 3 + k], 0.0);
        }
    }
    let vit = truth.viterbi(&seqs[0]).unwrap();
    assert_eq!(vit.states[0], 0);
    assert!(vit.states.windows(2).all(|w| w[0] <= w[1]));
    // Start EM from a perturbed left-to-right model, with and without pseudo-count.
    let start_a = RowMatrix::from_rows(&[
        vec![0.9, 0.1, 0.0],
        vec![0.0, 0.9, 0.1],
        vec![0.0, 0.0, 1.0],
    ])
    .unwrap();
    for pseudo in [0.0, 1.0] {
        let start = three_state(vec![1.0, 0.0, 0.0], start_a.clone());
        let (model, report) = BaumWelchParams::new()
            .pseudo_count(pseudo)
            .build()
            .unwrap()
            .fit(start, &seqs, |_| {})
            .unwrap();
        assert_eq!(model.initial_probs(), &[1.0, 0.0, 0.0]);
        let m = model.transition_matrix();
        for (j, k) in [(0, 2), (1, 0), (2, 0), (2, 1)] {
            assert_eq!(m[(j, k)], 0.0, "A[{j}][{k}] with pseudo-count {pseudo}");
        }
        assert!(m.as_slice().iter().all(|v| v.is_finite()));
        assert!(report.objective_history.iter().all(|v| v.is_finite()));
        assert!(
            report
                .objective_history
                .windows(2)
                .all(|w| w[1] >= w[0] - 1e-9 * w[0].abs()),
            "pseudo-count {pseudo}"
        );
        assert!((m[(0, 1)] - 0.02).abs() < 0.02);
    }
}
