//! Standalone timings of the kernel's hot paths, one measurement per process run (criterion's
//! figures for the allocation-heavy `kyy`/`tables` benches read several times higher than the
//! same code measured alone; `scripts/bench` uses this example for BENCHMARKS.md).
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example kernel_timing -- objective 12
//! ```
//! Arguments: `tables|matrix|contract|contract-blockwise|objective`, `4` (D = 4, S = 20) or `12` (D = 12,
//! S = 10; both Q = 3), and optionally `near` (two outputs 1e-9 from critical damping, D = 4) or
//! `slow` (a state fitted to walking, strongly over-damped outputs, D = 4).
#![allow(clippy::print_stdout)]
use faer::Mat;
use lfm_kernel::gp::stats_objective;
use lfm_kernel::{KernelEval, Layout, LfmParams, NoiseVar};
use std::time::Instant;
#[path = "../benches/common/mod.rs"]
mod cases;

fn params(d: usize, regime: &str) -> LfmParams {
    match (d, regime) {
        (4, "near") => cases::params_mixed(),
        (4, "slow") => cases::params_walking(),
        (4, _) => cases::params_away(),
        _ => cases::params_mocap(),
    }
}

fn main() {
    let usage =
        "usage: kernel_timing tables|matrix|contract|contract-blockwise|objective 4|12 [near|slow]";
    let mode = std::env::args().nth(1).expect(usage);
    let d: usize = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .expect(usage);
    let regime = std::env::args().nth(3).unwrap_or_else(|| "away".into());
    let near = regime == "near";
    let s = if d == 4 { 20 } else { 10 };
    let layout = Layout::grid(d, &cases::chi(s)).unwrap();
    let p = params(d, &regime);
    let noise = NoiseVar::new(vec![1e-3; d]).unwrap();
    let n = layout.n_rows();
    let sc = cases::scatter(n, d);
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
            "contract-blockwise" => {
                std::hint::black_box(ev.contract_blockwise(w.as_ref()));
            }
            _ => {
                std::hint::black_box(
                    stats_objective(&p, &noise, &layout, 200.0, sc.as_ref(), d, 0.0).unwrap(),
                );
            }
        }
    }
    println!(
        "{mode:<9} D={d:<2} {regime} {:>9.1} µs",
        t.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
}
