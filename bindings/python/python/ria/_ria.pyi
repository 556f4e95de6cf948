from os import PathLike
from typing import Any, Callable, Optional, Sequence, TypedDict, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike[str]]
_Array = npt.ArrayLike

class Explanation(TypedDict):
    sentence: str
    words: list[str]
    log_probs: list[float]
    attention: list[npt.NDArray[np.float32]]
    reasons: list[str]
    actions: list[str]
    warning: Union[str, None]
    method: str
    maps: list[npt.NDArray[np.float32]]
    reason_maps: list[ReasonMap]

class ReasonMap(TypedDict):
    reason: str
    words: tuple[int, int]
    map: npt.NDArray[np.float32]

class Attributions(TypedDict, total=False):
    method: str
    tokens: list[int]
    words: list[str]
    input: npt.NDArray[np.float32]
    baseline: npt.NDArray[np.float32]
    output_change: list[float]
    attributions: list[npt.NDArray[Any]]

class Model:
    """A ria checkpoint in memory: its configuration, parameters and explanations."""
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def familiarity(self) -> bool: ...
    def named_parameters(self) -> dict[str, npt.NDArray[np.float32]]: ...
    def explain(
        self,
        image: Union[_Path, npt.NDArray[np.uint8]],
        beam: int = 1,
        method: str = "attention",
        ig_steps: int = 32,
    ) -> Explanation: ...
    def attributions(
        self,
        image: Union[_Path, npt.NDArray[np.uint8]],
        method: str,
        ig_steps: int = 32,
    ) -> Attributions: ...

def load(path: _Path) -> Model: ...
def from_state_dict(state_dict: dict[str, _Array], config: dict[str, Any]) -> Model: ...

# The keywords are the commands' flags, underscores for dashes; defaults are theirs
# (`ria eval --help`, `ria audit --help`, `ria baselines --help`).
def eval(
    model: Model,
    data: _Path,
    *,
    split: str = ...,
    split_mode: str = ...,
    seed: int = ...,
    strict_images: bool = ...,
    batch_size: int = ...,
    beam: int = ...,
    bootstrap: int = ...,
    progress: bool = True,
) -> dict[str, Any]: ...
def audit(
    model: Model,
    data: _Path,
    *,
    split: str = ...,
    split_mode: str = ...,
    seed: int = ...,
    strict_images: bool = ...,
    count: Optional[int] = ...,
    deletion_steps: int = ...,
    mask_share: float = ...,
    batch_size: int = ...,
    bootstrap: int = ...,
    methods_count: int = ...,
    ig_steps: int = ...,
    sanity_count: int = ...,
    sanity_reference: Sequence[_Path] = ...,
    sanity_label_randomized: Optional[_Path] = ...,
    shifts: Optional[str] = ...,
    road_count: int = ...,
    uniform_maps: bool = ...,
    progress: bool = True,
) -> dict[str, Any]: ...
def baselines(
    data: _Path,
    *,
    split: str = ...,
    reasons: str = ...,
    draws: int = ...,
    seed: int = ...,
) -> dict[str, Any]: ...

def generate(
    out: _Path,
    *,
    count: int = ...,
    seed: int = ...,
    size: str = ...,
    preset: str = ...,
    force: bool = ...,
    counterfactuals: bool = ...,
    twins: bool = ...,
    vary_camera: bool = ...,
    shift: str = ...,
) -> dict[str, int]: ...

class Var:
    """A value on a Tape: `%index` in its listing."""
    @property
    def index(self) -> int: ...
    @property
    def shape(self) -> list[int]: ...

class Tape:
    """The engine's tape: records ops on arrays, runs backward, prints as `ria trace`."""
    def __init__(self, dtype: str = "float32") -> None: ...
    @property
    def dtype(self) -> str: ...
    def input(self, value: _Array, requires_grad: bool = False) -> Var: ...
    def matmul(self, a: Var, b: Var, transpose_a: bool = False, transpose_b: bool = False) -> Var: ...
    def conv2d(
        self,
        x: Var,
        weight: Var,
        bias: Optional[Var] = None,
        stride: int = 1,
        padding: int = 0,
        dilation: int = 1,
        groups: int = 1,
    ) -> Var: ...
    def relu(self, x: Var) -> Var: ...
    def sigmoid(self, x: Var) -> Var: ...
    def tanh(self, x: Var) -> Var: ...
    def softmax(self, x: Var) -> Var: ...
    def lstm_cell(
        self, x: Var, h: Var, c: Var, weight_ih: Var, weight_hh: Var, bias_ih: Var, bias_hh: Var
    ) -> tuple[Var, Var]: ...
    def add(self, a: Var, b: Var) -> Var: ...
    def mul(self, a: Var, b: Var) -> Var: ...
    def scale(self, x: Var, c: float) -> Var: ...
    def mean(self, x: Var, axis: int) -> Var: ...
    def sum(self, x: Var) -> Var: ...
    def reshape(self, x: Var, shape: Sequence[int]) -> Var: ...
    def cross_entropy(self, logits: Var, target: Sequence[int], ignore_index: int = -100) -> Var: ...
    def value(self, x: Var) -> npt.NDArray[Any]: ...
    def backward(self, output: Var, seed: Optional[_Array] = None) -> None: ...
    def grad(self, x: Var) -> Optional[npt.NDArray[Any]]: ...
    def __len__(self) -> int: ...

class GradCheck(TypedDict):
    passed: bool
    max_rel_error: float
    errors: list[float]
    coords: int
    skipped: int
    tolerance: float
    step: float

def gradcheck(f: Callable[..., Var], inputs: Sequence[_Array], seed: int = 0) -> GradCheck: ...
