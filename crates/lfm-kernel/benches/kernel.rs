//! Criterion benchmarks of the hot paths: `K_yy` on the 80×80 grid (D=4, Q=3, S=20) and one
//! M-step objective with its full 27-parameter gradient.
//!
//! ```text
//! cargo bench -p hmmlfm-lfm-kernel --bench kernel
//! ```

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use faer::Mat;
use lfm_kernel::gp::stats_objective;
use lfm_kernel::{KernelEval, Layout, LfmParams, NoiseVar, kyy};

fn chi() -> Vec<f64> {
    (0..20).map(|i| 0.1 + 5.0 * i as f64 / 19.0).collect()
}

/// D=4, Q=3, every output under-damped and away from critical damping.
fn params_away() -> LfmParams {
    LfmParams::new(
        vec![2.0, 4.5, 8.0, 12.0],
        vec![1.0, 2.5, 1.5, 3.0],
        vec![
            vec![1.0, -0.5, 0.3],
            vec![0.2, 0.8, -0.4],
            vec![-0.7, 0.1, 0.9],
            vec![0.5, 0.5, 0.5],
        ],
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid")
}

/// The same with two outputs near critical damping (gap 1e-9) and one over-damped.
fn params_mixed() -> LfmParams {
    let b = [2.0, 4.5, 8.0, 12.0];
    let c = vec![
        1.0,
        2.0 * (4.5f64 * (1.0 + 1e-9)).sqrt(),
        2.0 * (8.0f64 * (1.0 - 1e-9)).sqrt(),
        9.0,
    ];
    LfmParams::new(
        b.to_vec(),
        c,
        vec![
            vec![1.0, -0.5, 0.3],
            vec![0.2, 0.8, -0.4],
            vec![-0.7, 0.1, 0.9],
            vec![0.5, 0.5, 0.5],
        ],
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid")
}

fn scatter(n: usize, d: usize) -> Mat<f64> {
    let r = Mat::<f64>::from_fn(n, 200, |i, j| {
        if i < d {
            0.0
        } else {
            (((i * 7919 + j * 104_729) % 1000) as f64 / 1000.0 - 0.5) * 0.2
        }
    });
    &r * r.transpose()
}

fn bench(c: &mut Criterion) {
    let times = chi();
    let layout = Layout::grid(4, &times).expect("layout");
    let noise = NoiseVar::new(vec![5e-4, 5e-3, 2.5e-3, 8e-4]).expect("noise");
    let sc = scatter(layout.n_rows(), 4);
    for (name, p) in [("away", params_away()), ("near_critical", params_mixed())] {
        c.bench_function(&format!("kyy_80x80/{name}"), |b| {
            b.iter(|| kyy(black_box(&p), &noise, &layout).expect("kyy"))
        });
        c.bench_function(&format!("kff_tables_with_gradients/{name}"), |b| {
            b.iter(|| {
                KernelEval::new(black_box(&p), &layout, true)
                    .expect("eval")
                    .matrix()
            })
        });
        let ev = KernelEval::new(&p, &layout, true).expect("eval");
        let w = Mat::<f64>::from_fn(layout.n_rows(), layout.n_rows(), |i, j| {
            1.0 / (1.0 + (i + j) as f64)
        });
        c.bench_function(&format!("contract_only/{name}"), |b| {
            b.iter(|| ev.contract(black_box(w.as_ref())))
        });
        let kmat = kyy(&p, &noise, &layout).expect("kyy");
        c.bench_function(&format!("linalg_only/{name}"), |b| {
            b.iter(|| {
                let ch = lfm_kernel::Cholesky::new(black_box(kmat.as_ref())).expect("chol");
                lfm_kernel::gp::log_density_stats(&ch, 200.0, sc.as_ref()).expect("stats")
            })
        });
        c.bench_function(&format!("objective_and_gradient_27/{name}"), |b| {
            b.iter(|| {
                stats_objective(black_box(&p), &noise, &layout, 200.0, sc.as_ref(), 4, 0.0)
                    .expect("objective")
            })
        });
    }
    c.bench_function("layout_grid_80", |b| {
        b.iter(|| Layout::grid(4, black_box(&times)))
    });
    mocap_sized(c);
}

/// The mocap-sized M-step: D = 12 outputs, Q = 3 forces, S = 10 sample locations (a 120×120
/// matrix), every output under-damped and away from critical damping.
fn mocap_sized(c: &mut Criterion) {
    let d = 12;
    let times: Vec<f64> = (0..10).map(|i| 0.1 + 5.0 * i as f64 / 9.0).collect();
    let layout = Layout::grid(d, &times).expect("layout");
    let p = LfmParams::new(
        (0..d).map(|k| 2.0 + k as f64).collect(),
        (0..d).map(|k| 0.5 + 0.25 * k as f64).collect(),
        (0..d)
            .map(|k| (0..3).map(|q| ((k * 3 + q) as f64 * 0.7).sin()).collect())
            .collect(),
        vec![1.0, 2.0, 0.5],
    )
    .expect("valid");
    let noise = NoiseVar::new(vec![1e-3; d]).expect("noise");
    let sc = scatter(layout.n_rows(), d);
    let ev = KernelEval::new(&p, &layout, true).expect("eval");
    let w = Mat::<f64>::from_fn(layout.n_rows(), layout.n_rows(), |i, j| {
        1.0 / (1.0 + (i + j) as f64)
    });
    c.bench_function("d12_q3_s10/kyy", |b| {
        b.iter(|| kyy(black_box(&p), &noise, &layout).expect("kyy"))
    });
    c.bench_function("d12_q3_s10/tables_with_gradients", |b| {
        b.iter(|| KernelEval::new(black_box(&p), &layout, true).expect("eval"))
    });
    c.bench_function("d12_q3_s10/matrix_only", |b| {
        b.iter(|| black_box(&ev).matrix())
    });
    c.bench_function("d12_q3_s10/contract_only", |b| {
        b.iter(|| ev.contract(black_box(w.as_ref())))
    });
    let kmat = kyy(&p, &noise, &layout).expect("kyy");
    c.bench_function("d12_q3_s10/linalg_only", |b| {
        b.iter(|| {
            let ch = lfm_kernel::Cholesky::new(black_box(kmat.as_ref())).expect("chol");
            lfm_kernel::gp::log_density_stats(&ch, 200.0, sc.as_ref()).expect("stats")
        })
    });
    c.bench_function("d12_q3_s10/objective_and_gradient", |b| {
        b.iter(|| {
            stats_objective(black_box(&p), &noise, &layout, 200.0, sc.as_ref(), d, 0.0)
                .expect("objective")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
