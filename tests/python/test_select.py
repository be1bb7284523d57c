"""hmmlfm.select: each table entry is a fit and a score done by hand, the choice follows the
documented rule, and the numbers are the same on this process, on a thread pool and on a Dask
cluster of two worker processes (models and results travel as JSON)."""

import os
import subprocess
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import hmmlfm
from conftest import REPO, sample_set

SETTINGS = dict(n_init=1, max_iter=30, seed=5, split_trials=0)


@pytest.fixture(scope="module")
def data(thesis_model):
    ys, _ = sample_set(thesis_model, 4, 12, seed=17)  # 4 trajectories of a 3-state model
    return ys


@pytest.fixture(scope="module")
def local(data):
    return hmmlfm.select(data, states=[1, 3], folds=2, **SETTINGS)


def _numbers(sel):
    """Everything but the timings."""
    table = [{k: v for k, v in row.items() if k != "seconds"} for row in sel["table"]]
    results = [{k: v for k, v in r.items() if k != "seconds"} for r in sel["results"]]
    return table, results, sel["model"].to_json(), sel["chosen"]


def test_entries_are_fits_and_scores_by_hand_and_three_states_win(local, data):
    assert local["criterion"] == "heldout" and local["folds"] == 2
    assert [(r["states"], r["forces"]) for r in local["table"]] == [(1, 1), (3, 1)]
    for r in local["results"]:
        fold = r["task"]["fold"]
        train = [y for i, y in enumerate(data) if i % 2 != fold]
        test = [y for i, y in enumerate(data) if i % 2 == fold]
        m = hmmlfm.HmmLfm(r["task"]["states"], **SETTINGS).fit(train)
        scores = [m.score_details(y) for y in test]
        assert r["heldout_log_likelihood"] == sum(s["log_likelihood"] for s in scores)
        assert r["heldout_frames"] == sum(s["n_frames"] for s in scores)
    for row in local["table"]:
        mine = [r for r in local["results"] if r["task"]["states"] == row["states"]]
        per_fold = [r["heldout_log_likelihood"] / r["heldout_frames"]
                    for r in sorted(mine, key=lambda r: r["task"]["fold"])]
        assert row["per_fold"] == per_fold
        assert row["score"] == pytest.approx(np.mean(per_fold), rel=1e-14)
        assert row["sd"] == pytest.approx(np.std(per_fold, ddof=1), rel=1e-12)
    one, three = local["table"]
    assert three["score"] > one["score"] + 0.5, "3 states explain a 3-state model's data better"
    assert local["chosen"] == {"states": 3, "forces": 1} and three["chosen"]
    assert local["uses_all_states"] and three["states_used"] == 3
    # the chosen model is the fit of the chosen point to all the data
    full = hmmlfm.HmmLfm(3, **SETTINGS).fit(data)
    assert local["model"].to_json() == full.to_json()
    assert local["final_fit"]["task"]["fold"] is None


def test_a_thread_pool_executor_gives_the_same_numbers(local, data):
    with ThreadPoolExecutor(2) as pool:
        remote = hmmlfm.select(data, states=[1, 3], folds=2, executor=pool, **SETTINGS)
    assert _numbers(remote) == _numbers(local)


def test_bic_and_lengths(data):
    X = np.concatenate(data)
    sel = hmmlfm.select(X, lengths=[len(y) for y in data], states=2, forces=[1, 2],
                        criterion="bic", **SETTINGS)
    assert sel["folds"] == 0 and [r["task"]["fold"] for r in sel["results"]] == [None, None]
    bics = [r["bic"] for r in sel["results"]]
    assert [row["score"] for row in sel["table"]] == bics
    eligible = [row for row in sel["table"] if row["states_used"] == row["states"]]
    assert sel["chosen"]["forces"] == min(eligible, key=lambda r: r["score"])["forces"]
    with ThreadPoolExecutor(2) as pool:
        remote = hmmlfm.select(data, states=2, forces=[1, 2], criterion="bic", executor=pool,
                               **SETTINGS)
    assert _numbers(remote) == _numbers(sel)


def test_bad_arguments_raise_before_any_work(data):
    bad = [
        (dict(states=[]), "n_states"),
        (dict(states=[0, 2]), "n_states"),
        (dict(states="abc"), "states"),
        (dict(folds=5), "from 2 to 4"),
        (dict(folds=1), "from 2 to 4"),
        (dict(criterion="aic"), "heldout or bic"),
        (dict(n_states=3), "states= and forces="),
        (dict(max_iter=-1), "max_iter"),
        (dict(states=[-2, 3]), "whole numbers"),
        (dict(states=(x / 2 for x in (4, 5))), "whole numbers"),
        (dict(lengths=[]), "lengths is empty"),
    ]
    for kwargs, words in bad:
        with pytest.raises(hmmlfm.HmmLfmError, match=words):
            hmmlfm.select(data, **kwargs)
    with pytest.raises(hmmlfm.HmmLfmError, match="at least 2 sequences"):
        hmmlfm.select(data[:1], states=2)
    # one trajectory as a list of rows is one sequence, as for fit
    with pytest.raises(hmmlfm.HmmLfmError, match="at least 2 sequences"):
        hmmlfm.select(data[0].tolist(), states=2)


def test_a_dask_cluster_of_two_workers_gives_the_same_numbers(local, data):
    if os.environ.get("HMMLFM_REQUIRE_SHARED") == "1":
        import distributed  # CI installs it (scripts/test-python): no skip there
    else:
        distributed = pytest.importorskip("distributed", reason="dask.distributed not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = hmmlfm.select(data, states=[1, 3], folds=2, executor=client.get_executor(),
                               **SETTINGS)
        workers = client.run(os.getpid)
    assert len(workers) == 2 and os.getpid() not in workers.values()
    assert _numbers(remote) == _numbers(local)


def test_the_command_line_selects_the_same(local, data, tmp_path):
    """`hmmlfm select` on the same trajectories writes the same table and model."""
    binary = os.environ.get("HMMLFM_BIN")
    if not binary or not os.path.exists(binary):
        pytest.skip("HMMLFM_BIN not set (scripts/test-python sets it)")
    csv = tmp_path / "data.csv"
    with open(csv, "w") as f:
        f.write("sequence,y0,y1,y2,y3\n")
        for i, y in enumerate(data):
            for row in y:
                f.write(f"{i}," + ",".join(repr(float(v)) for v in row) + "\n")
    r = subprocess.run(
        [binary, "select", str(csv), "--states", "1,3", "--folds", "2", "--n-init", "1",
         "--max-iter", "30", "--seed", "5", "--split-trials", "0", "-o", str(tmp_path / "m.json"),
         "--table", str(tmp_path / "t.json")],
        capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    import json
    table = json.loads((tmp_path / "t.json").read_text())
    assert [row["score"] for row in table["rows"]] == [row["score"] for row in local["table"]]
    cli = hmmlfm.HmmLfm.load(tmp_path / "m.json")
    assert cli.score(data[0]) == local["model"].score(data[0])
