//! Standalone timings of the kernel's hot paths, one measurement per process run (criterion's
//! figures for the allocation-heavy `kyy`/`tables` benches read several times higher than the
//! same code measured alone; `scripts/bench` uses this example for BENCHMARKS.md).
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example kernel_timing -- objective 12
//! ```
//! Arguments: `tables|matrix|contract|objective`, `4` (D = 4, S = 20) or `12` (D = 12,
//! S = 10; both Q = 3), and optionally `near` (two outputs 1e-9 from critical damping, D = 4).
#![allow(clippy::print_stdout)]
use faer::Mat;
use lfm_kernel::gp::stats_objective;
use lfm_kernel::{KernelEval, Layout, LfmParams, NoiseVar};
use std::time::Instant;
fn params(d: usize, near: bool) -> LfmParams {
    if d == 4 {
        let c = if near {
            vec![
                1.0,
                2.0 * (4.5f64 * (1.0 + 1e-9)).sqrt(),
                2.0 * (8.0f64 * (1.0 - 1e-9)).sqrt(),
                9.0,
            ]
        } else {
            vec![1.0, 2.5, 1.5, 3.0]
        };
        return LfmParams::new(
            vec![2.0, 4.5, 8.0, 12.0],
            c,
            vec![
                vec![1.0, -0.5, 0.3],
                vec![0.2, 0.8, -0.4],
                vec![-0.7, 0.1, 0.9],
                vec![0.5, 0.5, 0.5],
            ],
            vec![1.0, 2.0, 0.5],
        )
        .unwrap();
    }
    LfmParams::new(
        (0..d).map(|k| 2.0 + k as f64).collect(),
        (0..d).map(|k| 0.5 + 0.25 * k as f64).collect(),
        (0..d)
            .map(|k| (0..3).map(|q| ((k * 3 + q) as f64 * 0.7).sin()).collect())
            .collect(),
        vec![1.0, 2.0, 0.5],
    )
    .unwrap()
}
fn main() {
    let usage = "usage: kernel_timing tables|matrix|contract|objective 4|12 [near]";
    let mode = std::env::args().nth(1).expect(usage);
    let d: usize = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .expect(usage);
    let near = std::env::args().nth(3).is_some();
    let s = if d == 4 { 20 } else { 10 };
    let times: Vec<f64> = (0..s)
        .map(|i| 0.1 + 5.0 * i as f64 / (s - 1) as f64)
        .collect();
    let layout = Layout::grid(d, &times).unwrap();
    let p = params(d, near);
    let noise = NoiseVar::new(vec![1e-3; d]).unwrap();
    let n = layout.n_rows();
    let mut sc = Mat::<f64>::zeros(n, n);
    for k in 0..200 {
        for i in d..n {
            for j in d..n {
                let a = (((i * 7919 + k * 104_729) % 1000) as f64 / 1000.0 - 0.5) * 0.2;
                let b = (((j * 7919 + k * 104_729) % 1000) as f64 / 1000.0 - 0.5) * 0.2;
                sc[(i, j)] += a * b;
            }
        }
    }
    let w = Mat::<f64>::from_fn(n, n, |i, j| 1.0 / (1.0 + (i + j) as f64));
    let ev = KernelEval::new(&p, &layout, true).unwrap();
    let reps = if near { 50 } else { 1000 };
    let t = Instant::now();
    for _ in 0..reps {
        match mode.as_str() {
            "tables" => {
                std::hint::black_box(KernelEval::new(&p, &layout, true).unwrap());
            }
            "matrix" => {
                std::hint::black_box(ev.matrix());
            }
            "contract" => {
                std::hint::black_box(ev.contract(w.as_ref()));
            }
            _ => {
                std::hint::black_box(
                    stats_objective(&p, &noise, &layout, 200.0, sc.as_ref(), d, 0.0).unwrap(),
                );
            }
        }
    }
    println!(
        "{mode:<9} D={d:<2} {} {:>9.1} µs",
        if near { "near" } else { "away" },
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
}
