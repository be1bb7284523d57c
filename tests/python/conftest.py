"""Shared helpers of the hmmlfm Python tests.

Tests that need the reference data use the ``shared`` fixture: the folder ``<repo>/../shared``
or ``$HMMLFM_SHARED``. When it is absent they are skipped with a message, unless
``HMMLFM_REQUIRE_SHARED=1`` (CI), in which case they fail.
"""

import itertools
import json
import os
from pathlib import Path

import numpy as np
import pytest

import hmmlfm

REPO = Path(__file__).resolve().parents[2]


def _shared_dir():
    env = os.environ.get("HMMLFM_SHARED")
    d = Path(env) if env else REPO.parent / "shared"
    if (d / "vectors").is_dir():
        return d
    if os.environ.get("HMMLFM_REQUIRE_SHARED") == "1":
        pytest.fail(f"HMMLFM_REQUIRE_SHARED=1 but the shared folder {d} is missing")
    pytest.skip(f"shared folder {d} not found (set HMMLFM_SHARED to point at it)")


@pytest.fixture(scope="session")
def shared():
    return _shared_dir()


def linspace(a, b, n):
    return [a + (b - a) * i / (n - 1) for i in range(n)]


def thesis_model_dict(first_point="condition"):
    """The thesis' synthetic generating model (§7.1, Table 1), as in
    crates/lfm-kernel/tests/common/thesis.rs: 3 states, 4 outputs, 1 force."""
    springs = [[3.0, 1.0, 2.5, 10.0], [1.0, 3.5, 9.0, 5.0], [5.0, 8.0, 4.5, 1.0]]
    dampers = [[1.0, 3.0, 7.5, 10.0], [3.0, 10.0, 0.5, 0.1], [6.0, 5.0, 4.0, 9.0]]
    lengthscales = [10.0, 2.0, 5.0]
    noise = [5e-4, 5e-3, 2.5e-3, 8e-4]
    return {
        "format": "hmmlfm-model",
        "version": 1,
        "outputs": ["y0", "y1", "y2", "y3"],
        "sample_locations": linspace(0.1, 5.1, 20),
        "first_point": first_point,
        "input_scale": 1.0,
        "initial_probs": [0.1, 0.3, 0.6],
        "transition_matrix": [[0.8, 0.1, 0.1], [0.6, 0.3, 0.1], [0.3, 0.2, 0.5]],
        "states": [
            {
                "spring": springs[k],
                "damper": dampers[k],
                "sensitivity": [[1.0]] * 4,
                "lengthscale": [lengthscales[k]],
                "noise_var": noise,
            }
            for k in range(3)
        ],
    }


@pytest.fixture(scope="session")
def thesis_model():
    return hmmlfm.HmmLfm.from_json(json.dumps(thesis_model_dict()))


def sample_set(model, n, n_segments, seed):
    """``n`` sampled trajectories (and their states), seeded."""
    ys, zs = [], []
    for i in range(n):
        y, z = model.sample(n_segments, seed=seed * 1_000_003 + i)
        ys.append(y)
        zs.append(z)
    return ys, zs


def best_permutation_accuracy(decoded, truth, k):
    """Fraction of segments labelled correctly under the best relabelling of the states."""
    d = np.concatenate(decoded)
    t = np.concatenate(truth)
    return max(np.mean(np.asarray(p)[t] == d) for p in itertools.permutations(range(k)))


@pytest.fixture(scope="session")
def fitted():
    """A model fitted from Python on data sampled from the thesis model (a few sequences,
    few EM iterations: shared by the tests that only need *a* fitted model)."""
    truth = hmmlfm.HmmLfm.from_json(json.dumps(thesis_model_dict()))
    train, _ = sample_set(truth, 3, 10, seed=7)
    model = hmmlfm.HmmLfm(3, n_init=1, max_iter=5, seed=3)
    model.fit(train)
    test, _ = sample_set(truth, 2, 10, seed=8)
    return model, test
