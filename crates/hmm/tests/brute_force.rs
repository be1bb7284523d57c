//! Forward–backward and Viterbi against brute-force enumeration of all 3⁶ paths.

use crate::common;

use common::{
    ArEmission, brute_force, log_joint_from_matrices, random_stochastic, random_transition,
};
use hmm::{Hmm, Pairwise, Posteriors, RowMatrix, forward_backward, log_likelihood, viterbi};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: usize = 3;
const T: usize = 6;
const TOL: f64 = 1e-12;

fn compare(post: &Posteriors, brute: &common::Brute) {
    let rel = (post.log_likelihood - brute.log_p).abs() / brute.log_p.abs().max(1.0);
    assert!(
        rel < TOL,
        "log p {} vs {}",
        post.log_likelihood,
        brute.log_p
    );
    for n in 0..T {
        for k in 0..K {
            let d = (post.gamma[(n, k)] - brute.gamma[n][k]).abs();
            assert!(
                d < TOL,
                "gamma[{n}][{k}] {} vs {}",
                post.gamma[(n, k)],
                brute.gamma[n][k]
            );
        }
    }
    let xi = post.xi.as_ref().expect("per-step xi");
    let xs = post.xi_sum.as_ref().expect("summed xi");
    assert_eq!((xi.rows(), xi.cols()), (T - 1, K * K));
    for j in 0..K {
        for k in 0..K {
            let mut sum = 0.0;
            for n in 0..T - 1 {
                let d = (xi[(n, j * K + k)] - brute.xi[n][j][k]).abs();
                assert!(d < TOL, "xi[{n}][{j}][{k}]");
                sum += brute.xi[n][j][k];
            }
            assert!((xs[(j, k)] - sum).abs() < TOL, "xi_sum[{j}][{k}]");
        }
    }
}

/// Random log matrices, with and without zeros in π, A and the emission matrix.
#[test]
fn log_matrices_against_enumeration() {
    for seed in 0..40u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pi = random_stochastic(K, &mut rng);
        let mut a = random_transition(K, &mut rng);
        let mut log_b = RowMatrix::zeros(T, K);
        for v in log_b.as_mut_slice() {
            *v = rng.random_range(-30.0..5.0);
        }
        if seed % 2 == 1 {
            // Zeros: one initial state, one transition per row, a few emission entries.
            pi[seed as usize % K] = 0.0;
            let s: f64 = pi.iter().sum();
            pi.iter_mut().for_each(|p| *p /= s);
            for j in 0..K {
                let z = (j + seed as usize) % K;
                a[(j, z)] = 0.0;
                let s: f64 = a.row(j).iter().sum();
                a.row_mut(j).iter_mut().for_each(|p| *p /= s);
            }
            log_b[(2, 0)] = f64::NEG_INFINITY;
            log_b[(4, 1)] = f64::NEG_INFINITY;
            log_b[(4, 2)] = f64::NEG_INFINITY;
        }
        let log_pi: Vec<f64> = pi.iter().map(|p| p.ln()).collect();
        let log_a = a.map(f64::ln);
        let brute = brute_force(K, T, |z| {
            log_joint_from_matrices(&log_pi, &log_a, &log_b, z)
        });
        let post = forward_backward(&log_pi, &log_a, &log_b, Pairwise::PerStep).unwrap();
        compare(&post, &brute);
        assert!(post.gamma.as_slice().iter().all(|g| g.is_finite()));
        let ll = log_likelihood(&log_pi, &log_a, &log_b).unwrap();
        assert!((ll - brute.log_p).abs() / brute.log_p.abs().max(1.0) < TOL);
        let vit = viterbi(&log_pi, &log_a, &log_b).unwrap();
        assert_eq!(vit.states, brute.best_path, "seed {seed}");
        assert!((vit.log_probability - brute.best_log_p).abs() / brute.best_log_p.abs() < TOL);
        // Summed-only mode gives the same γ and Σξ.
        let summed = forward_backward(&log_pi, &log_a, &log_b, Pairwise::Summed).unwrap();
        assert_eq!(summed.gamma, post.gamma);
        assert_eq!(summed.xi_sum, post.xi_sum);
        assert!(summed.xi.is_none());
    }
}

