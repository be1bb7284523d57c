"""Variable-length segments from Python (docs/model.md, *Variable-length segments*):
``segment_len=(min, max)`` fits durations per state; ``segmentation`` gives the boundaries and
the command line reads the same model."""

import json
import subprocess

import numpy as np
import pytest

import hmmlfm
from test_io import _cli_or_skip


def test_variable_length_restarts_are_screened(fitted):
    """With several restarts, the best two at their first evaluation run ``screen_iter`` EM
    iterations; only the better of them goes on."""
    _, test = fitted
    kw = dict(segment_len=(6, 12), times=(0.1, 3.0), n_init=3, max_iter=4, tol=1e-12, seed=0)
    calls = []
    r = hmmlfm.HmmLfm(3, screen_iter=1, **kw).fit(test, callback=calls.append).fit_report_
    kept = r["restart"]
    terms = [x["termination"] for x in r["restarts"]]
    assert terms[kept] == "max-iter" and r["restarts"][kept]["iterations"] == 4
    assert sorted(terms[:kept] + terms[kept + 1:]) == ["screened", "screened"]
    # the one that went on had the highest objective after its screening iteration
    after_one = {c["restart"]: c["objective"] for c in calls
                 if c["stage"] == "em" and c["iteration"] == 1}
    assert max(after_one, key=after_one.get) == kept
    assert len(after_one) == 2
    assert sorted(x["iterations"] for x in r["restarts"]) == [0, 1, 4]
    full = hmmlfm.HmmLfm(3, screen_iter=4, **kw).fit(test).fit_report_
    assert [x["termination"] for x in full["restarts"]] == ["max-iter"] * 3
    assert full["restarts"][kept]["objective"] == r["restarts"][kept]["objective"]


def test_a_variable_length_fit_segments_with_boundaries(fitted, tmp_path):
    _, test = fitted
    m = hmmlfm.HmmLfm(3, segment_len=(6, 12), times=(0.1, 3.0), n_init=1, max_iter=5, seed=0)
    assert m.segment_len == (6, 12)
    assert "segment_len=(6, 12)" in repr(m)
    calls = []
    m.fit(test, callback=calls.append)
    # the restart begins with its fixed-length start on 6-frame segments, then EM
    stages = [c["stage"] for c in calls]
    assert stages[0] == "fixed_start" and stages[-1] == "em"
    assert stages == sorted(stages, key=lambda s: s != "fixed_start")
    # accelerated EM: each restart counts its accepted extrapolations (at most one per two
    # iterations); the objective never decreases
    (restart,) = m.fit_report_["restarts"]
    assert 0 <= restart["extrapolations"] <= restart["iterations"] // 2
    assert np.all(np.diff(m.fit_report_["objective_history"]) >= -1e-8 * abs(restart["objective"]))
    assert m.segment_len == (6, 12)
    d = m.durations
    assert (d["min"], d["max"]) == (6, 12)
    assert d["pmf"].shape == (3, 7)
    assert np.allclose(d["pmf"].sum(axis=1), 1.0)
    seg = m.segmentation(test[0])
    starts, ends = seg["start_frames"], seg["end_frames"]
    assert starts[0] == 0 and ends[-1] == len(test[0]) - 1
    assert np.all(starts[1:] == ends[:-1])
    assert np.all((ends - starts + 1 >= 6) & (ends - starts + 1 <= 12))
    assert np.array_equal(seg["states"], m.segment(test[0]))
    # hmmlearn-style labels follow the boundaries
    _, labels = m.decode(test[0])
    assert len(labels) == len(test[0])
    assert labels[starts[1] + 1] == seg["states"][1]
    assert np.isfinite(m.score(test[0]))
    # predictions follow the segmentation and stay near the observed values they condition on
    p = m.predict_outputs(test[0])
    assert np.array_equal(p["segment_starts"], starts)
    assert np.array_equal(p["segment_states"], seg["states"])
    assert p["mean"].shape == (ends[-1] + 1, test[0].shape[1])
    f = ends[-1] + 1
    # (5 sd: of these ~800 values a correct model puts one beyond 4 sd one time in twenty; a
    # prediction that ignored what it conditions on would miss by tens of sd)
    assert np.all(np.abs(p["mean"] - test[0][:f]) <= 5 * p["sd"])
    assert np.array_equal(p["states"][starts], seg["states"])
    # missing values: NaN is missing, here as with fixed lengths
    holed = test[0].copy()
    holed[::5, 1] = np.nan
    assert np.isfinite(m.score(holed))
    assert m.segmentation(holed)["end_frames"][-1] == ends[-1]
    q = m.predict_outputs(holed, missing=[0])
    assert q["mean"].shape[1] == p["mean"].shape[1] and np.all(np.isfinite(q["sd"]))
    # the model file carries the durations; the command line segments the same way
    path = tmp_path / "m.json"
    m.save(path)
    again = hmmlfm.HmmLfm.load(path)
    assert again.score(test[0]) == m.score(test[0])
    exe = _cli_or_skip("segment")
    data = tmp_path / "y.csv"
    np.savetxt(data, test[0], delimiter=",", header=",".join(m.outputs), comments="")
    r = subprocess.run([str(exe), "segment", str(path), str(data), "--format", "json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    cli = json.loads(r.stdout)["sequences"][0]
    assert cli["start_frames"] == starts.tolist() and cli["end_frames"] == ends.tolist()


def test_bad_segment_lengths_are_named():
    with pytest.raises(hmmlfm.HmmLfmError, match="segment_len must be an int S or a pair"):
        hmmlfm.HmmLfm(2, segment_len=(5, 6, 7))
    with pytest.raises(hmmlfm.HmmLfmError, match="segment_len"):
        hmmlfm.HmmLfm(2, segment_len=(12, 6)).fit(np.random.default_rng(0).normal(size=(40, 2)))
