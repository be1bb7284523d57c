//! Property tests of the kernel: analytic gradient against central differences in every
//! damping regime, exact symmetry, positive definiteness, zero initial conditions, and
//! continuity across critical damping.

use faer::Mat;
use lfm_kernel::{Cholesky, KernelEval, Layout, LfmParams, NoiseVar, kff_grid, kyy};
use proptest::prelude::*;

/// A damping regime, as the relative gap `(C² − 4B)/4B`.
fn gap() -> impl Strategy<Value = f64> {
    prop_oneof![
        (-0.95..-0.05f64),                               // under-damped
        (0.05..8.0f64),                                  // over-damped
        Just(0.0),                                       // critical
        (-12.0..-3.0f64).prop_map(|e| 10f64.powf(e)),    // just over-damped
        (-12.0..-3.0f64).prop_map(|e| -(10f64.powf(e))), // just under-damped
    ]
}

fn damper_for(b: f64, g: f64) -> f64 {
    2.0 * (b * (1.0 + g)).sqrt()
}

prop_compose! {
    fn params()(d in 1usize..=3, q in 1usize..=2)
        (b in prop::collection::vec(0.3..20.0f64, d),
         gaps in prop::collection::vec(gap(), d),
         s in prop::collection::vec(-2.0..2.0f64, d * q),
         l in prop::collection::vec(0.1..5.0f64, q)) -> LfmParams {
        let c: Vec<f64> = b.iter().zip(&gaps).map(|(&b, &g)| damper_for(b, g)).collect();
        LfmParams::from_flat(b, c, s, l).expect("valid")
    }
}

/// Sample times in 0.05…5.5, always including one ≥ 1: at tiny times alone the closed form is
/// accurate only in absolute terms (README, "Accuracy and deviations"), so every matrix also
/// carries entries at the kernel's natural scale.
fn times() -> impl Strategy<Value = Vec<f64>> {
    (prop::collection::vec(0.05..5.5f64, 1..4), 1.0..5.5f64).prop_map(|(mut t, big)| {
        t.push(big);
        t
    })
}

fn jacobian_fd(p: &LfmParams, layout: &Layout, k: usize) -> Mat<f64> {
    let v = p.to_vec();
    let h = 1e-5 * v[k].abs().max(1e-3);
    let eval = |x: f64| {
        let mut w = v.clone();
        w[k] = x;
        let q = LfmParams::from_vec(p.n_outputs(), p.n_forces(), &w).expect("valid");
        KernelEval::new(&q, layout, false).expect("eval").matrix()
    };
    let (kp, km) = (eval(v[k] + h), eval(v[k] - h));
    (kp - km) * (1.0 / (2.0 * h))
}

fn max_abs(m: &Mat<f64>) -> f64 {
    let mut x: f64 = 0.0;
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            x = x.max(m[(i, j)].abs());
        }
    }
    x
}

