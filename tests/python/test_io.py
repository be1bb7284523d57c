"""The model JSON (docs/format.md): Python round trips (to_json/from_json, save/load, pickle) and
the round trip with the command line (a model saved from Python is segmented by
``hmmlfm segment`` with the same states, and a model fitted by ``hmmlfm fit`` loads in
Python)."""

import copy
import csv
import json
import os
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest

import hmmlfm
from conftest import REPO


def test_json_round_trip_is_identical(fitted):
    model, test = fitted
    text = model.to_json()
    doc = json.loads(text)
    assert doc["format"] == "hmmlfm-model"
    assert doc["fit"]["termination"] in ("converged", "max-iter")
    assert doc["version"] == 2 and doc["fit"]["units"] == "data"
    again = hmmlfm.HmmLfm.from_json(text)
    assert again.to_json() == text
    for y in test:
        assert again.score(y) == model.score(y)
        assert np.array_equal(again.segment(y), model.segment(y))
        assert np.array_equal(again.posteriors(y), model.posteriors(y))
    assert again.fit_info == model.fit_info


def test_pickle_round_trip_is_identical(fitted):
    model, test = fitted
    for protocol in range(2, pickle.HIGHEST_PROTOCOL + 1):
        again = pickle.loads(pickle.dumps(model, protocol=protocol))
        assert type(again) is hmmlfm.HmmLfm
        assert again.to_json() == model.to_json()
        assert repr(again) == repr(model)
        for y in test:
            assert again.score(y) == model.score(y)
        # The fit report travels too (hmmlearn users pickle fitted models).
        assert model.fit_report_ is not None
        assert again.fit_report_.keys() == model.fit_report_.keys()
        assert again.fit_report_["log_likelihood"] == model.fit_report_["log_likelihood"]
        assert again.fit_report_["history"] == model.fit_report_["history"]
    loaded = hmmlfm.HmmLfm.from_json(model.to_json())
    assert pickle.loads(pickle.dumps(loaded)).fit_report_ is None
    # A pickle of 0.1.0 carried the model JSON alone as its state.
    old = hmmlfm.HmmLfm(3)
    old.__setstate__(model.to_json())
    assert old.to_json() == model.to_json() and old.fit_report_ is None
    assert copy.deepcopy(model).to_json() == model.to_json()
    assert copy.copy(model).to_json() == model.to_json()


def test_pickling_an_unfitted_model_keeps_its_settings():
    m = hmmlfm.HmmLfm(4, n_forces=2, segment_len=12, times=(0.0, 3.0), first_point="joint",
                      scale=2.5, n_init=2, max_iter=7, tol=1e-3, seed=11, outputs=["a", "b"])
    again = pickle.loads(pickle.dumps(m))
    assert not again.is_fitted
    assert repr(again) == repr(m)
    assert pickle.dumps(again) == pickle.dumps(m)
    assert again.outputs == ["a", "b"] and again.segment_len == 12