/// The autoregressive stub: brute force uses the AR density directly, not the emission matrix.
#[test]
fn autoregressive_emission_against_enumeration() {
    for seed in 0..10u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let em = ArEmission::new(
            (0..K).map(|_| rng.random_range(-0.9..0.9)).collect(),
            (0..K).map(|_| rng.random_range(-2.0..2.0)).collect(),
            (0..K).map(|_| rng.random_range(0.3..1.5)).collect(),
        );
        let pi = random_stochastic(K, &mut rng);
        let a = random_transition(K, &mut rng);
        let model = Hmm::new(pi.clone(), a.clone(), em.clone()).unwrap();
        let y = model.sample(T, &mut rng).unwrap().sequence;
        let brute = brute_force(K, T, |z| {
            let mut l = pi[z[0]].ln() + em.log_density(z[0], 0.0, y[0]);
            for n in 1..T {
                l += a[(z[n - 1], z[n])].ln() + em.log_density(z[n], y[n - 1], y[n]);
            }
            l
        });
        let post = model.posteriors(&y, Pairwise::PerStep).unwrap();
        compare(&post, &brute);
        let score = model.score(&y).unwrap();
        assert!((score - brute.log_p).abs() / brute.log_p.abs().max(1.0) < TOL);
        let vit = model.viterbi(&y).unwrap();
        assert_eq!(vit.states, brute.best_path);
        assert!((vit.log_probability - brute.best_log_p).abs() / brute.best_log_p.abs() < TOL);
        // The matrix really depends on the previous observation.
        let lb = model.log_likelihoods(&y).unwrap();
        assert!((lb[(3, 0)] - em.log_density(0, y[2], y[3])).abs() < 1e-14);
    }
}

/// A left-to-right model enumerated: zeros of π and A are respected by every quantity.
#[test]
fn left_to_right_against_enumeration() {
    let pi = [1.0, 0.0, 0.0];
    let a = RowMatrix::from_rows(&[
        vec![0.6, 0.4, 0.0],
        vec![0.0, 0.7, 0.3],
        vec![0.0, 0.0, 1.0],
    ])
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut log_b = RowMatrix::zeros(T, K);
    for v in log_b.as_mut_slice() {
        *v = rng.random_range(-4.0..0.0);
    }
    let log_pi: Vec<f64> = pi.iter().map(|p: &f64| p.ln()).collect();
    let log_a = a.map(f64::ln);
    let brute = brute_force(K, T, |z| {
        log_joint_from_matrices(&log_pi, &log_a, &log_b, z)
    });
    let post = forward_backward(&log_pi, &log_a, &log_b, Pairwise::PerStep).unwrap();
    compare(&post, &brute);
    assert_eq!(post.gamma.row(0), &[1.0, 0.0, 0.0]);
    let xi = post.xi_sum.unwrap();
    for (j, k) in [(0, 2), (1, 0), (2, 0), (2, 1)] {
        assert_eq!(xi[(j, k)], 0.0);
    }
    let vit = viterbi(&log_pi, &log_a, &log_b).unwrap();
    assert_eq!(vit.states, brute.best_path);
    assert!(vit.states.windows(2).all(|w| w[0] <= w[1]));
}

/// Emission log-likelihoods spanning thousands of nats with sparse transitions: the paths
/// that matter go through states far below a step's maximum (beyond `exp`'s range), which
/// the per-step shift alone would flush to zero.
#[test]
fn wide_dynamic_range_against_enumeration() {
    for seed in 0..60u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let pi = random_stochastic(K, &mut rng);
        let mut a = random_transition(K, &mut rng);
        // Zero one or two entries per row, keeping rows stochastic.
        for j in 0..K {
            for k in 0..K {
                if k != j && rng.random_bool(0.5) {
                    a[(j, k)] = 0.0;
                }
            }
            let s: f64 = a.row(j).iter().sum();
            a.row_mut(j).iter_mut().for_each(|p| *p /= s);
        }
        // Some transitions tiny, too.
        if seed % 3 == 0 {
            let (j, k) = ((seed as usize) % K, (seed as usize + 1) % K);
            if a[(j, k)] > 0.0 {
                a[(j, k)] = 1e-300;
                let s: f64 = a.row(j).iter().sum();
                a.row_mut(j).iter_mut().for_each(|p| *p /= s);
            }
        }
        let mut log_b = RowMatrix::zeros(T, K);
        for v in log_b.as_mut_slice() {
            *v = rng.random_range(-3000.0..0.0);
        }
        let log_pi: Vec<f64> = pi.iter().map(|p| p.ln()).collect();
        let log_a = a.map(f64::ln);
        let brute = brute_force(K, T, |z| {
            log_joint_from_matrices(&log_pi, &log_a, &log_b, z)
        });
        if brute.log_p == f64::NEG_INFINITY {
            continue;
        }
        let post = forward_backward(&log_pi, &log_a, &log_b, Pairwise::PerStep).unwrap();
        compare(&post, &brute);
        let vit = viterbi(&log_pi, &log_a, &log_b).unwrap();
        assert_eq!(vit.states, brute.best_path, "seed {seed}");
    }
}