proptest! {
    // A fixed seed: CI explores the same 48 cases every run (change the seed to explore more).
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20_261_212),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn gradient_matches_central_differences(p in params(), t in times(), tp in times()) {
        let d = p.n_outputs();
        for layout in [Layout::grid(d, &t).unwrap(), Layout::grid_cross(d, &t, &tp).unwrap()] {
            let ev = KernelEval::new(&p, &layout, true).unwrap();
            let k = ev.matrix();
            let jac = ev.jacobian();
            let scale_k = max_abs(&k);
            for (idx, an) in jac.iter().enumerate() {
                let fd = jacobian_fd(&p, &layout, idx);
                let err = max_abs(&(an - &fd));
                let scale = max_abs(an).max(max_abs(&fd));
                prop_assert!(
                    err <= 1e-6 * scale + 1e-9 * scale_k,
                    "param {idx} of {:?}: |an − fd| = {err:e}, scale {scale:e}", p.to_vec()
                );
            }
            // the contraction equals Σ W ∘ J
            let w = Mat::<f64>::from_fn(k.nrows(), k.ncols(), |i, j| ((i * 3 + j * 5) % 7) as f64 - 3.0);
            let g = ev.contract(w.as_ref());
            for (idx, an) in jac.iter().enumerate() {
                let mut s = 0.0;
                for i in 0..k.nrows() { for j in 0..k.ncols() { s += w[(i, j)] * an[(i, j)]; } }
                prop_assert!((s - g[idx]).abs() <= 1e-12 * (s.abs() + 1.0) * 10.0, "contract {idx}: {s} vs {}", g[idx]);
            }
        }
    }

    #[test]
    fn kyy_is_symmetric_to_the_bit_and_positive_definite(p in params(), t in times()) {
        let d = p.n_outputs();
        let mut tt = t.clone();
        tt.sort_by(f64::total_cmp);
        tt.dedup();
        let layout = Layout::grid(d, &tt).unwrap();
        let noise = NoiseVar::new(vec![1e-4; d]).unwrap();
        let k = kyy(&p, &noise, &layout).unwrap();
        for i in 0..k.nrows() {
            for j in 0..i {
                prop_assert_eq!(k[(i, j)].to_bits(), k[(j, i)].to_bits());
            }
        }
        prop_assert!(Cholesky::new(k.as_ref()).is_ok());
    }

    #[test]
    fn covariance_at_time_zero_is_exactly_zero(p in params(), t in times()) {
        let mut tt = vec![0.0];
        tt.extend(t);
        let k = kff_grid(&p, &tt).unwrap();
        for r in 0..p.n_outputs() {
            for j in 0..k.ncols() {
                prop_assert_eq!(k[(r, j)], 0.0);
                prop_assert_eq!(k[(j, r)], 0.0);
            }
        }
    }

    #[test]
    fn continuous_across_critical_damping(b in 0.3..20.0f64, l in 0.1..5.0f64, t in times(), e in -12.0..-6.0f64) {
        let g = 10f64.powf(e);
        let at = |gap: f64| {
            let p = LfmParams::new(vec![b], vec![damper_for(b, gap)], vec![vec![1.0]], vec![l]).unwrap();
            kff_grid(&p, &t).unwrap()
        };
        let (under, crit, over) = (at(-g), at(0.0), at(g));
        let scale = max_abs(&crit);
        // K is smooth in C: a change of C by ~g·√B moves K by O(g), nothing jumps at g → 0.
        prop_assert!(max_abs(&(&under - &crit)) <= (1e-12 + 10.0 * g) * scale);
        prop_assert!(max_abs(&(&over - &crit)) <= (1e-12 + 10.0 * g) * scale);
    }
}

#[test]
fn continuous_across_the_switch_between_rules() {
    // The Cauchy rule is used for |δ| < 0.3 r with r = min(2/t_max, C/4), the explicit two-root
    // rule above. Scan |δ| across the switch in relative steps of 1e-6, on both sides of
    // critical damping: second differences of a smooth K are ~1e-15 of K, a disagreement
    // between the rules would show as a jump.
    let times = [0.1, 1.0, 2.5, 5.0];
    let b: f64 = 1.0;
    let r = (2.0 / 5.0f64).min(0.25 * 2.0);
    for sign in [1.0, -1.0] {
        let ks: Vec<Mat<f64>> = (-6..=6)
            .map(|k| {
                let delta = 0.3 * r * (1.0 + k as f64 * 1e-6);
                // δ² = a² − B with a = C/2
                let c = 2.0 * (b + sign * delta * delta).sqrt();
                let p = LfmParams::new(vec![b], vec![c], vec![vec![1.0]], vec![1.0]).unwrap();
                kff_grid(&p, &times).unwrap()
            })
            .collect();
        let scale = max_abs(&ks[6]);
        for w in ks.windows(3) {
            let second = max_abs(&(&(&w[0] + &w[2]) - &(&w[1] * 2.0)));
            assert!(
                second <= 1e-13 * scale,
                "sign {sign}: second difference {:e}",
                second / scale
            );
        }
    }
}

