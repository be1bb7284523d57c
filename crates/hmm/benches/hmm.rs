//! Criterion benchmarks of the hot paths: emission log-likelihoods, forward–backward,
//! Viterbi and one Baum–Welch iteration (K = 8, D = 4).
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hmm::{BaumWelchParams, GaussianEmission, Hmm, Pairwise, RowMatrix, forward_backward, viterbi};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const K: usize = 8;
const D: usize = 4;
const T: usize = 10_000;

fn model() -> Hmm<GaussianEmission> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let means: Vec<Vec<f64>> = (0..K)
        .map(|_| (0..D).map(|_| rng.random_range(-3.0..3.0)).collect())
        .collect();
    let covs: Vec<RowMatrix> = (0..K)
        .map(|_| {
            let mut c = RowMatrix::zeros(D, D);
            for i in 0..D {
                c[(i, i)] = rng.random_range(0.5..1.5);
            }
            c
        })
        .collect();
    let em = GaussianEmission::new(&RowMatrix::from_rows(&means).unwrap(), &covs).unwrap();
    let mut a = RowMatrix::filled(K, K, 0.3 / K as f64);
    for j in 0..K {
        a[(j, j)] += 0.7;
    }
    Hmm::new(vec![1.0 / K as f64; K], a, em).unwrap()
}

fn benches(c: &mut Criterion) {
    let model = model();
    let seq = model.sample_seeded(T, 2).unwrap().sequence;
    let log_b = model.log_likelihoods(&seq).unwrap();
    let log_pi = model.log_initial_probs().to_vec();
    let log_a = model.log_transition_matrix().clone();

    c.bench_function("gaussian_log_likelihoods_T1e4_K8_D4", |b| {
        b.iter(|| model.log_likelihoods(black_box(&seq)).unwrap())
    });
    c.bench_function("forward_backward_T1e4_K8", |b| {
        b.iter(|| forward_backward(&log_pi, &log_a, black_box(&log_b), Pairwise::None).unwrap())
    });
    c.bench_function("forward_backward_xi_sum_T1e4_K8", |b| {
        b.iter(|| forward_backward(&log_pi, &log_a, black_box(&log_b), Pairwise::Summed).unwrap())
    });
    c.bench_function("viterbi_T1e4_K8", |b| {
        b.iter(|| viterbi(&log_pi, &log_a, black_box(&log_b)).unwrap())
    });
    let seqs: Vec<Vec<Vec<f64>>> = (0..4)
        .map(|i| model.sample_seeded(T / 4, 10 + i).unwrap().sequence)
        .collect();
    let fitter = BaumWelchParams::new().max_iter(1).tol(0.0).build().unwrap();
    c.bench_function("baum_welch_one_iteration_4x2500_K8_D4", |b| {
        b.iter(|| fitter.fit(model.clone(), black_box(&seqs), |_| {}).unwrap())
    });
}

criterion_group!(hmm_benches, benches);
criterion_main!(hmm_benches);
