"""Type stubs of the extension module (host/python/src/lib.rs)."""

from os import PathLike
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str
MAX_CANDIDATES: int

ArrayLike = npt.ArrayLike
PathArg = Union[str, PathLike[str]]
Transitions = Union[tuple[ArrayLike, ArrayLike, ArrayLike], Mapping[str, ArrayLike]]
CandidateSpec = Union["Uniform", "Grid", "Discrete", ArrayLike]

class OodError(Exception):
    """A failure inside oodtool, ONNX Runtime or a plugin."""

class UsageError(OodError):
    """A bad argument or input file; the message says which."""

class AlphaNotCalibrated(UsageError):
    """The alpha was not calibrated for this detector."""

class InputFileError(UsageError):
    """A file that is not what it claims or cannot be read; the message names it."""

class PluginNotFound(UsageError):
    """No usable plugin of the detector's name where the filter looked."""

class PluginFailure(OodError):
    """A plugin failed inside (an error or a panic it returned)."""

class RuntimeUnavailable(OodError):
    """ONNX Runtime is missing, of the wrong version, or failed to start."""

class Uniform:
    """`k` candidates uniform within the bundle's bounds, drawn from (seed, state index)."""

    k: int
    seed: int
    def __init__(self, k: int, seed: int = 0) -> None: ...

class Grid:
    """`per_dim` values per control dimension over the bounds, both included (per_dim^Du controls)."""

    per_dim: int
    def __init__(self, per_dim: int) -> None: ...

class Discrete:
    """The bundle's declared discrete control set."""

    def __init__(self) -> None: ...

class Decision:
    """One step of the safety filter."""

    control: npt.NDArray[np.float32]
    chosen: Optional[int]
    reference_rejected: bool
    reference_score: float
    reference_p_value: float
    candidates: npt.NDArray[np.float32]
    candidate_scores: npt.NDArray[np.float32]
    best_candidate: int
    best_score: float
    tau: float
    all_ood: bool
    needs_fallback: bool
    warnings: list[str]
    monitor: Optional[dict[str, Any]]

class Observer:
    """One episode's raw observations to latents; one thread at a time."""

    def observe(self, obs: Union[ArrayLike, Sequence[ArrayLike]], u_prev: ArrayLike) -> npt.NDArray[np.float32]: ...
    def reset(self) -> None: ...

class Filter:
    """A bundle, a detector and its calibration, bound together; share one per process."""

    dz: int
    du: int
    plugin: str
    bundle_sha256: str
    alphas: list[float]
    notes: list[str]
    @staticmethod
    def open(
        bundle: PathArg,
        detector: PathArg,
        *,
        plugin_dirs: Optional[Sequence[PathArg]] = None,
        onnx_threads: int = 1,
        surrogate_threads: int = 1,
        allow_unbound_detector: bool = False,
        allow_infinite_threshold: bool = False,
        out_of_bounds: str = "reject",
        monitor: Optional[Mapping[str, Any]] = None,
    ) -> "Filter": ...
    @staticmethod
    def fit(
        bundle: PathArg,
        plugin: str,
        train: Transitions,
        calibration: Transitions,
        alphas: Sequence[float],
        *,
        config: Optional[Mapping[str, Any]] = None,
        seed: int = 0,
        plugin_dirs: Optional[Sequence[PathArg]] = None,
        onnx_threads: int = 1,
        surrogate_threads: int = 1,
        allow_infinite_threshold: bool = False,
        out_of_bounds: str = "reject",
    ) -> "Filter": ...
    def monitor_state(self) -> Optional[str]: ...
    def restore_monitor(self, state: str) -> None: ...
    def reset_monitor(self) -> None: ...
    def threshold(self, alpha: float) -> float: ...
    def p_value(self, score: float) -> float: ...
    def score_controls(self, z: ArrayLike, candidates: CandidateSpec, alpha: float) -> dict[str, Any]: ...
    def filter(self, z: ArrayLike, u_ref: ArrayLike, candidates: CandidateSpec, alpha: float) -> Decision: ...
    def filter_batch(
        self, z: ArrayLike, u_ref: ArrayLike, candidates: CandidateSpec, alpha: float
    ) -> list[Decision]: ...
    def filter_ahead(
        self, z: ArrayLike, u_ref: ArrayLike, candidates: CandidateSpec, alpha: float, horizon: int, rollout: str = "held"
    ) -> Decision: ...
    def in_avoid_set(self, z: ArrayLike, candidates: CandidateSpec, alpha: float) -> tuple[bool, int, float]: ...
    def observer(self) -> Observer: ...

class Monitor:
    """The filter's guarantee watched online: a conformal test martingale on the executed transitions."""

    aci_tau: Optional[float]
    def __init__(
        self,
        filter: Filter,
        *,
        martingale: str = "mixture",
        eps: float = 0.5,
        jump_rate: float = 0.01,
        delta: float = 0.01,
        seed: int = 0,
        reference: str = "online",
        change_threshold: Optional[float] = None,
        aci_gamma: Optional[float] = None,
        aci_alpha: float = 0.1,
        calibration: Optional[ArrayLike] = None,
    ) -> None: ...
    def update(self, step: Union[Decision, float]) -> dict[str, Any]: ...
    def update_p_value(self, p: float) -> dict[str, Any]: ...
    def reset(self) -> None: ...
    def state(self) -> str: ...
    @staticmethod
    def restore(filter: Filter, state: str) -> "Monitor": ...

def use_onnxruntime(path: PathArg) -> None: ...
def use_package_plugins(dirs: Sequence[PathArg]) -> None: ...
