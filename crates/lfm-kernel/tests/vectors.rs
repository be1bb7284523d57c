//! The kernel against every reference matrix in `shared/vectors/kernel/` and against the
//! project's own high-precision fixtures in `tests/fixtures/`.

#![allow(clippy::print_stderr, clippy::needless_range_loop)]

mod common;

use common::*;
use lfm_kernel::{Cholesky, LfmParams, NoiseVar, kff, kff_grid, kyy_grid};

const TOL: f64 = 1e-12;

fn check_quadrature_case(path: &std::path::Path) -> f64 {
    let case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json");
    let params = params_of(&case["params"]);
    let k = kff(
        &params,
        &vec_f(&case["t"]),
        &vec_u(&case["outputs_t"]),
        &vec_f(&case["tp"]),
        &vec_u(&case["outputs_tp"]),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let truth = mat_f(&case["K"]);
    let err = rel_err(&k, &truth);
    // Where the fixture itself is less accurate than TOL, its stated accuracy is the bound.
    let max = truth.iter().flatten().fold(0.0_f64, |m, &x| m.max(x.abs()));
    let stated = case.get("abs_accuracy").map(num).unwrap_or(0.0) / max;
    // every regime, including strongly over-damped and lightly damped outputs (a root sum
    // |z + z'| ≪ 1/t_max, where the closed form alone would lose 1e-16/(|z + z'| t_max))
    let bound = TOL.max(4.0 * stated);
    eprintln!(
        "{:<48} max|K−K_true|/max|K_true| = {err:.2e} (bound {bound:.0e})",
        path.display()
    );
    assert!(
        err <= bound,
        "{}: relative error {err:e} > {bound:e}",
        path.display()
    );
    err
}

#[test]
fn matches_every_shared_quadrature_case() {
    let Some(shared) = shared_dir() else { return };
    let files = json_files(&shared.join("vectors/kernel/quadrature"));
    assert!(files.len() >= 14, "expected the 14 shared quadrature cases");
    for f in files {
        check_quadrature_case(&f);
    }
}

#[test]
fn matches_every_own_high_precision_fixture() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let files = json_files(&dir);
    assert!(!files.is_empty(), "no fixtures in {}", dir.display());
    for f in files {
        check_quadrature_case(&f);
    }
}

#[test]
fn matches_every_shared_reference_matrix() {
    let Some(shared) = shared_dir() else { return };
    let files = json_files(&shared.join("vectors/kernel/reference"));
    assert!(files.len() >= 11, "expected the shared reference matrices");
    for path in files {
        let case: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
        let p = &case["params"];
        let params = params_of(p);
        let times = vec_f(&case["times"]);
        let k = kff_grid(&params, &times).expect("kff");
        // The truth is the independent quadrature; the original's matrix is wrong near and at
        // critical damping, so it is only compared where it agrees with the quadrature.
        let quad = mat_f(&case["Kff_quadrature"]);
        let err = rel_err(&k, &quad);
        let self_conv = num(&case["quadrature"]["self_convergence_rel_to_max"]);
        let bound = TOL.max(4.0 * self_conv);
        eprintln!(
            "{:<48} vs quadrature {err:.2e} (bound {bound:.0e})",
            path.display()
        );
        assert!(err <= bound, "{}: {err:e}", path.display());

        let noise = NoiseVar::new(vec_f(&p["noise_var"])).expect("noise");
        let kyy = kyy_grid(&params, &noise, &times).expect("kyy");
        let kyy_ref = mat_f(&case["Kyy"]);
        let kff_ref = mat_f(&case["Kff"]);
        let ref_ok =
            kff_ref.iter().flatten().all(|x| x.is_finite()) && rel_err(&k, &kff_ref) < 1e-11;
        if ref_ok {
            let e = rel_err(&kyy, &kyy_ref);
            assert!(e < 1e-11, "{}: K_yy vs original {e:e}", path.display());
        }
        // symmetric to the bit and positive definite
        let n = kyy.nrows();
        for i in 0..n {
            for j in 0..i {
                assert_eq!(kyy[(i, j)].to_bits(), kyy[(j, i)].to_bits());
            }
        }
        Cholesky::new(kyy.as_ref()).expect("K_yy is positive definite");
    }
}

#[test]
fn the_original_returns_nan_at_critical_damping_and_we_do_not() {
    let Some(shared) = shared_dir() else { return };
    let path = shared.join("vectors/kernel/reference/K10_D1Q1_critical_exact.json");
    let case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json");
    let kff_ref = mat_f(&case["Kff"]);
    assert!(
        kff_ref.iter().flatten().any(|x| x.is_nan()),
        "fixture documents the original's NaN"
    );
    let params: LfmParams = params_of(&case["params"]);
    let k = kff_grid(&params, &vec_f(&case["times"])).expect("kff");
    assert!((0..k.nrows()).all(|i| (0..k.ncols()).all(|j| k[(i, j)].is_finite())));
}
