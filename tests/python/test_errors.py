"""Bad inputs raise hmmlfm.HmmLfmError (a ValueError) with a message naming the argument and
what was expected; nothing crashes the interpreter."""

import subprocess
import sys

import numpy as np
import pytest

import hmmlfm

Error = hmmlfm.HmmLfmError


def test_the_error_is_a_value_error():
    assert issubclass(Error, ValueError)
    assert Error.__module__ == "hmmlfm" and Error.__name__ == "HmmLfmError"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_states": 0}, "invalid option n_states = 0: expected a whole number >= 1"),
        ({"n_states": -2}, "n_states must be a non-negative integer, got -2"),
        ({"n_states": "3"}, "n_states must be a non-negative integer, got '3' (str)"),
        ({"n_states": 2.5}, "n_states must be a non-negative integer, got 2.5 (float)"),
        ({"n_states": True}, "n_states must be a non-negative integer"),
        ({"n_states": 3, "n_forces": 0}, "invalid option n_forces = 0: expected a whole number >= 1"),
        ({"n_states": 3, "segment_len": 1}, "invalid option segment_len = 1: expected a whole number >= 2"),
        ({"n_states": 3, "times": (5.1, 0.1)}, "invalid option times = 5.1:0.1: expected FIRST:LAST with 0 <= FIRST < LAST"),
        ({"n_states": 3, "times": (-1.0, 1.0)}, "invalid option times = -1:1"),
        ({"n_states": 3, "times": (0.1, 2.0, 3.0)}, "times must be a pair (first, last)"),
        ({"n_states": 3, "times": "0.1:5.1"}, "times must be a pair (first, last)"),
        ({"n_states": 3, "first_point": "first"}, 'first_point must be "condition" or "joint"'),
        ({"n_states": 3, "first_point": 1}, "first_point must be a str"),
        ({"n_states": 3, "scale": "max"}, 'scale must be "max-abs", "none" or a positive'),
        ({"n_states": 3, "scale": 0.0}, "invalid option scale = 0: expected max-abs, none or a positive"),
        ({"n_states": 3, "scale": -1}, "invalid option scale = -1: expected max-abs, none or a positive"),
        ({"n_states": 3, "scale": float("nan")}, "scale must be"),
        ({"n_states": 3, "n_init": 0}, "invalid option n_init = 0: expected a whole number >= 1"),
        ({"n_states": 3, "max_iter": -1}, "max_iter must be a non-negative integer, got -1"),
        ({"n_states": 3, "tol": -1e-3}, "invalid option tol = -0.001: expected a finite number >= 0"),
        ({"n_states": 3, "tol": "small"}, "tol must be a finite real number"),
        ({"n_states": 3, "seed": -1}, "seed must be a non-negative integer, got -1"),
        ({"n_states": 3, "seed": 2**64}, "seed must be a non-negative integer"),
        ({"n_states": 3, "outputs": "y0"}, "outputs must be a list of str"),
        ({"n_states": 3, "outputs": ["a", 1]}, "outputs[1] must be a str, got int"),
        ({"n_states": 3, "outputs": []}, "outputs must not be empty"),
    ],
)
def test_bad_constructor_arguments(kwargs, message):
    with pytest.raises(Error) as e:
        hmmlfm.HmmLfm(**kwargs)
    assert message in str(e.value)


def test_constructor_accepts_numpy_scalars_and_defaults():
    m = hmmlfm.HmmLfm(np.int64(2), n_forces=np.int32(1), tol=np.float32(1e-3), seed=np.uint8(4),
                      times=np.array([0.0, 1.0]), scale=2)
    assert m.n_states == 2
    assert repr(hmmlfm.HmmLfm(3)) == repr(hmmlfm.HmmLfm(3, n_init=None, seed=None))


def good(t=40, d=4):
    return np.cumsum(np.random.default_rng(0).normal(size=(t, d)), axis=0) * 0.01


@pytest.mark.parametrize(
    "y, message",
    [
        (np.zeros(40), "Y must be a 2-D array of real numbers of shape (T, D), got a 1-D array "
                       "of shape (40,) (for a single output, pass Y.reshape(-1, 1))"),
        (np.zeros((2, 40, 4)), "Y must be a 2-D array of real numbers of shape (T, D), got a "
                               "3-D array of shape (2, 40, 4)"),
        (np.zeros((40, 3)), "Y has 3 columns (outputs), expected 4 (the model's outputs y0, y1, "
                            "y2, y3)"),
        (np.zeros((40, 0)), "Y has shape (40, 0)"),
        (np.zeros((10, 4)), "Y has 10 frames (rows), fewer than one segment of 20 frames"),
        (np.zeros((0, 4)), "Y has 0 frames (rows), fewer than one segment of 20 frames"),
        (np.full((40, 4), np.inf), "Y must contain finite numbers or NaN (a missing value), found "
                                   "inf at row 0, column 0"),
        (np.where(np.eye(40, 4) > 0, -np.inf, 0.0), "found -inf at row 0, column 0"),
        ("abc", "Y must be a 2-D array of real numbers of shape (T, D), got str"),
        (None, "Y must be a 2-D array of real numbers of shape (T, D), got NoneType"),
        ({"a": 1}, "Y must be a 2-D array of real numbers of shape (T, D), got dict of dtype"),
        ([["a"] * 4] * 40, "got list of dtype <U1 and shape (40, 4)"),
        (np.zeros((40, 4), dtype=complex), "got ndarray of dtype complex128"),
        (np.zeros((40, 4), dtype=bool), "got ndarray of dtype bool"),
        ([[1.0, 2.0], [3.0]], "Y must be a 2-D array of real numbers of shape (T, D); a list "
                              "cannot be converted"),
        (object(), "Y must be a 2-D array of real numbers of shape (T, D), got object of dtype "
                   "object"),
    ],
)
def test_bad_trajectories(thesis_model, y, message):
    for method in (thesis_model.segment, thesis_model.posteriors, thesis_model.score):
        with pytest.raises(Error) as e:
            method(y)
        assert message in str(e.value), method.__name__


