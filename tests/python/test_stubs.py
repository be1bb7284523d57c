"""The shipped type stubs (hmmlfm/__init__.pyi, py.typed) agree with the runtime module
(mypy's stubtest) and the documented signatures (crates/py/README.md)."""

import importlib.util
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import hmmlfm


def test_the_package_ships_stubs_and_py_typed():
    pkg = Path(hmmlfm.__file__).parent
    assert (pkg / "py.typed").is_file()
    assert (pkg / "__init__.pyi").is_file()


def test_signatures_are_those_of_the_spec():
    sig = lambda f: str(inspect.signature(f))  # noqa: E731
    assert sig(hmmlfm.HmmLfm) == (
        "(n_states=None, n_forces=1, segment_len=20, times=(0.1, 5.1), first_point='condition', "
        "scale='max-abs', n_init=None, max_iter=100, tol=1e-06, seed=None, outputs=None, "
        "fix=None, tie=None, prior='default', repair_share=0.25, split_trials=1, "
        "learn_start=True, max_init=None, screen_iter=3, n_components=None)")
    assert sig(hmmlfm.lfm_covariance) == "(spring, damper, sensitivity, lengthscale, t, tp=None)"
    assert sig(hmmlfm.classify) == "(models, Ys, class_prior=None)"
    assert sig(hmmlfm.read_amc) == (
        "(path, joints=None, asf=None, resample=None, amc_rate=120.0, skip_frames=0)")
    assert sig(hmmlfm.read_csv) == "(path, columns=None, resample=None, skip_frames=0)"
    assert sig(hmmlfm.select) == (
        "(Ys, states=range(2, 7), forces=1, folds=None, criterion='heldout', executor=None, "
        "lengths=None, **settings)")
    m = hmmlfm.HmmLfm
    assert sig(m.fit) == "(self, /, X, lengths=None, callback=None)"
    assert sig(m.predict) == sig(m.predict_proba) == sig(m.score_samples) == "(self, /, X, lengths=None)"
    assert sig(m.decode) == "(self, /, X, lengths=None, algorithm='viterbi')"
    assert sig(m.segment) == sig(m.posteriors) == "(self, /, Y)"
    assert sig(m.score) == "(self, /, Y, lengths=None)"
    assert sig(m.sample) == "(self, /, n_segments, seed=None)"
    assert sig(m.predict_outputs) == "(self, /, Y, missing=None)"
    assert sig(m.covariance) == "(self, /, state, conditional=False, correlation=False)"
    assert sig(m.from_json) == "(s)" and sig(m.load) == "(path)"  # classmethods
    assert sig(m.save) == "(self, /, path)"
    assert m.from_json.__self__ is m and m.load.__self__ is m  # bound to the class


def test_stubtest_agrees_with_the_runtime(tmp_path):
    if importlib.util.find_spec("mypy") is None:
        pytest.skip("mypy is not installed (scripts/test-python installs it)")
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "hmmlfm"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
