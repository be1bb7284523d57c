//! Fit time at a given problem size, on synthetic data of that shape drawn from a random model
//! (springs 3…8, dampers 1…2.6, lengthscales 1…2, sensitivities in [−1, 1], noise 1e-3).
//! Without arguments: the mocap-sized problem of the speed issue with the default settings
//! (2,262 frames asked, 2,244 drawn in three trajectories of whole segments, 12 outputs, 12 states, 3 forces, 10-frame segments, the default number of restarts).
//!
//! ```text
//! cargo run --release -p hmmlfm-lfm-kernel --example fit_scaling -- \
//!     [--frames N] [--outputs D] [--states K] [--forces Q] [--segment-len S] \
//!     [--n-init R] [--max-iter I] [--threads T] [--seed SEED] [--trace 1] [--cold 1] [--precondition 0|1|2] \
//!     [--m-step-iter N] [--m-step-memory M] [--split-trials N] [--repair-share-pct P] \
//!     [--prior 0|1] [--max-len MAX] [--accel 0|1] [--screen-iter N] [--class-ratio-pct P]
//! ```
//! Prints one line: the shape, the wall time, the iterations and how the fit ended, and the
//! time per EM iteration. `--trace 1` also prints every restart's log-likelihood and objective
//! at every iteration with the seconds since the start (stderr); `--precondition` sets
//! the Fisher-preconditioned M-steps (`MStepOptions::precondition`; 0 never, 1 always, 2 the
//! default: in variable-length fits), `--cold 1` turns off the warm-started M-steps of plain
//! ones, `--accel 0` the SQUAREM extrapolation of variable-length fits,
//! `--screen-iter N` sets their restarts' screening iterations (`--max-iter` or more: none),
//! `--class-ratio-pct P` their M-step's length classes (`FitOptions::class_ratio` `P / 100`;
//! 0: one class, every segment padded to the longest); `--m-step-iter N` and
//! `--m-step-memory M` set the M-step's L-BFGS iterations and memory (`MStepOptions`).

#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::time::Instant;

use lfm_kernel::{
    FirstPoint, FitOptions, HmmLfm, LfmEmission, LfmError, LfmParams, LfmState, NoiseVar,
    Trajectory, linspace,
};

