"""Missing values (docs/model.md, *Missing values*): NaN in an array is a missing value for
every method, as an empty or NaN cell is for the command line, with the same numbers."""

import csv
import subprocess

import numpy as np
import pytest

import hmmlfm
from test_io import _cli_or_skip


def holed(y, share, seed):
    """`y` with a share of its values replaced by NaN, seeded."""
    y = np.array(y, dtype=float)
    y[np.random.default_rng(seed).random(y.shape) < share] = np.nan
    return y


def test_nan_values_are_missing_in_every_method(fitted):
    model, test = fitted
    y = holed(test[0], 0.1, 0)
    assert np.isnan(y).any()
    score = model.score(y)
    assert np.isfinite(score)
    details = model.score_details(y)
    # every observed value of the frames scored (the first frame's under the learned start),
    # except, for an output missing in the first frame, its first value: the differences
    # from it are what the first segment observes (docs/model.md, *Missing values*)
    observed = int(np.sum(~np.isnan(y[: details["n_frames"]])))
    assert details["n_values"] == observed - int(np.isnan(y[0]).sum())
    assert np.all(np.isfinite(model.posteriors(y)))
    states = model.segment(y)
    assert len(states) == details["n_segments"]
    p = model.predict_outputs(y)
    assert np.all(np.isfinite(p["mean"])) and np.all(p["sd"] > 0)
    # an observed value is inside its own predictive band, and so are most missing ones
    frames = p["mean"].shape[0]
    truth, seen = np.asarray(test[0])[:frames], y[:frames]
    inside = np.abs(truth - p["mean"]) <= 2 * p["sd"]
    assert inside[~np.isnan(seen)].mean() > 0.9
    assert inside[np.isnan(seen)].mean() > 0.8
    # the same model's path on the holed data mostly agrees with the complete data's
    agree = np.mean([np.mean(model.segment(holed(t, 0.1, i)) == model.segment(t))
                     for i, t in enumerate(test)])
    assert agree >= 0.9, agree


def test_a_fit_on_holed_data_reports_its_missing_values(fitted):
    _, test = fitted
    data = [holed(t, 0.1, i) for i, t in enumerate(test)]
    m = hmmlfm.HmmLfm(3, n_init=1, max_iter=5, seed=0).fit(data)
    report = m.fit_report_
    assert report["n_missing"] == sum(int(np.isnan(d).sum()) for d in data)
    assert m.fit_info["n_missing"] == report["n_missing"]
    assert all(np.isfinite(report["history"]))


def test_a_holed_csv_scores_as_the_command_line_scores_it(fitted, tmp_path):
    exe = _cli_or_skip("score")
    model, test = fitted
    y = holed(test[1], 0.1, 5)
    path = tmp_path / "holed.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(model.outputs)
        for row in y:
            w.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
    read = hmmlfm.read_csv(path)
    assert np.array_equal(np.isnan(read["Y"][0]), np.isnan(y))
    model_path = tmp_path / "model.json"
    model.save(model_path)
    r = subprocess.run([str(exe), "score", str(model_path), str(path)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "missing value" in r.stderr
    row = next(csv.DictReader(r.stdout.splitlines()))
    assert float(row["log_likelihood"]) == pytest.approx(model.score(y), rel=1e-9)
