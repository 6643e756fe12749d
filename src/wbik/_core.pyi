"""Type stubs of the native core (src/native/module.cpp); wbik.native is its one user."""

import numpy as np
from numpy.typing import NDArray

PINOCCHIO_VERSION: str
DONE: int
INFEASIBLE: int

class ClosedForm:
    def __init__(
        self,
        meta: list[int],
        nv: int,
        box_lim: NDArray[np.float64],
        box_idx: NDArray[np.int64],
        rank_rtol: float,
        feas_tol: float,
        outside_tol: float,
    ) -> None: ...
    @property
    def rows_above_last(self) -> int: ...
    def solve(
        self,
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        hi: NDArray[np.float64],
        w: NDArray[np.float64],
        eps: NDArray[np.float64],
        lb: NDArray[np.float64],
        ub: NDArray[np.float64],
        q: NDArray[np.float64],
        vlim: NDArray[np.float64],
        params: NDArray[np.float64],
        x: NDArray[np.float64],
        ranks: NDArray[np.int64],
    ) -> tuple[int, bool]: ...

class Kinematics:
    def __init__(self, serialized_model: bytes) -> None: ...
    @property
    def nq(self) -> int: ...
    @property
    def nv(self) -> int: ...
    def update(self, q: NDArray[np.float64]) -> None: ...
    def frame_placement(self, index: int) -> NDArray[np.float64]: ...
