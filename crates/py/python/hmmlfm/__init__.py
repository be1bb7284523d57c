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
- ``read_amc``, ``read_csv``: the command line's readers of CMU AMC and CSV files.
- ``HmmLfmError``: raised for every invalid input (a ``ValueError`` subclass).

The mathematics is the Rust crate ``lfm-kernel``; this package is a thin layer over it.
"""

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
           "read_csv", "__version__"]
