"""Fitting, decoding and the NumPy surface of hmmlfm.HmmLfm: recovery of sampled states,
the progress callback, GIL release, parameter properties and accepted array-likes."""

import json
import pickle
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import hmmlfm
from conftest import best_permutation_accuracy, sample_set, thesis_model_dict


def test_fit_then_segment_recovers_the_sampled_states(thesis_model):
    train, _ = sample_set(thesis_model, 6, 20, seed=101)
    test, truth = sample_set(thesis_model, 5, 20, seed=201)
    model = hmmlfm.HmmLfm(n_states=3, seed=0)  # library defaults otherwise
    report = model.fit(train).fit_report_
    assert report["termination"] in ("converged", "max-iter")
    assert len(report["history"]) == report["iterations"] + 1
    # MAP-EM: the log-likelihood plus the log prior never decreases between repairs (a repair
    # or a kept split trial may lower it at the M-step it precedes)
    obj = report["objective_history"]
    cuts = [0] + [r["iteration"] for r in report["repairs"]] + [len(obj)]
    for a0, a1 in zip(cuts, cuts[1:]):
        part = obj[a0:a1]
        assert all(b >= a - 1e-9 * abs(a) for a, b in zip(part, part[1:]))
    assert report["log_prior"] < 0
    assert abs(obj[-1] - report["history"][-1] - report["log_prior"]) < 1e-6 * abs(obj[-1])
    assert np.isfinite(report["aic"]) and np.isfinite(report["bic"])
    assert report["log_likelihood"] == report["history"][-1]
    assert model.fit_info["log_likelihood"] == report["log_likelihood"]
    decoded = [model.segment(y) for y in test]
    acc = best_permutation_accuracy(decoded, truth, 3)
    print(f"held-out accuracy {100 * acc:.1f} % after {report['iterations']} iterations")
    assert acc >= 0.95, f"held-out accuracy {acc:.3f}"
    # the posteriors agree with the Viterbi path where they are confident
    g = model.posteriors(test[0])
    assert g.shape == (20, 3)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, atol=1e-12)
    sure = g.max(axis=1) > 0.99
    assert np.array_equal(g.argmax(axis=1)[sure], decoded[0][sure])


def test_the_callback_sees_every_iteration_and_nothing_is_printed(thesis_model, capfd):
    train, _ = sample_set(thesis_model, 2, 8, seed=5)
    calls = []
    model = hmmlfm.HmmLfm(3, n_init=2, max_iter=4, seed=1)
    report = model.fit(train, callback=calls.append).fit_report_
    assert set(calls[0]) == {"restart", "iteration", "log_likelihood", "objective",
                             "relative_improvement", "stage"}
    assert {c["stage"] for c in calls} == {"em"}
    assert calls[0]["iteration"] == 0 and calls[0]["relative_improvement"] is None
    # restarts run in parallel: their reports interleave, each restart's in order
    for r, summary in enumerate(report["restarts"]):
        mine = [c["iteration"] for c in calls if c["restart"] == r]
        assert mine == list(range(summary["iterations"] + 1))
    assert len(calls) == sum(r["iterations"] + 1 for r in report["restarts"])
    assert report["restarts"][report["restart"]]["agreement"] == 1.0
    kept = [c for c in calls if c["restart"] == report["restart"]]
    assert [c["log_likelihood"] for c in kept] == report["history"]
    # every restart's expected segments per state add up to the training segments
    for r in report["restarts"]:
        assert len(r["state_weights"]) == 3 and r["repairs"] >= 0
        assert sum(r["state_weights"]) == pytest.approx(report["n_segments"], rel=1e-9)
    assert isinstance(report["repairs"], list)
    assert report["restarts"][report["restart"]]["repairs"] == len(report["repairs"])
    out, err = capfd.readouterr()
    assert out == "" and err == ""


class Stop(Exception):
    pass


