//! Criterion benchmarks of HMM-LFM learning on the toy configuration (D=4, Q=1, S=20, K=3):
//! one M-step objective with its gradient from sufficient statistics of 200 and of 20 000
//! segments (the cost must not depend on the number of segments), and the E-step's emission
//! densities for 200 segments. Variable-length segments: the E-step's posteriors (every
//! segment's log-density under every state, then forward–backward over segmentations) against
//! the frames and the longest duration.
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
    // variable-length E-step: linear in the frames, at most quadratic in the longest duration
    // (durations 5 … max, the thesis' states on `max` sample locations)
    for (frames, max) in [
        (1000usize, 20usize),
        (2000, 20),
        (4000, 20),
        (2000, 10),
        (2000, 40),
    ] {
        let dt = 5.0 / 19.0;
        let chi: Vec<f64> = (0..max).map(|i| 0.1 + dt * i as f64).collect();
        let emission = lfm_kernel::LfmEmission::new(
            chi,
            lfm_kernel::FirstPoint::Condition,
            em.states().to_vec(),
        )
        .expect("emission");
        let durations = lfm_kernel::semi::Durations::uniform(3, 5, max).expect("durations");
        let mut semi = lfm_kernel::semi::with_emission(emission, durations);
        semi.initial = truth.hmm().initial_probs().to_vec();
        semi.transition = truth.hmm().transition_matrix().to_rows();
        // every segment adds at least 4 frames: enough segments, then the first `frames`
        let (t, _) = semi.sample(frames / 4, 7).expect("sample");
        let t = lfm_kernel::Trajectory::new(
            t.n_outputs(),
            (0..frames).flat_map(|f| t.frame(f).to_vec()).collect(),
        )
        .expect("trajectory");
        c.bench_function(
            &format!("semi_estep_posteriors/{}_frames_max_{max}", t.n_frames()),
            |b| b.iter(|| semi.posteriors(black_box(&t)).expect("posteriors")),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