def test_infinity_position_is_reported(thesis_model):
    y = good()
    y[17, 2] = np.inf
    with pytest.raises(Error, match="found inf at row 17, column 2"):
        thesis_model.score(y)


@pytest.mark.parametrize(
    "data, message",
    [
        ([], "X is empty: expected a (T, D) array or a list of them"),
        (3, "X must be a 2-D array of real numbers"),
        ("abc", "X must be a 2-D array of real numbers"),
        ([good(), good(40, 3)], "X[1] has 3 columns (outputs), expected 4 (like X[0])"),
        ([good(), good(12)], "X[1] has 12 frames (rows), fewer than one segment of 20 frames"),
        ([good(), np.full((40, 4), np.inf)], "X[1] must contain finite numbers or NaN"),
        ([np.where(np.arange(4) == 2, np.nan, good())], "output y2 has no observed value in any "
                                                        "trajectory"),
        ([good(), "x"], "X[1] must be a 2-D array of real numbers"),
        ([np.zeros((40, 4))], "zero variance"),
    ],
)
def test_bad_training_data(data, message):
    with pytest.raises(Error) as e:
        hmmlfm.HmmLfm(2, n_init=1, max_iter=1).fit(data)
    assert message in str(e.value)


def test_bad_fit_settings_surface_at_fit():
    with pytest.raises(Error, match="outputs names 2 columns but the arrays have 4"):
        hmmlfm.HmmLfm(2, outputs=["a", "b"]).fit([good()])
    with pytest.raises(Error, match="callback must be callable or None, got int"):
        hmmlfm.HmmLfm(2).fit([good()], callback=3)


def test_bad_sample_arguments(thesis_model):
    for n, message in [(0, "n_segments must be an integer >= 1, got 0"),
                       (-1, "n_segments must be an integer >= 1, got -1"),
                       ("2", "n_segments must be an integer >= 1, got '2' (str)"),
                       (2.0, "n_segments must be an integer >= 1, got 2.0 (float)")]:
        with pytest.raises(Error) as e:
            thesis_model.sample(n)
        assert message in str(e.value)
    with pytest.raises(Error, match="seed must be a non-negative integer"):
        thesis_model.sample(2, seed=-5)


def test_bad_paths(thesis_model, tmp_path):
    with pytest.raises(Error, match="path must be a str or os.PathLike, got int"):
        thesis_model.save(3)
    with pytest.raises(Error, match="path must be a str or os.PathLike, got NoneType"):
        hmmlfm.HmmLfm.load(None)
    with pytest.raises(IsADirectoryError):
        hmmlfm.HmmLfm.load(tmp_path)


def test_a_barrage_of_bad_calls_does_not_crash_the_interpreter():
    code = r"""
import json, numpy as np, hmmlfm
bad = [None, "x", 1, 1.5, [], [[]], {}, np.zeros(0), np.zeros((0, 0)), np.zeros((3, 3, 3)),
       np.full((40, 4), np.nan), [[1, 2], [3]], object(), np.zeros((40, 4), dtype=object),
       np.zeros((10**2, 10**2)), -1, 2**70, float("inf"), b"bytes"]
m = hmmlfm.HmmLfm(2, n_init=1, max_iter=1)
fitted = hmmlfm.HmmLfm(2, n_init=1, max_iter=1)
fitted.fit([np.cumsum(np.random.default_rng(1).normal(size=(60, 2)), axis=0)])
n = 0
for b in bad:
    calls = [lambda: hmmlfm.HmmLfm(b), lambda: m.fit(b), lambda: m.fit([b]),
             lambda: fitted.segment(b), lambda: fitted.score(b), lambda: fitted.posteriors(b),
             lambda: fitted.sample(b), lambda: fitted.sample(2, seed=b),
             lambda: hmmlfm.HmmLfm.from_json(b), lambda: fitted.__setstate__(b),
             lambda: hmmlfm.lfm_covariance(b, b, b, b, b),
             lambda: hmmlfm.lfm_covariance([1.0], [1.0], [[1.0]], [1.0], b)]
    for c in calls:
        try:
            c()
        except (hmmlfm.HmmLfmError, TypeError, OSError):
            n += 1
print("ok", n)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"exit {r.returncode}\nstdout: {r.stdout}\nstderr: {r.stderr}"
    assert r.stdout.startswith("ok"), r.stdout
    assert "panicked" not in r.stderr, r.stderr
