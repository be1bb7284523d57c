"""hmmlfm.lfm_covariance against the shared reference matrices (the shared reference data): the
high-precision quadrature cases and the original code's matrices (their quadrature truth)."""

import json

import numpy as np
import pytest

import hmmlfm

TOL = 1e-12


def num(x):
    return float(x) if not isinstance(x, str) else float(x.replace("inf", "Infinity"))


def mat(v):
    return np.array([[num(x) for x in row] for row in v], dtype=float)


def kff_at_points(p, t, ot, tp, otp):
    """K_ff between the points (t[i], ot[i]) and (tp[j], otp[j]): the grid of every output at
    the distinct times, then the requested rows and columns."""
    d = len(p["spring"])
    ut = sorted(set(t))
    utp = sorted(set(tp))
    args = (p["spring"], p["damper"], p["sensitivity"], p["lengthscale"])
    full = hmmlfm.lfm_covariance(*args, ut) if ut == utp else hmmlfm.lfm_covariance(*args, ut, utp)
    rows = [ut.index(ti) * d + o for ti, o in zip(t, ot)]
    cols = [utp.index(ti) * d + o for ti, o in zip(tp, otp)]
    return full[np.ix_(rows, cols)]


def rel_err(k, truth):
    return np.max(np.abs(k - truth)) / np.max(np.abs(truth))


def quadrature_files(shared):
    files = sorted((shared / "vectors/kernel/quadrature").glob("c*.json"))
    assert len(files) >= 14, "expected the 14 shared quadrature cases"
    return files


def test_every_quadrature_case(shared):
    worst = 0.0
    for f in quadrature_files(shared):
        case = json.loads(f.read_text())
        k = kff_at_points(
            case["params"], case["t"], case["outputs_t"], case["tp"], case["outputs_tp"]
        )
        truth = mat(case["K"])
        assert k.shape == truth.shape, f.name
        err = rel_err(k, truth)
        worst = max(worst, err)
        assert err <= TOL, f"{f.name}: max|K - K_true| / max|K_true| = {err:.2e}"
    print(f"quadrature cases: worst relative error {worst:.2e}")


def test_every_reference_matrix(shared):
    files = sorted((shared / "vectors/kernel/reference").glob("K*.json"))
    assert len(files) >= 11, "expected the shared reference matrices"
    worst = 0.0
    for f in files:
        case = json.loads(f.read_text())
        p = case["params"]
        times = [num(x) for x in case["times"]]
        k = hmmlfm.lfm_covariance(
            p["spring"], p["damper"], p["sensitivity"], p["lengthscale"], times
        )
        truth = mat(case["Kff_quadrature"])
        d = len(p["spring"])
        assert k.shape == (len(times) * d, len(times) * d)
        err = rel_err(k, truth)
        worst = max(worst, err)
        assert err <= TOL, f"{f.name}: relative error {err:.2e} against the quadrature"
        # symmetric to the last bit (tp=None), finite everywhere (K10 is exactly critical)
        assert np.array_equal(k, k.T), f.name
        assert np.all(np.isfinite(k)), f.name
    print(f"reference matrices: worst relative error {worst:.2e}")


def test_layout_is_time_major_interleaved():
    spring, damper = [3.0, 1.0], [1.0, 2.0]  # output 1 critically damped
    sens, ls = [[1.0], [0.5]], [1.5]
    t = [0.0, 0.5, 1.0, 2.0]
    k = hmmlfm.lfm_covariance(spring, damper, sens, ls, t)
    assert k.shape == (8, 8) and k.dtype == np.float64
    # K(0, ·) = 0 exactly: rows 0 and 1 are the two outputs at t = 0
    assert np.all(k[:2] == 0.0) and np.all(k[:, :2] == 0.0)
    # each output alone (D = 1) gives the matching sub-block
    for d in range(2):
        kd = hmmlfm.lfm_covariance([spring[d]], [damper[d]], [sens[d]], ls, t)
        np.testing.assert_allclose(k[d::2, d::2], kd, rtol=1e-14, atol=0)
    # the cross-covariance with other times equals the corresponding block
    tp = [0.5, 2.0, 3.0]
    kc = hmmlfm.lfm_covariance(spring, damper, sens, ls, t, tp)
    assert kc.shape == (8, 6)
    big = hmmlfm.lfm_covariance(spring, damper, sens, ls, t + [3.0])  # times 0 … 4
    expected = big[:8][:, [2, 3, 6, 7, 8, 9]]  # tp = times 1, 3 and 4
    np.testing.assert_allclose(kc, expected, rtol=1e-13, atol=1e-16 * np.abs(big).max())


