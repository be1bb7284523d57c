"""Type stubs of hmmlfm (the native module ``hmmlfm._hmmlfm``, re-exported here)."""

import concurrent.futures
import os
from typing import (Any, Callable, Iterable, Literal, Mapping, Optional, Sequence, Tuple, TypedDict,
                    Union, final)

import numpy as np
import numpy.typing as npt

__version__: str
__all__ = ["DEFAULTS", "HmmLfm", "HmmLfmError", "classify", "lfm_covariance", "read_amc",
           "read_csv", "select", "__version__"]

DEFAULTS: dict[str, Any]
"""The library's default of every constructor argument."""

_Termination = Literal["converged", "max-iter", "stopped", "objective-decreased", "m-step-failed", "screened"]

_ArrayLike = npt.ArrayLike
_Path = Union[str, "os.PathLike[str]"]

class HmmLfmError(ValueError):
    """Raised for invalid inputs, invalid models and failures of the library."""

class _Progress(TypedDict):
    """What the fit callback receives after every EM iteration."""

    restart: int
    iteration: int
    log_likelihood: float
    objective: float
    relative_improvement: Optional[float]
    stage: Literal["em", "fixed_start"]

class _RestartSummary(TypedDict):
    termination: _Termination
    iterations: int
    objective: float
    state_weights: list[float]
    agreement: float
    repairs: int
    rejected_splits: int
    extrapolations: int

class _Repair(TypedDict):
    """One repair of a collapsed state, or an accepted split trial (``split``)."""

    iteration: int
    state: int
    responsibility: float
    donor: int
    segments: int
    moved: bool
    objective_before: float
    objective_after: float
    split: bool

class _FitReport(TypedDict):
    """What ``HmmLfm.fit`` returns (a plain dict at run time)."""

    log_likelihood: float
    log_prior: float
    iterations: int
    termination: _Termination
    history: list[float]
    objective_history: list[float]
    aic: float
    bic: float
    n_free_params: int
    n_segments: int
    n_observations: int
    n_values: int
    n_missing: int
    restart: int
    restarts: list[_RestartSummary]
    best_reached: int
    repairs: list[_Repair]
    warnings: list[dict[str, Any]]
    seed: int

class _FitInfo(TypedDict):
    """The fit summary stored in the model JSON (``fit`` field)."""

    log_likelihood: float
    n_values: Optional[int]
    n_missing: int
    iterations: int
    termination: _Termination
    history: list[float]
    seed: int
    aic: float
    bic: float
    units: Literal["data", "model"]

class _ScoreDetails(TypedDict):
    """What ``HmmLfm.score_details`` returns (a plain dict at run time)."""

    log_likelihood: float
    n_segments: int
    n_frames: int
    n_values: int
    per_frame: float
    per_segment: npt.NDArray[np.float64]

class _Segmentation(TypedDict):
    """What ``HmmLfm.segmentation`` returns (a plain dict at run time)."""

    states: npt.NDArray[np.int64]
    start_frames: npt.NDArray[np.int64]
    end_frames: npt.NDArray[np.int64]
    log_probability: float

class _Durations(TypedDict):
    """What ``HmmLfm.durations`` returns (a plain dict at run time)."""

    min: int
    max: int
    pmf: npt.NDArray[np.float64]

class _OutputPrediction(TypedDict):
    """What ``HmmLfm.predict_outputs`` returns (a plain dict at run time)."""

    mean: npt.NDArray[np.float64]
    sd: npt.NDArray[np.float64]
    sd_noise_free: npt.NDArray[np.float64]
    states: npt.NDArray[np.int64]
    segment_states: npt.NDArray[np.int64]
    segment_starts: npt.NDArray[np.int64]
    log_probability: float

