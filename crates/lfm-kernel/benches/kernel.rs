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
use lfm_kernel::{KernelEval, Layout, NoiseVar, kyy};

mod common;
use common::{chi, params_away, params_mixed, params_mocap, scatter};

fn bench(c: &mut Criterion) {
    let times = chi(20);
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
    mocap_sized(c, 10);
    mocap_sized(c, 40);
}

/// The mocap-sized M-step: D = 12 outputs, Q = 3 forces, S sample locations (S = 10: a 120×120
/// matrix, the fixed-length fit; S = 40: 480×480, the window of a variable-length fit with
/// segments of up to 40 frames), every output under-damped and away from critical damping.
fn mocap_sized(c: &mut Criterion, s: usize) {
    let d = 12;
    let layout = Layout::grid(d, &chi(s)).expect("layout");
    let p = params_mocap();
    let noise = NoiseVar::new(vec![1e-3; d]).expect("noise");
    let sc = scatter(layout.n_rows(), d);
    let ev = KernelEval::new(&p, &layout, true).expect("eval");
    let w = Mat::<f64>::from_fn(layout.n_rows(), layout.n_rows(), |i, j| {
        1.0 / (1.0 + (i + j) as f64)
    });
    let name = |what: &str| format!("d12_q3_s{s}/{what}");
    c.bench_function(&name("kyy"), |b| {
        b.iter(|| kyy(black_box(&p), &noise, &layout).expect("kyy"))
    });
    c.bench_function(&name("tables_with_gradients"), |b| {
        b.iter(|| KernelEval::new(black_box(&p), &layout, true).expect("eval"))
    });
    c.bench_function(&name("matrix_only"), |b| b.iter(|| black_box(&ev).matrix()));
    c.bench_function(&name("contract_only"), |b| {
        b.iter(|| ev.contract(black_box(w.as_ref())))
    });
    let kmat = kyy(&p, &noise, &layout).expect("kyy");
    c.bench_function(&name("linalg_only"), |b| {
        b.iter(|| {
            let ch = lfm_kernel::Cholesky::new(black_box(kmat.as_ref())).expect("chol");
            lfm_kernel::gp::log_density_stats(&ch, 200.0, sc.as_ref()).expect("stats")
        })
    });
    c.bench_function(&name("objective_and_gradient"), |b| {
        b.iter(|| {
            stats_objective(black_box(&p), &noise, &layout, 200.0, sc.as_ref(), d, 0.0)
                .expect("objective")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