fn main() -> Result<(), LfmError> {
    let mut cfg = [
        ("--frames", 2262usize),
        ("--outputs", 12),
        ("--states", 12),
        ("--forces", 3),
        ("--segment-len", 10),
        ("--n-init", lfm_kernel::defaults::N_INIT),
        ("--max-iter", 100),
        ("--threads", 0),
        ("--seed", 0),
        ("--trace", 0),
        ("--cold", 0),
        ("--precondition", 2),
        (
            "--m-step-iter",
            lfm_kernel::defaults::M_STEP_MAX_ITER as usize,
        ),
        ("--m-step-memory", lfm_kernel::defaults::M_STEP_MEMORY),
        ("--split-trials", lfm_kernel::defaults::SPLIT_TRIALS),
        (
            "--repair-share-pct",
            (lfm_kernel::defaults::REPAIR_SHARE * 100.0) as usize,
        ),
        ("--prior", 1),
        ("--max-len", 0),
        ("--accel", 1),
        ("--screen-iter", lfm_kernel::defaults::SCREEN_ITER),
        // the length classes' ratio in percent (0: one class, every segment padded to the
        // longest)
        (
            "--class-ratio-pct",
            (lfm_kernel::defaults::CLASS_RATIO * 100.0).round() as usize,
        ),
    ];
    let args: Vec<String> = std::env::args().skip(1).collect();
    for pair in args.chunks(2) {
        let slot = cfg.iter_mut().find(|(name, _)| *name == pair[0]);
        match (slot, pair.get(1).and_then(|v| v.parse().ok())) {
            (Some(slot), Some(v)) => slot.1 = v,
            _ => {
                eprintln!(
                    "fit_scaling: bad argument {:?} (see the example's header)",
                    pair
                );
                std::process::exit(2);
            }
        }
    }
    let get = |name: &str| cfg.iter().find(|(n, _)| *n == name).map_or(0, |(_, v)| *v);
    let (frames, d, k, q, s) = (
        get("--frames"),
        get("--outputs"),
        get("--states"),
        get("--forces"),
        get("--segment-len"),
    );
    let states = (0..k)
        .map(|i| {
            let f = |j: usize| ((i * 31 + j * 7) as f64 * 0.37).sin();
            let params = LfmParams::new(
                (0..d).map(|j| 3.0 + 2.5 * (1.0 + f(j))).collect(),
                (0..d).map(|j| 1.0 + 0.8 * (1.0 + f(j + 50))).collect(),
                (0..d)
                    .map(|j| (0..q).map(|r| f(j * q + r + 100)).collect())
                    .collect(),
                (0..q).map(|r| 1.0 + 0.5 * (1.0 + f(r + 200))).collect(),
            )?;
            Ok(LfmState::new(params, NoiseVar::new(vec![1e-3; d])?))
        })
        .collect::<Result<Vec<_>, LfmError>>()?;
    let emission = LfmEmission::new(linspace(0.1, 5.1, s), FirstPoint::Condition, states)?;
    let stay = 0.8;
    let a: Vec<Vec<f64>> = (0..k)
        .map(|i| {
            (0..k)
                .map(|j| {
                    if i == j {
                        stay
                    } else {
                        (1.0 - stay) / (k - 1).max(1) as f64
                    }
                })
                .collect()
        })
        .collect();
    let outputs: Vec<String> = (0..d).map(|j| format!("y{j}")).collect();
    let truth = HmmLfm::from_parts(outputs, 1.0, vec![1.0 / k as f64; k], &a, emission)?;
    // three trajectories (one for small sizes) sharing the frames
    let n_traj = if frames >= 3 * (2 * s) { 3 } else { 1 };
    let segments = ((frames / n_traj).saturating_sub(1) / (s - 1)).max(1);
    let data: Vec<Trajectory> = (0..n_traj)
        .map(|i| truth.sample(segments, 1000 + i as u64).map(|(y, _)| y))
        .collect::<Result<_, _>>()?;
    let total: usize = data.iter().map(Trajectory::n_frames).sum();
    let options = FitOptions::new()
        .n_states(k)
        .n_forces(q)
        .segment_len(s)
        .n_init(get("--n-init"))
        .max_iter(get("--max-iter"))
        .seed(get("--seed") as u64)
        .split_trials(get("--split-trials"))
        .accelerate(get("--accel") > 0)
        .screen_iter(get("--screen-iter"))
        .class_ratio(match get("--class-ratio-pct") {
            0 => f64::INFINITY,
            pct => pct as f64 / 100.0,
        })
        .repair_share(get("--repair-share-pct") as f64 / 100.0)
        .priors(if get("--prior") == 0 {
            lfm_kernel::PriorChoice::None
        } else {
            lfm_kernel::PriorChoice::Default
        });
    // variable-length segments of S…MAX frames (the data stay the fixed-length model's)
    let options = if get("--max-len") > s {
        options.segment_lengths(s, get("--max-len"))
    } else {
        options
    };
    let threads = get("--threads");
    let start = Instant::now();
    let options = options.m_step(lfm_kernel::MStepOptions {
        warm_start: get("--cold") == 0,
        precondition: match get("--precondition") {
            0 => lfm_kernel::Precondition::Never,
            1 => lfm_kernel::Precondition::Always,
            _ => lfm_kernel::Precondition::VariableLength,
        },
        max_iter: get("--m-step-iter") as u64,
        memory: get("--m-step-memory"),
    });
    let trace = get("--trace") > 0;
    let fit = || {
        HmmLfm::fit(&data, &options, |p| {
            if trace {
                eprintln!(
                    "restart {} iteration {:>3}: log-likelihood {:.3}, objective {:.3} ({:?}, {:.1} s)",
                    p.restart,
                    p.iteration,
                    p.log_likelihood,
                    p.objective,
                    p.stage,
                    start.elapsed().as_secs_f64()
                );
            }
        })
    };
    let (fitted, report) = if threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool")
            .install(fit)?
    } else {
        fit()?
    };
    let secs = start.elapsed().as_secs_f64();
    let iterations: usize = report.restarts.iter().map(|r| r.iterations + 1).sum();
    println!(
        "frames {total} D {d} K {k} Q {q} S {s} threads {}: {secs:.2} s, {} iterations of \
         restart {} ({}), {} restarts, {:.3} s per EM iteration, log-likelihood {:.2}",
        if threads > 0 {
            threads.to_string()
        } else {
            "all".into()
        },
        report.iterations,
        report.restart,
        report.termination,
        report.restarts.len(),
        secs / iterations as f64,
        report.log_likelihood
    );
    if trace {
        let truth_ll: f64 = data
            .iter()
            .map(|t| truth.score(t))
            .sum::<Result<f64, LfmError>>()?;
        eprintln!("generating model's log-likelihood {truth_ll:.2}");
        if let Some(dur) = fitted.durations() {
            // per state: mean duration and the shortest duration holding 99.9 % of the mass
            let summary: Vec<String> = dur
                .pmf
                .iter()
                .map(|p| {
                    let mean: f64 = p
                        .iter()
                        .enumerate()
                        .map(|(i, w)| (dur.min + i) as f64 * w)
                        .sum();
                    let mut acc = 0.0;
                    let q = p
                        .iter()
                        .position(|w| {
                            acc += w;
                            acc >= 0.999
                        })
                        .map_or(dur.max, |i| dur.min + i);
                    format!("{mean:.1}/{q}")
                })
                .collect();
            eprintln!("durations (mean/99.9 %): {}", summary.join(" "));
        }
        for (i, r) in report.restarts.iter().enumerate() {
            eprintln!(
                "restart {i}: objective {:.2}, {} iterations ({}), {} repairs/splits, {} rejected splits",
                r.objective,
                r.iterations,
                r.termination,
                r.repairs.len(),
                r.rejected_splits
            );
            for rep in &r.repairs {
                eprintln!("  {rep:?}");
            }
        }
    }
    Ok(())
}
