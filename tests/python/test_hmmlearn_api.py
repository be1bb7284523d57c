"""hmmlearn's conventions (docs: crates/py/README.md, "hmmlearn names"): every mapped name, on
data sampled from the thesis' synthetic model, against the per-segment methods."""

import numpy as np
import pytest

import hmmlfm
from conftest import sample_set


def per_frame(per_segment, n_frames, s=20):
    """A frame's segment: a frame shared by two segments belongs to the later one, trailing
    frames to the last."""
    return np.array([per_segment[min(f // (s - 1), len(per_segment) - 1)] for f in range(n_frames)])


def test_a_hmmlearn_style_script_runs_unchanged(thesis_model):
    ys, _ = sample_set(thesis_model, 3, 8, seed=11)
    ys[1] = ys[1][:-5]  # trailing frames after the last whole segment
    X = np.concatenate(ys)
    lengths = [len(y) for y in ys]

    model = hmmlfm.HmmLfm(n_components=3, n_init=1, max_iter=20, seed=0)
    assert model.fit(X, lengths) is model
    assert model.fit_report_["n_segments"] == sum((n - 1) // 19 for n in lengths)
    assert model.n_components == model.n_states == 3

    states = model.predict(X, lengths)
    proba = model.predict_proba(X, lengths)
    assert states.shape == (len(X),) and states.dtype == np.int64
    assert proba.shape == (len(X), 3)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, rtol=1e-12)
    # one state per frame, from the segments
    offset = 0
    for y in ys:
        n = len(y)
        np.testing.assert_array_equal(states[offset:offset + n], per_frame(model.segment(y), n))
        np.testing.assert_array_equal(proba[offset:offset + n],
                                      model.posteriors(y)[[min(f // 19, (n - 1) // 19 - 1)
                                                           for f in range(n)]])
        offset += n

    total = sum(model.score(y) for y in ys)
    assert model.score(X, lengths) == pytest.approx(total, rel=1e-12)
    logprob, post = model.score_samples(X, lengths)
    assert logprob == pytest.approx(total, rel=1e-12)
    np.testing.assert_array_equal(post, proba)

    lp, path = model.decode(X, lengths)
    np.testing.assert_array_equal(path, states)
    assert lp <= logprob  # log p(X, z*) <= log p(X)
    lp_map, path_map = model.decode(X, lengths, algorithm="map")
    assert lp_map == pytest.approx(logprob, rel=1e-12)
    np.testing.assert_array_equal(path_map, proba.argmax(axis=1))

    np.testing.assert_array_equal(model.startprob_, model.initial_probs)
    np.testing.assert_array_equal(model.transmat_, model.transition_matrix)
    np.testing.assert_allclose(model.transmat_.sum(axis=1), 1.0, rtol=1e-12)
    Y, Z = model.sample(5, seed=1)
    assert Y.shape == (5 * 19 + 1, 4) and Z.shape == (5,)

    # a list of trajectories means the same as X with lengths
    np.testing.assert_array_equal(model.predict(ys), states)
    assert model.score(ys) == model.score(X, lengths)
    segs = model.segment(ys)
    assert isinstance(segs, list) and len(segs) == 3
    np.testing.assert_array_equal(segs[2], model.segment(ys[2]))
    details = model.score_details(ys)
    assert [d["n_segments"] for d in details] == [len(s) for s in segs]
    assert len(model.predict_outputs(ys, missing=[3])) == 3
    # fitting a list gives the same model as X with lengths
    again = hmmlfm.HmmLfm(n_components=3, n_init=1, max_iter=20, seed=0).fit(ys)
    assert again.to_json() == model.to_json()


def test_hmmlearn_arguments_are_checked(thesis_model):
    ys, _ = sample_set(thesis_model, 2, 4, seed=3)
    X = np.concatenate(ys)
    with pytest.raises(hmmlfm.HmmLfmError, match="lengths sum to 100 frames but X has 154"):
        thesis_model.predict(X, [50, 50])
    with pytest.raises(hmmlfm.HmmLfmError, match="fewer than one segment"):
        thesis_model.predict(X, [144, 10])
    with pytest.raises(hmmlfm.HmmLfmError, match="not with a list"):
        thesis_model.score(ys, [77, 77])
    with pytest.raises(hmmlfm.HmmLfmError, match='"viterbi" or "map"'):
        thesis_model.decode(X, algorithm="forward")
    with pytest.raises(hmmlfm.HmmLfmError, match="n_states=2 and n_components=3 disagree"):
        hmmlfm.HmmLfm(2, n_components=3)
    with pytest.raises(hmmlfm.HmmLfmError, match="number of states is required"):
        hmmlfm.HmmLfm()
    assert hmmlfm.HmmLfm(3, n_components=3).n_components == 3
    assert hmmlfm.HmmLfm(2).fit_report_ is None
