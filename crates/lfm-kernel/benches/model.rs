//! Criterion benchmarks of HMM-LFM learning on the toy configuration (D=4, Q=1, S=20, K=3):
//! one M-step objective with its gradient from sufficient statistics of 200 and of 20 000
//! segments (the cost must not depend on the number of segments), and the E-step's emission
//! densities for 200 segments.
//!
//! ```text
//! cargo bench -p hmmlfm-lfm-kernel --bench model
//! ```

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use faer::Mat;
use hmm::{Emission, LearnEmission, RowMatrix};
use lfm_kernel::gp::stats_objective;

#[path = "../tests/common/thesis.rs"]
mod thesis;

fn bench(c: &mut Criterion) {
    let truth = thesis::generating_model();
    let em = truth.emission();
    let state = &em.states()[0];
    for n_traj in [10usize, 1000] {
        let (trajs, _) = thesis::sample_set(&truth, n_traj, 20, 42);
        let n_seg = n_traj * 20;
        let mut stats = em.new_stats();
        for t in &trajs {
            let mut ll = RowMatrix::zeros(20, 3);
            em.log_likelihoods(t, &mut ll).expect("ll");
            // all responsibility on state 0: the statistics of n_seg segments
            let gamma = RowMatrix::from_vec(
                20,
                3,
                (0..60)
                    .map(|i| if i % 3 == 0 { 1.0 } else { 0.0 })
                    .collect(),
            )
            .expect("gamma");
            em.accumulate(&mut stats, t, &gamma, &ll)
                .expect("accumulate");
        }
        let scatter: Mat<f64> = stats.scatter[0].clone();
        let n = stats.weights[0];
        c.bench_function(
            &format!("mstep_objective_and_gradient_d4q1/{n_seg}_segments"),
            |b| {
                b.iter(|| {
                    stats_objective(
                        &state.params,
                        &state.noise,
                        em.layout(),
                        n,
                        black_box(scatter.as_ref()),
                        4,
                        0.0,
                    )
                    .expect("objective")
                })
            },
        );
        if n_traj == 10 {
            c.bench_function("estep_emission_densities/200_segments_3_states", |b| {
                b.iter(|| {
                    for t in &trajs {
                        let mut ll = RowMatrix::zeros(20, 3);
                        em.log_likelihoods(black_box(t), &mut ll).expect("ll");
                    }
                })
            });
            c.bench_function("estep_full/200_segments_3_states", |b| {
                b.iter(|| {
                    truth
                        .hmm()
                        .score_sequences(black_box(&trajs))
                        .expect("score")
                })
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