def test_save_and_load_are_atomic_and_identical(fitted, tmp_path):
    model, test = fitted
    path = tmp_path / "model.json"
    path.write_text("old contents")
    model.save(path)  # os.PathLike
    assert path.read_text() == model.to_json()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json"]  # no temp file left
    loaded = hmmlfm.HmmLfm.load(str(path))  # str
    assert loaded.to_json() == model.to_json()
    assert loaded.score(test[0]) == model.score(test[0])
    with pytest.raises(FileNotFoundError):
        hmmlfm.HmmLfm.load(tmp_path / "missing.json")
    with pytest.raises(FileNotFoundError):
        model.save(tmp_path / "no-such-dir" / "model.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(hmmlfm.HmmLfmError, match="bad.json"):
        hmmlfm.HmmLfm.load(bad)


def test_from_json_errors_name_the_field(fitted):
    model, _ = fitted
    doc = json.loads(model.to_json())
    doc["transition_matrix"][1] = [0.5, 0.5, 0.5]
    with pytest.raises(hmmlfm.HmmLfmError, match=r"transition_matrix\[1\]"):
        hmmlfm.HmmLfm.from_json(json.dumps(doc))
    doc = json.loads(model.to_json())
    doc["states"][2]["spring"][0] = -1.0
    with pytest.raises(hmmlfm.HmmLfmError, match=r"states\[2\]\.spring\[0\]"):
        hmmlfm.HmmLfm.from_json(json.dumps(doc))
    with pytest.raises(hmmlfm.HmmLfmError, match="not a valid model JSON"):
        hmmlfm.HmmLfm.from_json("not json")
    with pytest.raises(hmmlfm.HmmLfmError, match="s must be a str"):
        hmmlfm.HmmLfm.from_json(b"{}")


# --- the command line -------------------------------------------------------------------


def _cli():
    """The `hmmlfm` binary and the reason when it cannot be used."""
    candidates = []
    if os.environ.get("HMMLFM_BIN"):
        candidates.append(Path(os.environ["HMMLFM_BIN"]))
    if os.environ.get("CARGO_TARGET_DIR"):
        candidates.append(Path(os.environ["CARGO_TARGET_DIR"]) / "release" / "hmmlfm")
    candidates.append(REPO / "target" / "release" / "hmmlfm")
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    return None


def _cli_or_skip(*subcommands):
    exe = _cli()
    if exe is None:
        pytest.skip("the hmmlfm command line is not built (no $HMMLFM_BIN, "
                    "$CARGO_TARGET_DIR/release/hmmlfm or target/release/hmmlfm)")
    for sub in subcommands:
        r = subprocess.run([str(exe), sub, "--help"], capture_output=True, text=True,
                           timeout=120)
        if r.returncode != 0:
            pytest.skip(f"{exe} does not support `{sub}` yet "
                        f"(`{sub} --help` exited {r.returncode}: {r.stderr.strip()[:200]})")
    return exe


def _write_csv(path, y, names):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in y:
            w.writerow([repr(float(v)) for v in row])


def _cli_states(exe, model_path, data_path):
    r = subprocess.run([str(exe), "segment", str(model_path), str(data_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"hmmlfm segment failed ({r.returncode}): {r.stderr}"
    rows = list(csv.DictReader(r.stdout.splitlines()))
    assert rows, f"no segments in the output of hmmlfm segment:\n{r.stdout}"
    assert {"sequence", "segment", "start_frame", "end_frame", "state"} <= set(rows[0])
    assert [int(x["segment"]) for x in rows] == list(range(len(rows)))
    return np.array([int(x["state"]) for x in rows])


def test_a_model_saved_from_python_segments_from_the_shell(fitted, tmp_path):
    exe = _cli_or_skip("segment")
    model, test = fitted
    model_path = tmp_path / "model.json"
    model.save(model_path)
    for i, y in enumerate(test):
        data = tmp_path / f"data{i}.csv"
        _write_csv(data, y, model.outputs)
        states = _cli_states(exe, model_path, data)
        assert np.array_equal(states, model.segment(y)), f"sequence {i}"


def test_a_model_fitted_by_the_shell_loads_in_python(fitted, tmp_path):
    exe = _cli_or_skip("fit", "segment")
    _, test = fitted
    data = tmp_path / "train.csv"
    _write_csv(data, test[0], ["y0", "y1", "y2", "y3"])
    model_path = tmp_path / "cli-model.json"
    r = subprocess.run(
        [str(exe), "fit", str(data), "-o", str(model_path), "--states", "3",
         "--max-iter", "3", "--n-init", "1", "--seed", "0"],
        capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"hmmlfm fit failed ({r.returncode}): {r.stderr}"
    model = hmmlfm.HmmLfm.load(model_path)
    assert model.n_states == 3 and model.outputs == ["y0", "y1", "y2", "y3"]
    assert model.fit_info is not None
    assert hmmlfm.HmmLfm.from_json(model.to_json()).to_json() == model.to_json()
    for i, y in enumerate(test):
        p = tmp_path / f"data{i}.csv"
        _write_csv(p, y, model.outputs)
        assert np.array_equal(_cli_states(exe, model_path, p), model.segment(y)), i


# --- the readers ----------------------------------------------------------------------------

_ASF = ("# test skeleton\n:version 1.10\n:name VICON\n:units\n  angle deg\n:root\n"
        "   order TX TY TZ RX RY RZ  \n:bonedata\n  begin\n     id 1\n     name knee\n"
        "     dof rx\n     limits (-10.0 170.0)\n  end\n  begin\n     id 2\n     name hip\n"
        "     dof ry rz\n     limits (-20.0 10.0)\n            (0.0 20.0)\n  end\n"
        ":hierarchy\n  begin\n    root knee hip\n  end\n")


def _amc(frames):
    lines = ["#!OML:ASF F:\\x.ASF", ":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(1, frames + 1):
        lines += [str(f), f"root 1 2 3 4 5 {f}", f"hip {f * 0.1} 0.5",
                  f"knee {np.sin(f / 5.0) * 30:.6f}"]
    return "\n".join(lines) + "\n"


def _one_output_model(name):
    state = lambda B, C, l: {"spring": [B], "damper": [C], "sensitivity": [[1.0]],  # noqa: E731
                             "lengthscale": [l], "noise_var": [1e-2]}
    return hmmlfm.HmmLfm.from_json(json.dumps({
        "format": "hmmlfm-model", "version": 2, "outputs": [name], "first_point": "condition",
        "sample_locations": list(np.linspace(0.1, 5.1, 20)), "input_scale": 30.0,
        "initial_probs": [0.5, 0.5], "transition_matrix": [[0.8, 0.2], [0.2, 0.8]],
        "states": [state(10.0, 1.0, 1.0), state(1.0, 5.0, 5.0)]}))


def test_read_amc_reads_what_the_command_line_reads(tmp_path):
    subject = tmp_path / "07"
    (subject / "trimmed").mkdir(parents=True)
    (subject / "07.asf").write_text(_ASF)
    amc = subject / "07_01.amc"
    amc.write_text(_amc(60))
    (subject / "trimmed" / "07_01.amc").write_text(_amc(60))
    r = hmmlfm.read_amc(amc, joints="knee")
    assert r["outputs"] == ["knee.rx"] and r["names"] == [str(amc)]
    assert r["frame_rate"] == 120.0 and r["warnings"] == []
    (y,) = r["Y"]
    assert y.shape == (60, 1) and y.dtype == np.float64
    np.testing.assert_allclose(y[:, 0], [round(np.sin(f / 5.0) * 30, 6) for f in range(1, 61)],
                               rtol=0, atol=1e-12)
    # the whole skeleton, the parent folder's skeleton, skipping and resampling
    assert hmmlfm.read_amc(amc)["outputs"] == ["root.tx", "root.ty", "root.tz", "root.rx",
                                               "root.ry", "root.rz", "knee.rx", "hip.ry",
                                               "hip.rz"]
    t = hmmlfm.read_amc(subject / "trimmed" / "07_01.amc", joints=["knee.rx"])
    np.testing.assert_array_equal(t["Y"][0], y)
    assert hmmlfm.read_amc(amc, joints="knee", skip_frames=10)["Y"][0].shape == (50, 1)
    half = hmmlfm.read_amc(amc, joints="knee", resample=60)
    assert half["frame_rate"] == 60.0 and half["Y"][0].shape[0] in (30, 31)
    # the command line scores the same data
    exe = _cli_or_skip("score")
    model = _one_output_model("knee.rx")
    path = tmp_path / "model.json"
    model.save(path)
    out = subprocess.run([str(exe), "score", str(path), str(amc), "--joints", "knee",
                          "--format", "json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["total"]["log_likelihood"] == model.score(y)


def test_read_csv_gives_one_array_per_sequence_as_the_command_line(tmp_path):
    data = REPO / "examples" / "synthetic.csv"
    r = hmmlfm.read_csv(data)
    assert r["outputs"] == ["y0", "y1", "y2", "y3"] and r["frame_rate"] is None
    assert r["names"] == [f"{data}#{i}" for i in range(6)]
    assert all(y.shape == (381, 4) for y in r["Y"])
    two = hmmlfm.read_csv(data, columns="y1,y3")
    np.testing.assert_array_equal(two["Y"][2], r["Y"][2][:, [1, 3]])
    model = hmmlfm.HmmLfm.load(REPO / "examples" / "thesis_synthetic_model.json")
    exe = _cli_or_skip("score")
    out = subprocess.run([str(exe), "score", str(REPO / "examples" / "thesis_synthetic_model.json"),
                          str(data), "--format", "json"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    cli = [s["log_likelihood"] for s in json.loads(out.stdout)["sequences"]]
    assert cli == [model.score(y) for y in r["Y"]]


def test_reader_errors_are_the_command_lines(tmp_path):
    (tmp_path / "s.asf").write_text(_ASF)
    amc = tmp_path / "s.amc"
    amc.write_text(_amc(30))
    with pytest.raises(hmmlfm.HmmLfmError, match="elbow"):
        hmmlfm.read_amc(amc, joints="elbow")
    with pytest.raises(hmmlfm.HmmLfmError, match="is not an .amc file"):
        hmmlfm.read_amc(REPO / "examples" / "synthetic.csv")
    with pytest.raises(hmmlfm.HmmLfmError, match="read_amc reads it"):
        hmmlfm.read_csv(amc)
    with pytest.raises(FileNotFoundError) as e:
        hmmlfm.read_csv(tmp_path / "none.csv")
    assert e.value.filename == str(tmp_path / "none.csv")
    with pytest.raises(FileNotFoundError) as e:   # the skeleton is what is missing
        hmmlfm.read_amc(amc, joints="knee", asf=tmp_path / "nothere.asf")
    assert e.value.filename == str(tmp_path / "nothere.asf")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n3,x\n")
    with pytest.raises(hmmlfm.HmmLfmError, match=r"bad.csv:3"):
        hmmlfm.read_csv(bad)
    with pytest.raises(hmmlfm.HmmLfmError, match="resample must be a positive rate"):
        hmmlfm.read_amc(amc, resample=-1.0)


def test_read_amc_on_the_bundled_trial_equals_its_rows_of_the_bundled_csv():
    joints = "ltibia.rx,rtibia.rx,lradius.rx,rradius.rx"
    amc = hmmlfm.read_amc(REPO / "examples" / "cmu07" / "07_01.amc", joints=joints)
    csv_ = hmmlfm.read_csv(REPO / "examples" / "cmu07" / "walking.csv")
    assert csv_["outputs"] == amc["outputs"] == joints.split(",")
    assert [n.rsplit("#", 1)[1] for n in csv_["names"]][:3] == ["07_01", "07_02", "07_03"]
    np.testing.assert_array_equal(amc["Y"][0], csv_["Y"][0])
    assert amc["Y"][0].shape == (316, 4)