def test_a_callback_returning_false_stops_the_fit(thesis_model, capfd):
    train, _ = sample_set(thesis_model, 2, 8, seed=5)
    seen = []

    def callback(p):
        seen.append((p["restart"], p["iteration"]))
        return p["iteration"] < 2  # False at iteration 2

    model = hmmlfm.HmmLfm(3, n_init=3, max_iter=50, tol=0.0, seed=1)
    report = model.fit(train, callback=callback).fit_report_
    # restarts run in parallel and report interleaved; nothing is reported after the False,
    # so no restart is seen past iteration 2 (not 3 × 50 iterations)
    assert seen[-1][1] == 2 and max(i for _, i in seen) == 2
    for r in {r for r, _ in seen}:
        assert [i for q, i in seen if q == r] == list(range(len([1 for q, _ in seen if q == r])))
    assert report["termination"] == "stopped"
    assert report["iterations"] < 50 and 1 <= len(report["restarts"]) <= 3
    assert model.is_fitted and model.fit_info["termination"] == "stopped"
    # the kept model is the last one evaluated: its score is the report's
    assert sum(model.score(y) for y in train) == pytest.approx(report["log_likelihood"], rel=1e-12)
    out, err = capfd.readouterr()
    assert out == "" and err == "", "no panic text, nothing printed"
    # None (a callback without a return) and other values go on
    report = hmmlfm.HmmLfm(3, n_init=1, max_iter=2, tol=0.0, seed=1).fit(
        train, callback=lambda p: None).fit_report_
    assert report["termination"] == "max-iter"


def test_an_exception_in_the_callback_stops_the_fit_and_propagates(thesis_model, capfd):
    train, _ = sample_set(thesis_model, 2, 8, seed=5)
    seen = []

    def callback(p):
        seen.append(p["iteration"])
        if p["iteration"] == 2:
            raise Stop("enough")

    model = hmmlfm.HmmLfm(3, n_init=3, max_iter=50, tol=0.0, seed=1)
    with pytest.raises(Stop, match="enough"):
        model.fit(train, callback=callback)
    # stopped at once (nothing reported after the exception), not after 3 restarts × 50
    assert seen[-1] == 2 and max(seen) == 2
    # the fit ended like a stop: the stopped model is kept, then the exception propagated
    assert model.is_fitted and model.fit_info["termination"] == "stopped"
    assert np.isfinite(model.score(train[0]))
    out, err = capfd.readouterr()
    assert "panic" not in err and out == "" and err == ""


def test_an_exception_replaces_the_previous_model_by_the_stopped_one(thesis_model):
    train, _ = sample_set(thesis_model, 2, 8, seed=5)
    model = hmmlfm.HmmLfm(3, n_init=1, max_iter=2, seed=1)
    model.fit(train)
    assert model.fit_info["termination"] in ("converged", "max-iter")

    def boom(p):
        raise RuntimeError("callback failed")

    with pytest.raises(RuntimeError, match="callback failed"):
        model.fit(train, callback=boom)
    assert model.fit_info["termination"] == "stopped"
    assert model.fit_info["iterations"] == 0


@pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")
def test_ctrl_c_interrupts_a_fit():
    # (the child restores Python's Ctrl-C handler: started in the background by a shell
    # without job control, it would inherit SIGINT ignored and the test could not interrupt it)
    code = r"""
import json, signal, sys, time, hmmlfm
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, sys.argv[1])
from conftest import thesis_model_dict, sample_set
truth = hmmlfm.HmmLfm.from_json(json.dumps(thesis_model_dict()))
train, _ = sample_set(truth, 2, 8, seed=5)
m = hmmlfm.HmmLfm(3, n_init=1000, max_iter=1000, tol=0.0)
print("fitting", flush=True)
t0 = time.perf_counter()
try:
    m.fit(train)
except KeyboardInterrupt:
    print(f"interrupted after {time.perf_counter() - t0:.2f} s, fitted: {m.is_fitted}, "
          f"termination: {m.fit_info['termination']}")
"""
    p = subprocess.Popen([sys.executable, "-c", code, str(Path(__file__).parent)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "fitting"
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert "interrupted after" in out and "fitted: True, termination: stopped" in out, (out, err)
    assert "panic" not in err, err
    print(out.strip())


def test_fitting_releases_the_gil(thesis_model):
    train, _ = sample_set(thesis_model, 3, 10, seed=9)
    model = hmmlfm.HmmLfm(3, n_init=1, max_iter=15, tol=0.0, seed=2)
    count = 0
    stop = threading.Event()

    def spin():
        nonlocal count
        while not stop.is_set():
            count += 1

    # the counter's rate when it runs alone
    worker = threading.Thread(target=spin)
    t0 = time.perf_counter()
    worker.start()
    time.sleep(0.3)
    alone = count / (time.perf_counter() - t0)
    # and while the fit runs in this thread
    c0, t0 = count, time.perf_counter()
    model.fit(train)
    c1, t1 = count, time.perf_counter()
    stop.set()
    worker.join()
    during = (c1 - c0) / (t1 - t0)
    print(f"counter: {alone:.3g}/s alone, {during:.3g}/s during a {t1 - t0:.2f} s fit")
    assert t1 - t0 > 0.2, "the fit is too short to tell"
    # Holding the GIL would stop the counter completely for the duration of the fit; sharing
    # the cores with the fit's threads slows it down by a small factor only.
    assert during > 0.1 * alone, f"{during:.3g}/s during the fit vs {alone:.3g}/s alone"


def test_decoding_releases_the_gil(thesis_model):
    y, _ = thesis_model.sample(400, seed=3)
    results = []
    threads = [threading.Thread(target=lambda: results.append(thesis_model.segment(y)))
               for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 3 and all(np.array_equal(r, results[0]) for r in results)


def test_properties_are_numpy_arrays_of_the_documented_shapes(thesis_model):
    m = thesis_model
    doc = thesis_model_dict()
    k, d, q, s = 3, 4, 1, 20
    assert (m.n_states, m.n_outputs, m.n_forces, m.segment_len) == (k, d, q, s)
    assert m.is_fitted and m.first_point == "condition" and m.input_scale == 1.0
    assert m.outputs == ["y0", "y1", "y2", "y3"]
    assert m.fit_info is None  # not fitted here, loaded
    expected = {
        "initial_probs": ((k,), np.array(doc["initial_probs"])),
        "transition_matrix": ((k, k), np.array(doc["transition_matrix"])),
        "spring": ((k, d), np.array([st["spring"] for st in doc["states"]])),
        "damper": ((k, d), np.array([st["damper"] for st in doc["states"]])),
        "sensitivity": ((k, d, q), np.array([st["sensitivity"] for st in doc["states"]])),
        "lengthscale": ((k, q), np.array([st["lengthscale"] for st in doc["states"]])),
        "noise_var": ((k, d), np.array([st["noise_var"] for st in doc["states"]])),
        "sample_locations": ((s,), np.array(doc["sample_locations"])),
    }
    for name, (shape, values) in expected.items():
        a = getattr(m, name)
        assert isinstance(a, np.ndarray) and a.dtype == np.float64, name
        assert a.shape == shape, name
        np.testing.assert_array_equal(a, values, err_msg=name)
    # read-only: attributes cannot be set, and the arrays are copies
    with pytest.raises(AttributeError):
        m.spring = np.zeros((k, d))
    m.spring[0, 0] = 123.0
    assert m.spring[0, 0] == 3.0


def test_unfitted_model_knows_its_settings():
    m = hmmlfm.HmmLfm(2, n_forces=2, segment_len=10, times=(0.0, 2.0), first_point="joint",
                      outputs=["a", "b"])
    assert not m.is_fitted
    assert (m.n_states, m.n_forces, m.segment_len, m.first_point) == (2, 2, 10, "joint")
    assert m.outputs == ["a", "b"]
    np.testing.assert_allclose(m.sample_locations, np.linspace(0.0, 2.0, 10), rtol=1e-15)
    for name in ["initial_probs", "transition_matrix", "spring", "damper", "sensitivity",
                 "lengthscale", "noise_var", "input_scale", "n_outputs", "fit_info"]:
        with pytest.raises(hmmlfm.HmmLfmError, match="model is not fitted"):
            getattr(m, name)
    for call in [lambda: m.segment(np.zeros((30, 2))), lambda: m.posteriors(np.zeros((30, 2))),
                 lambda: m.score(np.zeros((30, 2))), lambda: m.sample(2), m.to_json,
                 lambda: m.save("never-written.json")]:
        with pytest.raises(hmmlfm.HmmLfmError, match="model is not fitted"):
            call()


def test_sample_shapes_units_and_seeds():
    doc = thesis_model_dict()
    doc["input_scale"] = 10.0
    m = hmmlfm.HmmLfm.from_json(json.dumps(doc))
    y, z = m.sample(5, seed=3)
    assert y.shape == (5 * 19 + 1, 4) and y.dtype == np.float64
    assert z.shape == (5,) and z.dtype == np.int64 and set(z.tolist()) <= {0, 1, 2}
    assert np.all(y[0] == 0.0)
    y2, z2 = m.sample(5, seed=3)
    assert np.array_equal(y, y2) and np.array_equal(z, z2)
    y3, _ = m.sample(5, seed=4)
    assert not np.array_equal(y, y3)
    assert np.array_equal(m.sample(5)[0], m.sample(5, seed=0)[0])  # None means 0
    # user units: the same draw at scale 1 is 10 times smaller
    doc["input_scale"] = 1.0
    y1, _ = hmmlfm.HmmLfm.from_json(json.dumps(doc)).sample(5, seed=3)
    np.testing.assert_allclose(y, 10.0 * y1, rtol=1e-14)


def test_any_real_array_like_gives_the_same_answers(thesis_model):
    y, _ = thesis_model.sample(6, seed=21)  # (115, 4)
    ref_score = thesis_model.score(y)
    ref_path = thesis_model.segment(y)
    wide = np.zeros((y.shape[0], 8))
    wide[:, ::2] = y
    variants = {
        "list": y.tolist(),
        "tuple of tuples": tuple(map(tuple, y)),
        "Fortran order": np.asfortranarray(y),
        "strided view": wide[:, ::2],
        "reversed twice": y[::-1][::-1],
    }
    for name, v in variants.items():
        assert thesis_model.score(v) == ref_score, name
        assert np.array_equal(thesis_model.segment(v), ref_path), name
    y32 = y.astype(np.float32)
    assert thesis_model.score(y32) == thesis_model.score(y32.astype(np.float64))
    yi = np.round(100 * y).astype(np.int32)
    assert thesis_model.score(yi) == thesis_model.score(yi.astype(np.float64))
    # trailing frames that do not fill a segment are dropped
    assert thesis_model.segment(y[:-1]).shape == (5,)
    assert thesis_model.segment(np.vstack([y, y[-1:] + 0.01])).shape == (6,)


def test_scores_are_in_the_users_units(thesis_model):
    """Scaling the data by c and the input scale by c moves every log-likelihood by -n ln c."""
    y, _ = thesis_model.sample(6, seed=3)
    doc = json.loads(thesis_model.to_json())
    for c in (1e-3, 7.5, 1e3):
        doc_c = dict(doc, input_scale=doc["input_scale"] * c)
        model_c = hmmlfm.HmmLfm.from_json(json.dumps(doc_c))
        d0 = thesis_model.score_details(y)
        d1 = model_c.score_details(y * c)
        assert d0["n_values"] == d1["n_values"] == 6 * 19 * 4
        assert d0["n_frames"] == 6 * 19
        shift = -d0["n_values"] * np.log(c)
        assert d1["log_likelihood"] == pytest.approx(d0["log_likelihood"] + shift, rel=1e-9)
        assert model_c.score(y * c) == pytest.approx(d1["log_likelihood"], rel=1e-12)
        assert d1["per_segment"].sum() == pytest.approx(d1["log_likelihood"], rel=1e-9)
        assert d1["per_frame"] == pytest.approx(d1["log_likelihood"] / 114, rel=1e-12)


def test_the_defaults_are_the_librarys(thesis_model):
    """The signature's defaults are hmmlfm.DEFAULTS (the library's, written once)."""
    import inspect
    params = inspect.signature(hmmlfm.HmmLfm).parameters
    for name, value in hmmlfm.DEFAULTS.items():
        shown = params[name].default
        if name in ("n_init", "seed"):
            assert shown is None  # None means the library default
            continue
        assert shown == (tuple(value) if isinstance(value, (list, tuple)) else value), name
        assert f"{name}=" in hmmlfm.HmmLfm.__doc__, name
    m = hmmlfm.HmmLfm(2)
    assert (m.n_forces, m.segment_len, m.first_point) == (
        hmmlfm.DEFAULTS["n_forces"], hmmlfm.DEFAULTS["segment_len"],
        hmmlfm.DEFAULTS["first_point"])


def test_fixed_and_tied_parameters_and_maximum_likelihood(thesis_model):
    train, _ = sample_set(thesis_model, 4, 20, seed=7)
    model = hmmlfm.HmmLfm(3, scale="none", n_init=1, max_iter=5, seed=2,
                          fix={"sensitivity": 1.0, "states[0].damper[1]": 2.5},
                          tie=["noise_var"])
    report = model.fit(train).fit_report_
    assert np.all(model.sensitivity == 1.0)
    assert model.damper[0, 1] == 2.5
    assert np.all(model.noise_var == model.noise_var[:, :1])
    # 59 free parameters without constraints (plus 8 per state for the learned start): 12
    # sensitivities, one damper and 3 noise variances per state fewer
    assert report["n_free_params"] == 59 + 24 - 12 - 1 - 9
    # the constraints survive pickling and the model file
    again = pickle.loads(pickle.dumps(model))
    assert json.loads(again.to_json())["constraints"] == json.loads(model.to_json())["constraints"]
    ml = hmmlfm.HmmLfm(3, n_init=1, max_iter=3, seed=2, prior="none")
    r = ml.fit(train).fit_report_
    assert r["log_prior"] == 0.0 and r["objective_history"] == r["history"]
    assert "priors" not in json.loads(ml.to_json())
    for kwargs, message in [
        (dict(fix={"springs": 1.0}), "unknown parameter"),
        (dict(fix=["sensitivity"]), "fix must be a dict"),
        (dict(fix={"spring": "x"}), "must be a finite real number"),
        (dict(tie="lengthscale"), "tie must be a list"),
        (dict(prior="flat"), "prior must be"),
    ]:
        with pytest.raises(hmmlfm.HmmLfmError, match=message):
            hmmlfm.HmmLfm(3, **kwargs)
    with pytest.raises(hmmlfm.HmmLfmError, match="a spring must be positive"):
        hmmlfm.HmmLfm(3, fix={"spring": -1.0}).fit(train)


def test_predict_outputs_fills_a_missing_output_with_calibrated_bands(thesis_model):
    # many short trajectories: errors along one trajectory are correlated (a random walk)
    inside = total = hits = 0
    for seed in range(40):
        y, z = thesis_model.sample(8, seed=200 + seed)
        p = thesis_model.predict_outputs(y, missing=["y3"])
        f = 8 * 19 + 1
        assert set(p) == {"mean", "sd", "sd_noise_free", "states", "segment_states",
                          "segment_starts", "log_probability"}
        assert np.array_equal(p["segment_starts"], 19 * np.arange(8))
        for key in ("mean", "sd", "sd_noise_free"):
            assert p[key].shape == (f, 4) and p[key].dtype == np.float64
        assert p["states"].shape == (f,) and p["segment_states"].shape == (8,)
        assert np.all(p["sd_noise_free"] <= p["sd"])
        # the same by index; the path is the one on the three observed outputs
        q = thesis_model.predict_outputs(y, missing=[3])
        np.testing.assert_array_equal(p["mean"], q["mean"])
        hits += int(np.sum(p["segment_states"] == z))
        inside += int(np.sum(np.abs(y[1:, 3] - p["mean"][1:, 3]) <= 2 * p["sd"][1:, 3]))
        total += f - 1
    assert 0.90 <= inside / total <= 0.99, inside / total
    assert hits / (40 * 8) > 0.9
    # nothing missing: observed outputs sit within a few noise sds of the data
    p = thesis_model.predict_outputs(y)
    assert np.all(np.abs(p["mean"] - y) <= 5 * p["sd"])
    with pytest.raises(hmmlfm.HmmLfmError, match="not an output"):
        thesis_model.predict_outputs(y, missing=["knee"])
    with pytest.raises(hmmlfm.HmmLfmError, match="at least one observed output"):
        thesis_model.predict_outputs(y, missing=[0, 1, 2, 3])


def test_covariance_is_symmetric_in_the_data_units_and_conditions_on_the_first_sample():
    doc = thesis_model_dict()
    doc["input_scale"] = 2.0
    m = hmmlfm.HmmLfm.from_json(json.dumps(doc))
    full = m.covariance(0)
    cond = m.covariance(0, conditional=True)
    assert full.shape == (80, 80) and cond.shape == (76, 76)
    np.testing.assert_array_equal(full, full.T)
    # the Schur complement of the first sample's block
    k00, k0r, krr = full[:4, :4], full[:4, 4:], full[4:, 4:]
    np.testing.assert_allclose(cond, krr - k0r.T @ np.linalg.solve(k00, k0r), rtol=1e-9, atol=1e-12)
    np.linalg.cholesky(cond)
    # four times the model-unit matrix
    doc["input_scale"] = 1.0
    one = hmmlfm.HmmLfm.from_json(json.dumps(doc)).covariance(0)
    np.testing.assert_allclose(full, 4.0 * one, rtol=1e-14)
    r = m.covariance(2, conditional=True, correlation=True)
    np.testing.assert_allclose(np.diag(r), 1.0, rtol=1e-14)
    with pytest.raises(hmmlfm.HmmLfmError, match="below 3"):
        m.covariance(3)


def test_repairs_split_trials_and_the_learned_start_are_constructor_arguments(thesis_model):
    train, _ = sample_set(thesis_model, 3, 12, seed=5)
    m = hmmlfm.HmmLfm(3, n_init=1, max_iter=5, learn_start=False, split_trials=0,
                      repair_share=0.0)
    report = m.fit(train).fit_report_
    assert report["repairs"] == [] and report["restarts"][0]["rejected_splits"] == 0
    assert "start" not in json.loads(m.to_json())
    with_start = hmmlfm.HmmLfm(3, n_init=1, max_iter=5)
    with_start.fit(train)
    assert "start" in json.loads(with_start.to_json())
    # pickling keeps them
    again = pickle.loads(pickle.dumps(m))
    again.fit(train)
    assert "start" not in json.loads(again.to_json())
    # confirmation restarts: batches of n_init until two reach the best objective
    for n_init, max_init in [(1, 1), (2, 6)]:
        r = hmmlfm.HmmLfm(3, n_init=n_init, max_init=max_init, max_iter=5, seed=2).fit(
            train).fit_report_
        runs = len(r["restarts"])
        assert runs % n_init == 0 and n_init <= runs <= max_init
    assert pickle.loads(pickle.dumps(hmmlfm.HmmLfm(3, max_init=7))).__reduce__()[1][-2] == 7
    assert pickle.loads(pickle.dumps(hmmlfm.HmmLfm(3, screen_iter=9))).__reduce__()[1][-1] == 9
    for kwargs, match in [({"repair_share": 1.0}, "repair_share"),
                          ({"max_init": -1}, "max_init"),
                          ({"screen_iter": -1}, "screen_iter"),
                          ({"split_trials": -1}, "split_trials"),
                          ({"learn_start": 1}, "learn_start must be True or False")]:
        with pytest.raises(hmmlfm.HmmLfmError, match=match):
            hmmlfm.HmmLfm(2, **kwargs)


def test_classify_picks_the_generating_model_with_bayes_rule(thesis_model):
    doc = thesis_model_dict()
    for st in doc["states"]:
        st["spring"] = [4.0 * b for b in st["spring"]]
    stiff = hmmlfm.HmmLfm.from_json(json.dumps(doc))
    models = {"orig": thesis_model, "stiff": stiff}
    ys = [thesis_model.sample(6, seed=s)[0] for s in range(3)] + \
         [stiff.sample(6, seed=s)[0] for s in range(3)]
    out = hmmlfm.classify(models, ys)
    assert [r["label"] for r in out] == ["orig"] * 3 + ["stiff"] * 3
    for r, y in zip(out, ys):
        assert r["log_likelihood"]["orig"] == thesis_model.score(y)
        assert r["log_likelihood"]["stiff"] == stiff.score(y)
        assert abs(sum(r["posterior"].values()) - 1.0) < 1e-12
        assert r["n_frames"] == thesis_model.score_details(y)["n_frames"]
    # one array, pairs instead of a dict, and a prior that decides a close call
    close_doc = thesis_model_dict()
    for st in close_doc["states"]:
        st["spring"] = [1.02 * b for b in st["spring"]]
    close = hmmlfm.HmmLfm.from_json(json.dumps(close_doc))
    y = thesis_model.sample(1, seed=9)[0]
    r = hmmlfm.classify([("a", thesis_model), ("b", close)], y)
    assert len(r) == 1
    lr = r[0]["log_likelihood"]["a"] - r[0]["log_likelihood"]["b"]
    w = hmmlfm.classify([("a", thesis_model), ("b", close)], [y], class_prior={"a": 1.0, "b": 3.0})
    odds = np.log(w[0]["posterior"]["a"] / w[0]["posterior"]["b"])
    assert abs(odds - (lr - np.log(3.0))) < 1e-9
    # one trajectory given as a list of rows is one trajectory
    assert len(hmmlfm.classify(models, ys[0].tolist())) == 1
    with pytest.raises(hmmlfm.HmmLfmError, match="no entry for"):
        hmmlfm.classify(models, ys, class_prior={"orig": 1.0})
    joint_doc = thesis_model_dict(first_point="joint")
    with pytest.raises(hmmlfm.HmmLfmError, match="first-point mode"):
        hmmlfm.classify({"a": thesis_model, "b": hmmlfm.HmmLfm.from_json(json.dumps(joint_doc))}, ys)
    with pytest.raises(hmmlfm.HmmLfmError, match="not fitted"):
        hmmlfm.classify({"a": thesis_model, "b": hmmlfm.HmmLfm(3)}, ys)
