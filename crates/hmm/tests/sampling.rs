//! Sampling: stationary frequencies, seeding, zeros, autoregression.

use crate::common;

use common::{ArEmission, DiscreteEmission};
use hmm::{Hmm, RowMatrix};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn stationary(a: &RowMatrix) -> Vec<f64> {
    let k = a.rows();
    let mut p = vec![1.0 / k as f64; k];
    for _ in 0..10_000 {
        let mut q = vec![0.0; k];
        for j in 0..k {
            for i in 0..k {
                q[i] += p[j] * a[(j, i)];
            }
        }
        p = q;
    }
    p
}

/// Asymptotic variance of the frequency of state `s` for a stationary chain:
/// `Var(f) + 2 Σ_{t≥1} Cov(f(z_0), f(z_t))`, the sum truncated once negligible.
fn asymptotic_variance(a: &RowMatrix, pi: &[f64], s: usize) -> f64 {
    let k = a.rows();
    let fbar: Vec<f64> = (0..k)
        .map(|i| if i == s { 1.0 - pi[s] } else { -pi[s] })
        .collect();
    let inner = |v: &[f64]| (0..k).map(|i| pi[i] * fbar[i] * v[i]).sum::<f64>();
    let mut sigma2 = inner(&fbar);
    let mut v = fbar.clone();
    for _ in 0..5000 {
        v = (0..k)
            .map(|i| (0..k).map(|j| a[(i, j)] * v[j]).sum())
            .collect();
        sigma2 += 2.0 * inner(&v);
    }
    sigma2
}

#[test]
fn state_frequencies_match_the_stationary_distribution() {
    let a = RowMatrix::from_rows(&[
        vec![0.8, 0.15, 0.05],
        vec![0.1, 0.7, 0.2],
        vec![0.3, 0.0, 0.7],
    ])
    .unwrap();
    let pi = stationary(&a);
    let em = DiscreteEmission {
        probs: vec![vec![1.0]; 3],
    };
    let model = Hmm::new(pi.clone(), a.clone(), em).unwrap();
    let t = 200_000;
    let states = model.sample_states(t, &mut ChaCha8Rng::seed_from_u64(2024));
    let mut counts = [0usize; 3];
    for &z in &states {
        counts[z] += 1;
    }
    // A zero transition never happens.
    assert!(!states.windows(2).any(|w| w[0] == 2 && w[1] == 1));
    for s in 0..3 {
        let freq = counts[s] as f64 / t as f64;
        let sd = (asymptotic_variance(&a, &pi, s) / t as f64).sqrt();
        assert!(
            (freq - pi[s]).abs() < 4.0 * sd,
            "state {s}: frequency {freq}, stationary {}, sd {sd}",
            pi[s]
        );
    }
}

#[test]
fn seeded_sampling_is_reproducible() {
    let em = ArEmission::new(vec![0.5, -0.3], vec![1.0, -1.0], vec![0.5, 0.7]);
    let model = Hmm::new(
        vec![0.3, 0.7],
        RowMatrix::from_rows(&[vec![0.9, 0.1], vec![0.2, 0.8]]).unwrap(),
        em,
    )
    .unwrap();
    let a = model.sample_seeded(500, 7).unwrap();
    let b = model.sample_seeded(500, 7).unwrap();
    let c = model.sample_seeded(500, 8).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(a.states.len(), 500);
    assert_eq!(a.sequence.len(), 500);
}

#[test]
fn autoregressive_sampling_uses_the_previous_observation() {
    // Almost no noise: y_n ≈ a y_{n−1} + b.
    let em = ArEmission::new(vec![0.9], vec![1.0], vec![1e-9]);
    let model = Hmm::new(vec![1.0], RowMatrix::from_rows(&[vec![1.0]]).unwrap(), em).unwrap();
    let y = model.sample_seeded(50, 1).unwrap().sequence;
    assert!((y[0] - 1.0).abs() < 1e-6);
    for n in 1..50 {
        assert!((y[n] - (0.9 * y[n - 1] + 1.0)).abs() < 1e-6);
    }
}

#[test]
fn left_to_right_sampling_never_uses_zero_entries() {
    let a = RowMatrix::from_rows(&[
        vec![0.7, 0.3, 0.0],
        vec![0.0, 0.6, 0.4],
        vec![0.0, 0.0, 1.0],
    ])
    .unwrap();
    let em = DiscreteEmission {
        probs: vec![vec![0.5, 0.5]; 3],
    };
    let model = Hmm::new(vec![1.0, 0.0, 0.0], a, em).unwrap();
    for seed in 0..50 {
        let s = model.sample_seeded(30, seed).unwrap();
        assert_eq!(s.states[0], 0);
        assert!(
            s.states
                .windows(2)
                .all(|w| w[1] == w[0] || w[1] == w[0] + 1)
        );
    }
}
