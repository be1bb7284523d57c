"""Hidden Markov models whose states are latent force models (HMM-LFM).

Segment movement data (joint angles, robot joints) into motor primitives:

    import hmmlfm
    model = hmmlfm.HmmLfm(n_states=3)
    report = model.fit([Y1, Y2])   # each Y_i a (T_i, D) array of joint angles
    states = model.segment(Y3)     # one state per segment of 20 frames

- ``HmmLfm``: fit, segment, posteriors, score, sample, JSON (``to_json``, ``from_json``,
  ``load``, ``save``) and pickling.
- ``lfm_covariance``: the noise-free LFM covariance K_ff on a time-major interleaved grid.
- ``classify``: one model per class; the label, likelihoods and posterior of each trajectory.
- ``select``: the numbers of states and forces by cross-validation or BIC over a grid, on
  this machine or on any ``concurrent.futures.Executor`` (a Dask cluster, a Ray pool).
- ``read_amc``, ``read_csv``: the command line's readers of CMU AMC and CSV files.
- ``HmmLfmError``: raised for every invalid input (a ``ValueError`` subclass).

The mathematics is the Rust crate ``lfm-kernel``; this package is a thin layer over it.
"""

import json as _json

import numpy as _np

from . import _hmmlfm
from ._hmmlfm import (
    DEFAULTS,
    HmmLfm,
    HmmLfmError,
    __version__,
    classify,
    lfm_covariance,
    read_amc,
    read_csv,
)

__all__ = ["DEFAULTS", "HmmLfm", "HmmLfmError", "classify", "lfm_covariance", "read_amc",
           "read_csv", "select", "__version__"]


def _grid(values, name):
    if isinstance(values, (int, _np.integer)) and not isinstance(values, bool):
        values = [values]
    try:
        values = list(values)
        out = [int(v) for v in values]
    except (TypeError, ValueError):
        raise HmmLfmError(
            f"{name} must be a whole number or a list (or range) of them, got {values!r}"
        ) from None
    if any(isinstance(v, bool) or int(v) != v or v < 0 for v in values):
        raise HmmLfmError(f"{name} must hold whole numbers >= 1, got {values!r}")
    return out


def _trajectories(Ys, lengths):
    if lengths is not None:
        X = _np.asarray(Ys, dtype=float)
        lengths = [int(n) for n in lengths]
        if not lengths:
            raise HmmLfmError("lengths is empty: expected the frame count of every trajectory")
        ends = _np.cumsum(lengths)
        if X.ndim != 2 or ends[-1] != len(X):
            raise HmmLfmError(
                f"lengths sum to {ends[-1]} frames but Ys has {len(X)}: expected one (T, D) "
                "array of the concatenated trajectories"
            )
        return _np.split(X, ends[:-1])
    if isinstance(Ys, _np.ndarray) and Ys.ndim == 2:
        return [Ys]
    Ys = list(Ys)
    if Ys and _np.ndim(Ys[0]) <= 1:
        # one trajectory given as a list of rows, as fit() reads it
        return [_np.asarray(Ys, dtype=float)]
    return [_np.asarray(Y, dtype=float) for Y in Ys]


def _select_task(Ys, settings, task):
    """One fit of a selection (runs on a worker: a module-level function, so that executors
    can pickle it): ``(result JSON, model JSON or None)``."""
    return _hmmlfm._select_run(HmmLfm(1, **settings), Ys, task)


def select(Ys, states=range(2, 7), forces=1, folds=None, criterion="heldout", executor=None,
           lengths=None, **settings):
    """Choose the numbers of states and forces: fit every point of ``states`` × ``forces``,
    compare the points, and fit the chosen one to all the data (``hmmlfm select`` of the
    command line, with the same numbers).

    ``criterion="heldout"``: K-fold cross-validation over the trajectories (trajectory i is
    held out in fold i mod K; ``folds`` defaults to 5, or one per trajectory when fewer),
    scored by the held-out log-likelihood per frame in the data's units, mean and sd over the
    folds. ``criterion="bic"``: one fit per point to all the data, scored by its BIC. The
    chosen point has the best score among the points whose every fit used all its states.

    ``settings`` are ``HmmLfm`` constructor arguments (``n_init``, ``max_iter``, ``seed``,
    ``segment_len``, …) used by every fit. Without ``executor`` the fits run in parallel on this
    machine; with one (any ``concurrent.futures.Executor``, e.g. a Dask
    ``distributed.Client(...).get_executor()``) every fit is submitted to it, tasks and results
    travelling as JSON; the numbers are the same either way.

    Returns a dict: ``model`` (the chosen point fitted to all the data), ``chosen``
    (``{"states", "forces"}``), ``table`` (one dict per point: ``states``, ``forces``,
    ``score``, ``sd``, ``per_fold``, ``states_used``, ``converged``, ``fits``, ``seconds``,
    ``chosen``), ``criterion``, ``folds``, ``uses_all_states``, ``results`` (every fit) and
    ``final_fit`` (the chosen point's fit to all the data).
    """
    for key in ("n_states", "n_components", "n_forces"):
        if key in settings:
            raise HmmLfmError(
                f"select: {key} is what the grid chooses; give states= and forces= instead"
            )
    HmmLfm(1, **settings)  # the settings are checked before any work
    Ys = _trajectories(Ys, lengths)
    plan = _hmmlfm._select_plan(_grid(states, "states"), _grid(forces, "forces"), folds,
                                criterion, len(Ys))
    if executor is None:
        summary, results, final, model = _hmmlfm._select_local(HmmLfm(1, **settings), Ys, plan)
        summary = _json.loads(summary)
    else:
        tasks = [_json.dumps(t) for t in _json.loads(plan)["tasks"]]
        n = len(tasks)
        outs = list(executor.map(_select_task, [Ys] * n, [settings] * n, tasks))
        results = [r for r, _ in outs]
        done = _json.loads(_hmmlfm._select_summary(plan, results))
        summary = done["summary"]
        if summary["criterion"] == "bic":
            row = summary["rows"][summary["best"]]
            final, model = next(
                (r, m) for r, m in outs
                if _json.loads(r)["task"]["states"] == row["states"]
                and _json.loads(r)["task"]["forces"] == row["forces"]
            )
        else:
            final, model = executor.submit(
                _select_task, Ys, settings, _json.dumps(done["final_task"])).result()
    best = summary["best"]
    table = [dict(row, chosen=(i == best)) for i, row in enumerate(summary["rows"])]
    return {
        "model": HmmLfm.from_json(model),
        "chosen": {"states": table[best]["states"], "forces": table[best]["forces"]},
        "table": table,
        "criterion": summary["criterion"],
        "folds": _json.loads(plan)["plan"]["folds"],
        "uses_all_states": summary["uses_all_states"],
        "results": [_json.loads(r) for r in results],
        "final_fit": _json.loads(final),
    }