@final
class HmmLfm:
    """A hidden Markov model whose states are second-order latent force models.

    Every invalid input raises ``HmmLfmError`` naming the argument. Parameters are in model
    units (data divided by ``input_scale``). Methods other than ``fit`` need a fitted (or
    loaded) model and raise ``HmmLfmError("model is not fitted ...")`` otherwise.
    """

    def __new__(
        cls,
        n_states: Optional[int] = None,
        n_forces: int = 1,
        segment_len: Union[int, Tuple[int, int]] = 20,
        times: Tuple[float, float] = (0.1, 5.1),
        first_point: Literal["condition", "joint"] = "condition",
        scale: Union[Literal["max-abs", "none"], float] = "max-abs",
        n_init: Optional[int] = None,
        max_iter: int = 100,
        tol: float = 1e-6,
        seed: Optional[int] = None,
        outputs: Optional[Sequence[str]] = None,
        fix: Optional[Mapping[str, float]] = None,
        tie: Optional[Sequence[Union[str, Sequence[str]]]] = None,
        prior: Literal["default", "none"] = "default",
        repair_share: float = 0.25,
        split_trials: int = 1,
        learn_start: bool = True,
        max_init: Optional[int] = None,
        screen_iter: int = 3,
        n_components: Optional[int] = None,
    ) -> "HmmLfm": ...
    def fit(
        self,
        X: Union[_ArrayLike, Sequence[_ArrayLike]],
        lengths: Optional[Sequence[int]] = None,
        callback: Optional[Callable[[_Progress], object]] = None,
    ) -> "HmmLfm":
        """Fits to trajectories (a list, or one array split by ``lengths``); returns self."""
    @property
    def fit_report_(self) -> Optional[_FitReport]:
        """The report of the last fit."""
    def predict(
        self, X: Union[_ArrayLike, Sequence[_ArrayLike]], lengths: Optional[Sequence[int]] = None
    ) -> npt.NDArray[np.int64]:
        """The Viterbi state of every frame (a shared frame belongs to the later segment)."""
    def predict_proba(
        self, X: Union[_ArrayLike, Sequence[_ArrayLike]], lengths: Optional[Sequence[int]] = None
    ) -> npt.NDArray[np.float64]:
        """Posterior state probabilities of every frame, shape (frames, K)."""
    def score_samples(
        self, X: Union[_ArrayLike, Sequence[_ArrayLike]], lengths: Optional[Sequence[int]] = None
    ) -> Tuple[float, npt.NDArray[np.float64]]:
        """(log p(X), per-frame posteriors)."""
    def decode(
        self,
        X: Union[_ArrayLike, Sequence[_ArrayLike]],
        lengths: Optional[Sequence[int]] = None,
        algorithm: Literal["viterbi", "map"] = "viterbi",
    ) -> Tuple[float, npt.NDArray[np.int64]]:
        """(log probability, one state per frame)."""
    def segment(
        self, Y: Union[_ArrayLike, Sequence[_ArrayLike]]
    ) -> Union[npt.NDArray[np.int64], list[npt.NDArray[np.int64]]]:
        """The Viterbi state of every segment of a (T, D) trajectory, shape (N,)."""
    def segmentation(
        self, Y: Union[_ArrayLike, Sequence[_ArrayLike]]
    ) -> Union[_Segmentation, list[_Segmentation]]:
        """The Viterbi path with every segment's first and last frame."""
    def posteriors(
        self, Y: Union[_ArrayLike, Sequence[_ArrayLike]]
    ) -> Union[npt.NDArray[np.float64], list[npt.NDArray[np.float64]]]:
        """Posterior state probabilities of every segment, shape (N, K)."""
    def score(
        self, Y: Union[_ArrayLike, Sequence[_ArrayLike]], lengths: Optional[Sequence[int]] = None
    ) -> float:
        """log p(Y) of the data in their units, in the model's first_point mode."""
    def score_details(
        self, Y: Union[_ArrayLike, Sequence[_ArrayLike]]
    ) -> Union[_ScoreDetails, list[_ScoreDetails]]:
        """score with the segments, frames and values it covers and per-segment figures."""
    def predict_outputs(
        self,
        Y: Union[_ArrayLike, Sequence[_ArrayLike]],
        missing: Optional[Union[str, Sequence[Union[str, int]]]] = None,
    ) -> Union[_OutputPrediction, list[_OutputPrediction]]:
        """Per-frame predictive mean and sd of every output, ``missing`` outputs unobserved."""
    def covariance(
        self, state: int, conditional: bool = False, correlation: bool = False
    ) -> npt.NDArray[np.float64]:
        """A state's covariance of one segment (time-major entries), the data's squared units."""
    def sample(
        self, n_segments: int, seed: Optional[int] = None
    ) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
        """(Y, states): Y of shape (n_segments*(S-1)+1, D) in user units, states (n_segments,)."""
    def to_json(self) -> str:
        """The model JSON (the command line's model files)."""
    @classmethod
    def from_json(cls, s: str) -> "HmmLfm":
        """A model from its JSON."""
    @classmethod
    def load(cls, path: _Path) -> "HmmLfm":
        """A model from a JSON file."""
    def save(self, path: _Path) -> None:
        """Writes the model JSON to a file atomically."""
    def __reduce__(self) -> Tuple[Any, Tuple[Any, ...], Optional[str]]: ...
    def __setstate__(self, state: str) -> None: ...
    @property
    def is_fitted(self) -> bool: ...
    @property
    def n_states(self) -> int:
        """K."""
    @property
    def n_forces(self) -> int:
        """Q."""
    @property
    def segment_len(self) -> Union[int, Tuple[int, int]]:
        """S, or (min, max) for variable-length segments."""
    @property
    def durations(self) -> Optional[_Durations]:
        """Per-state segment durations (variable-length segments only)."""
    @property
    def n_outputs(self) -> int:
        """D (fitted models only)."""
    @property
    def first_point(self) -> Literal["condition", "joint"]: ...
    @property
    def outputs(self) -> Optional[list[str]]: ...
    @property
    def input_scale(self) -> float: ...
    @property
    def sample_locations(self) -> npt.NDArray[np.float64]:
        """χ, shape (S,)."""
    @property
    def n_components(self) -> int:
        """hmmlearn's name for n_states."""
    @property
    def startprob_(self) -> npt.NDArray[np.float64]:
        """hmmlearn's name for initial_probs."""
    @property
    def transmat_(self) -> npt.NDArray[np.float64]:
        """hmmlearn's name for transition_matrix."""
    @property
    def initial_probs(self) -> npt.NDArray[np.float64]:
        """π, shape (K,)."""
    @property
    def transition_matrix(self) -> npt.NDArray[np.float64]:
        """A, shape (K, K)."""
    @property
    def spring(self) -> npt.NDArray[np.float64]:
        """B, shape (K, D)."""
    @property
    def damper(self) -> npt.NDArray[np.float64]:
        """C, shape (K, D)."""
    @property
    def sensitivity(self) -> npt.NDArray[np.float64]:
        """S, shape (K, D, Q)."""
    @property
    def lengthscale(self) -> npt.NDArray[np.float64]:
        """l, shape (K, Q)."""
    @property
    def noise_var(self) -> npt.NDArray[np.float64]:
        """σ², shape (K, D)."""
    @property
    def fit_info(self) -> Optional[_FitInfo]: ...

