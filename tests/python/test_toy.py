"""The toy reference values of shared/vectors/model/toy reproduced from Python: per-sequence
log-likelihoods (<= 1e-8 relative) and Viterbi paths of the original code's trained model,
in its "joint" mode and in "condition" mode."""

import csv
import json

import numpy as np
import pytest

import hmmlfm


def read_train(path):
    """train.csv (sequence,frame,y0..y3) as one (T, 4) array per sequence, in order."""
    seqs = {}
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows)
        assert header[:2] == ["sequence", "frame"]
        for r in rows:
            seqs.setdefault(int(r[0]), []).append([float(x) for x in r[2:]])
    return [np.array(seqs[k]) for k in sorted(seqs)]


@pytest.fixture(scope="module")
def toy(shared):
    d = shared / "vectors/model/toy"
    text = (d / "model_pretrained.json").read_text()
    return text, read_train(d / "train.csv"), d


@pytest.mark.parametrize(
    "mode, reference", [("joint", "reference_train.json"), ("condition", "reference_train_condition.json")]
)
def test_scores_and_viterbi_paths_match_the_reference(toy, mode, reference):
    text, seqs, d = toy
    doc = json.loads(text)
    assert doc["first_point"] == "joint"
    doc["first_point"] = mode
    model = hmmlfm.HmmLfm.from_json(json.dumps(doc))
    assert model.first_point == mode
    ref = json.loads((d / reference).read_text())
    lls = ref["loglik_per_sequence"]
    assert len(seqs) == len(lls) == 10
    worst = 0.0
    for i, y in enumerate(seqs):
        assert y.shape == (381, 4)
        ll = model.score(y)
        rel = abs(ll - lls[i]) / abs(lls[i])
        worst = max(worst, rel)
        assert rel <= 1e-8, f"sequence {i}: {ll} vs {lls[i]}"
        path = model.segment(y)
        assert path.dtype == np.int64 and path.shape == (20,)
        assert path.tolist() == ref["viterbi"][i], f"Viterbi path of sequence {i}"
    print(f"{mode}: worst per-sequence relative error {worst:.2e}")


def test_posteriors_match_the_reference_for_the_first_sequence(toy):
    text, seqs, d = toy
    model = hmmlfm.HmmLfm.from_json(text)
    ref = json.loads((d / "reference_train.json").read_text())
    gamma = model.posteriors(seqs[0])
    assert gamma.shape == (20, 3)
    np.testing.assert_allclose(gamma.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gamma, np.array(ref["first_sequence"]["gamma"]), rtol=0, atol=1e-8)
