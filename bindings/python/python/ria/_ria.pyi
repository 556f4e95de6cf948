from os import PathLike
from typing import Any, TypedDict, Union

import numpy as np
import numpy.typing as npt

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

class Model:
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def familiarity(self) -> bool: ...
    def named_parameters(self) -> dict[str, npt.NDArray[np.float32]]: ...
    def explain(
        self,
        image: Union[str, PathLike[str], npt.NDArray[np.uint8]],
        beam: int = 1,
        method: str = "attention",
        ig_steps: int = 32,
    ) -> Explanation: ...

def load(path: Union[str, PathLike[str]]) -> Model: ...