def lfm_covariance(
    spring: _ArrayLike,
    damper: _ArrayLike,
    sensitivity: _ArrayLike,
    lengthscale: _ArrayLike,
    t: _ArrayLike,
    tp: Optional[_ArrayLike] = None,
) -> npt.NDArray[np.float64]:
    """Noise-free K_ff, shape (len(t)*D, len(tp)*D), row i*D + d = output d at t[i]."""

class _Classification(TypedDict):
    """One entry of what ``classify`` returns (a plain dict at run time)."""

    label: str
    log_likelihood: dict[str, float]
    per_frame: dict[str, float]
    posterior: dict[str, float]
    n_frames: int

def classify(
    models: Union[Mapping[str, HmmLfm], Sequence[Tuple[str, HmmLfm]]],
    Ys: Union[_ArrayLike, Sequence[_ArrayLike]],
    class_prior: Optional[Mapping[str, float]] = None,
) -> list[_Classification]:
    """The model of largest posterior for each trajectory, with likelihoods and posteriors."""

class _Read(TypedDict):
    """What ``read_amc`` and ``read_csv`` return (a plain dict at run time)."""

    Y: list[npt.NDArray[np.float64]]
    names: list[str]
    outputs: list[str]
    frame_rate: Optional[float]
    warnings: list[str]

def read_amc(
    path: _Path,
    joints: Optional[Union[str, Sequence[str]]] = None,
    asf: Optional[_Path] = None,
    resample: Optional[float] = None,
    amc_rate: float = 120.0,
    skip_frames: int = 0,
) -> _Read:
    """A CMU AMC file read as the command line reads it."""

def read_csv(
    path: _Path,
    columns: Optional[Union[str, Sequence[str]]] = None,
    resample: Optional[float] = None,
    skip_frames: int = 0,
) -> _Read:
    """A trajectory CSV read as the command line reads it (one array per sequence)."""

class _SelectRow(TypedDict):
    states: int
    forces: int
    score: float
    sd: Optional[float]
    per_fold: list[float]
    states_used: int
    converged: int
    fits: int
    seconds: float
    chosen: bool

class _Selection(TypedDict):
    """What ``select`` returns (a plain dict at run time)."""

    model: HmmLfm
    chosen: dict[str, int]
    table: list[_SelectRow]
    criterion: Literal["heldout", "bic"]
    folds: int
    uses_all_states: bool
    results: list[dict[str, Any]]
    final_fit: dict[str, Any]

def select(
    Ys: Union[_ArrayLike, Sequence[_ArrayLike]],
    states: Union[int, Iterable[int]] = ...,
    forces: Union[int, Iterable[int]] = 1,
    folds: Optional[int] = None,
    criterion: Literal["heldout", "bic"] = "heldout",
    executor: Optional[concurrent.futures.Executor] = None,
    lengths: Optional[Sequence[int]] = None,
    **settings: Any,
) -> _Selection:
    """The numbers of states and forces chosen by cross-validation or BIC over a grid."""
