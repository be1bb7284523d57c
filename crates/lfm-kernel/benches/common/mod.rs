//! The parameter sets of the kernel benchmarks, shared by `benches/kernel.rs` and
//! `examples/kernel_timing.rs`.

use faer::Mat;
use lfm_kernel::LfmParams;

/// D=4, Q=3, every output under-damped and away from critical damping.
pub fn params_away() -> LfmParams {
    LfmParams::new(
        vec![2.0, 4.5, 8.0, 12.0],
        vec![1.0, 2.5, 1.5, 3.0],
        sensitivities_4x3(),
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid")
}

/// The same with two outputs near critical damping (gap 1e-9) and one over-damped.
pub fn params_mixed() -> LfmParams {
    let c = vec![
        1.0,
        2.0 * (4.5f64 * (1.0 + 1e-9)).sqrt(),
        2.0 * (8.0f64 * (1.0 - 1e-9)).sqrt(),
        9.0,
    ];
    LfmParams::new(
        vec![2.0, 4.5, 8.0, 12.0],
        c,
        sensitivities_4x3(),
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid")
}

/// A state fitted to walking (subject 07, knees and elbows, `--forces 3`): every output
/// over-damped, the slow root of one of them small enough (`|g + g'| t_max < 0.1` on 0.1 … 5.1)
/// that its pair with itself takes the small-sum path (the mean over a circle) — the regime
/// real fits spend most of their time in.
#[allow(dead_code)]
pub fn params_walking() -> LfmParams {
    LfmParams::new(
        vec![0.0704, 0.1222, 1.189, 2.8413],
        vec![14.939, 7.3271, 12.0698, 15.6644],
        sensitivities_4x3(),
        vec![5.0845, 1.4268, 0.6639],
    )
    .expect("valid")
}

fn sensitivities_4x3() -> Vec<Vec<f64>> {
    vec![
        vec![1.0, -0.5, 0.3],
        vec![0.2, 0.8, -0.4],
        vec![-0.7, 0.1, 0.9],
        vec![0.5, 0.5, 0.5],
    ]
}

/// The mocap-sized state: D = 12 outputs, Q = 3 forces, every output under-damped and away
/// from critical damping.
pub fn params_mocap() -> LfmParams {
    let d = 12;
    LfmParams::new(
        (0..d).map(|k| 2.0 + k as f64).collect(),
        (0..d).map(|k| 0.5 + 0.25 * k as f64).collect(),
        (0..d)
            .map(|k| (0..3).map(|q| ((k * 3 + q) as f64 * 0.7).sin()).collect())
            .collect(),
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid")
}

/// `S` sample locations spread over 0.1 … 5.1.
pub fn chi(s: usize) -> Vec<f64> {
    (0..s)
        .map(|i| 0.1 + 5.0 * i as f64 / (s - 1) as f64)
        .collect()
}

/// A scatter matrix of 200 deterministic pseudo-random residuals (the first `d` entries, the
/// segment's first sample, zero), computed on this thread.
pub fn scatter(n: usize, d: usize) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(n, n);
    for k in 0..200 {
        let r = |i: usize| {
            if i < d {
                0.0
            } else {
                (((i * 7919 + k * 104_729) % 1000) as f64 / 1000.0 - 0.5) * 0.2
            }
        };
        for i in d..n {
            for j in d..n {
                out[(i, j)] += r(i) * r(j);
            }
        }
    }
    out
}