#[test]
fn bad_parameters_give_typed_errors() {
    use lfm_kernel::KernelError as LfmError;
    let ok = || (vec![1.0], vec![1.0], vec![vec![1.0]], vec![1.0]);
    let (b, c, s, l) = ok();
    assert!(matches!(
        LfmParams::new(vec![-1.0], c.clone(), s.clone(), l.clone()),
        Err(LfmError::NonPositive { name: "spring", .. })
    ));
    assert!(matches!(
        LfmParams::new(b.clone(), vec![f64::NAN], s.clone(), l.clone()),
        Err(LfmError::NonFinite { name: "damper", .. })
    ));
    assert!(matches!(
        LfmParams::new(b.clone(), c.clone(), vec![vec![1.0, 2.0]], l.clone()),
        Err(LfmError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        LfmParams::new(b.clone(), c.clone(), s.clone(), vec![0.0]),
        Err(LfmError::NonPositive {
            name: "lengthscale",
            ..
        })
    ));
    assert!(matches!(
        LfmParams::new(b.clone(), c.clone(), vec![vec![f64::INFINITY]], l.clone()),
        Err(LfmError::NonFinite {
            name: "sensitivity",
            ..
        })
    ));
    assert!(matches!(
        LfmParams::new(vec![], vec![], vec![], vec![1.0]),
        Err(LfmError::Empty { .. })
    ));
    assert!(matches!(
        NoiseVar::new(vec![0.0]),
        Err(LfmError::NonPositive { .. })
    ));
    let p = LfmParams::new(b, c, s, l).unwrap();
    assert!(matches!(
        lfm_kernel::kff(&p, &[-1.0], &[0], &[1.0], &[0]),
        Err(LfmError::NegativeTime { .. })
    ));
    assert!(matches!(
        lfm_kernel::kff(&p, &[1.0], &[1], &[1.0], &[0]),
        Err(LfmError::OutputOutOfRange { .. })
    ));
    assert!(matches!(
        lfm_kernel::kff(&p, &[f64::NAN], &[0], &[1.0], &[0]),
        Err(LfmError::NonFinite { .. })
    ));
    assert!(matches!(
        lfm_kernel::kff(&p, &[1.0, 2.0], &[0], &[1.0], &[0]),
        Err(LfmError::ShapeMismatch { .. })
    ));
}

#[test]
fn finite_over_the_whole_supported_range() {
    // lengthscales 1e-4 … 1e4, springs and dampers up to 1e4, times up to 1e3
    let times = [0.001, 0.5, 10.0, 300.0, 1000.0];
    for &l in &[1e-4, 1e-2, 1.0, 1e2, 1e4] {
        for &(b, c) in &[
            (1e-2, 1e-2),
            (1.0, 2.0),
            (1e4, 1.0),
            (1e4, 1e4),
            (1.0, 1e4),
            (2.5e7, 1e4),
            (1e4, 200.0),
        ] {
            let p = LfmParams::new(
                vec![b, 1.0],
                vec![c, 0.5],
                vec![vec![1.0], vec![-1.0]],
                vec![l],
            )
            .unwrap();
            let k = kff_grid(&p, &times).unwrap();
            let scale = max_abs(&k);
            for i in 0..k.nrows() {
                for j in 0..k.ncols() {
                    assert!(
                        k[(i, j)].is_finite(),
                        "l={l} B={b} C={c}: K[{i},{j}] = {}",
                        k[(i, j)]
                    );
                }
                // accurate in absolute terms: tiny variances at tiny times are ~t⁴/4
                assert!(
                    k[(i, i)] >= -1e-14 * scale,
                    "l={l} B={b} C={c}: variance {} (max |K| {scale})",
                    k[(i, i)]
                );
            }
        }
    }
}

#[test]
fn stats_objective_gradient_matches_central_differences() {
    use lfm_kernel::gp::stats_objective;
    let d = 2;
    let times: Vec<f64> = (0..6).map(|i| 0.1 + i as f64).collect();
    let layout = Layout::grid(d, &times).unwrap();
    let n = layout.n_rows();
    // a made-up scatter of 3 residual vectors whose first sample is zero
    let r = Mat::<f64>::from_fn(n, 3, |i, j| {
        if i < d {
            0.0
        } else {
            ((i * 7 + j * 3) % 5) as f64 * 0.1 - 0.2
        }
    });
    let scatter = &r * r.transpose();
    let p = LfmParams::new(
        vec![3.0, 1.0],
        vec![1.0, 2.0],
        vec![vec![1.0], vec![0.5]],
        vec![1.3],
    )
    .unwrap();
    let noise = vec![0.01, 0.02];
    for leading in [0, d] {
        let f = |v: &[f64]| {
            let p = LfmParams::from_vec(d, 1, &v[..7]).unwrap();
            let nz = NoiseVar::new(v[7..].to_vec()).unwrap();
            stats_objective(&p, &nz, &layout, 3.0, scatter.as_ref(), leading, 0.0).unwrap()
        };
        let mut v = p.to_vec();
        v.extend(&noise);
        let (_, g) = f(&v);
        for k in 0..v.len() {
            let h = 1e-6 * v[k].abs();
            let mut vp = v.clone();
            let mut vm = v.clone();
            vp[k] += h;
            vm[k] -= h;
            let fd = (f(&vp).0 - f(&vm).0) / (2.0 * h);
            assert!(
                (fd - g[k]).abs() <= 1e-6 * g[k].abs().max(1e-3),
                "leading {leading} param {k}: fd {fd} an {}",
                g[k]
            );
        }
    }
}

/// The nested objective of a window and of shorter segments (leading blocks of it) is the sum
/// of the plain objectives on the window's layout and on each segment's own, shorter layout,
/// value and gradient, in both first-point modes.
#[test]
fn nested_stats_objective_is_the_sum_over_the_segments_layouts() {
    use lfm_kernel::gp::{BlockStats, stats_objective, stats_objective_nested};
    let d = 2;
    let times: Vec<f64> = (0..7).map(|i| 0.1 + 0.8 * i as f64).collect();
    let residuals = |frames: usize, cols: usize, seed: usize| {
        Mat::<f64>::from_fn(frames * d, cols, |i, j| {
            if i < d {
                0.0
            } else {
                (((i + seed) * 7 + j * 3) % 5) as f64 * 0.1 - 0.2
            }
        })
    };
    let full = residuals(times.len(), 3, 0);
    let short = [(2, residuals(2, 2, 1)), (5, residuals(5, 4, 2))];
    let blocks: Vec<BlockStats> = short
        .iter()
        .map(|(frames, r)| BlockStats {
            rows: frames * d,
            weight: r.ncols() as f64,
            scatter: r * r.transpose(),
        })
        .collect();
    let p = LfmParams::new(
        vec![3.0, 1.0],
        vec![1.0, 2.0],
        vec![vec![1.0], vec![0.5]],
        vec![1.3],
    )
    .unwrap();
    let nz = NoiseVar::new(vec![0.01, 0.02]).unwrap();
    let layout = Layout::grid(d, &times).unwrap();
    let scatter = &full * full.transpose();
    for leading in [0, d] {
        let (value, grad) = stats_objective_nested(
            &p,
            &nz,
            &layout,
            3.0,
            scatter.as_ref(),
            &blocks,
            leading,
            0.0,
        )
        .unwrap();
        let (mut want, mut want_grad) =
            stats_objective(&p, &nz, &layout, 3.0, scatter.as_ref(), leading, 0.0).unwrap();
        for ((frames, _), b) in short.iter().zip(&blocks) {
            let lo = Layout::grid(d, &times[..*frames]).unwrap();
            let (v, g) =
                stats_objective(&p, &nz, &lo, b.weight, b.scatter.as_ref(), leading, 0.0).unwrap();
            want += v;
            for (a, x) in want_grad.iter_mut().zip(&g) {
                *a += x;
            }
        }
        assert!(
            (value - want).abs() < 1e-12 * want.abs(),
            "{leading}: {value} {want}"
        );
        for (k, (a, b)) in grad.iter().zip(&want_grad).enumerate() {
            assert!(
                (a - b).abs() < 1e-10 * b.abs().max(1e-3),
                "leading {leading} param {k}: {a} {b}"
            );
        }
    }
}

#[test]
fn gradient_is_accurate_at_tiny_times_next_to_ordinary_ones() {
    // Found by proptest with times {0.05} alone (|K| ~ 1e-6, where only absolute accuracy holds);
    // with an ordinary time beside it the gradient check holds at every entry's scale.
    let p = LfmParams::new(
        vec![0.3327620849398982],
        vec![1.1244980759305963],
        vec![vec![0.817098077480229]],
        vec![3.436527180114786],
    )
    .unwrap();
    let layout = Layout::grid(1, &[0.05, 1.0]).unwrap();
    let ev = KernelEval::new(&p, &layout, true).unwrap();
    let scale_k = max_abs(&ev.matrix());
    for (idx, an) in ev.jacobian().iter().enumerate() {
        let fd = jacobian_fd(&p, &layout, idx);
        let err = max_abs(&(an - &fd));
        let scale = max_abs(an).max(max_abs(&fd));
        assert!(
            err <= 1e-6 * scale + 1e-9 * scale_k,
            "param {idx}: {err:e} vs {scale:e}"
        );
    }
}