def test_accepts_array_likes():
    t = np.linspace(0.1, 5.1, 20)
    ref = hmmlfm.lfm_covariance([1.0, 4.0], [0.5, 5.0], [[1.0], [-0.3]], [1.2], t)
    same = [
        hmmlfm.lfm_covariance(
            np.array([1, 4]), (0.5, 5.0), np.array([[1.0], [-0.3]]), [1.2], t.tolist()
        ),
        # non-contiguous views
        hmmlfm.lfm_covariance(
            [1.0, 4.0], [0.5, 5.0], np.array([[1.0, 9.0], [-0.3, 9.0]])[:, :1], [1.2],
            np.repeat(t, 2)[::2],
        ),
        hmmlfm.lfm_covariance([1.0, 4.0], [0.5, 5.0], [[1.0], [-0.3]], [1.2], t, None),
    ]
    for k in same:
        np.testing.assert_array_equal(k, ref)
    # float32 inputs are converted to float64 (values as rounded to float32)
    t32 = t.astype(np.float32)
    k32 = hmmlfm.lfm_covariance([1.0, 4.0], [0.5, 5.0], [[1.0], [-0.3]], [1.2], t32)
    k64 = hmmlfm.lfm_covariance(
        [1.0, 4.0], [0.5, 5.0], [[1.0], [-0.3]], [1.2], t32.astype(np.float64)
    )
    assert k32.dtype == np.float64
    np.testing.assert_array_equal(k32, k64)


@pytest.mark.parametrize(
    "args, message",
    [
        (([-1.0], [1.0], [[1.0]], [1.0], [0.0, 1.0]), "spring[0] must be positive"),
        (([1.0], [np.nan], [[1.0]], [1.0], [0.0, 1.0]), "damper must contain finite"),
        (([1.0, 2.0], [1.0], [[1.0], [1.0]], [1.0], [0.0, 1.0]), "damper has shape (1,)"),
        (([1.0], [1.0], [1.0], [1.0], [0.0, 1.0]), "sensitivity must be a 2-D array"),
        (([1.0], [1.0], [[1.0, 2.0]], [1.0], [0.0, 1.0]), "sensitivity has shape (1, 2)"),
        (([1.0], [1.0], [[1.0]], [0.0], [0.0, 1.0]), "lengthscale[0] must be positive"),
        (([1.0], [1.0], [[1.0]], [1.0], [0.0, -1.0]), "t[1] = -1 is negative"),
        (([1.0], [1.0], [[1.0]], [1.0], [[0.0, 1.0]]), "t must be a 1-D array"),
        (([1.0], [1.0], [[1.0]], [1.0], "0 1"), "t must be a 1-D array of real numbers"),
        (([1.0], [1.0], [[1.0]], [1.0], [0.0, 1.0], [np.inf]), "tp must contain finite"),
        (([1.0], [1.0], [[1.0]], [1.0], [1j]), "dtype complex128"),
    ],
)
def test_bad_inputs_raise_hmmlfm_error(args, message):
    with pytest.raises(hmmlfm.HmmLfmError) as e:
        hmmlfm.lfm_covariance(*args)
    assert message in str(e.value)
