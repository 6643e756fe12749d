"""Type stubs of the native core (src/native/module.cpp); wbik.native is its one user."""

import numpy as np
from numpy.typing import NDArray

PINOCCHIO_VERSION: str
DONE: int
INFEASIBLE: int

def reversal_and_keep(
    dq: NDArray[np.float64],
    lb: NDArray[np.float64],
    ub: NDArray[np.float64],
    dq_prev: NDArray[np.float64],
    lb_prev: NDArray[np.float64],
    ub_prev: NDArray[np.float64],
    swing: float,
) -> bool: ...

POLISH_CERTIFIED: int
POLISH_REJECTED: int
POLISH_UNDECIDED: int

def polish(
    H: NDArray[np.float64],
    g: NDArray[np.float64],
    C: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    x0: NDArray[np.float64],
    duals: NDArray[np.float64],
    active_tol_first: float,
    active_tol_second: float,
    dual_active_rtol: float,
    feas_tol: float,
    kkt_rtol: float,
    x_out: NDArray[np.float64],
) -> int: ...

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
        task_off: list[int],
    ) -> None: ...
    @property
    def rows_above_last(self) -> int: ...
    def set_level_qp(
        self,
        max_iter: int,
        max_iter_in: int,
        infeasibility_eps: float,
        active_tol_first: float,
        active_tol_second: float,
        dual_active_rtol: float,
        feas_tol: float,
        kkt_rtol: float,
        relax: float,
    ) -> None: ...
    def reset_level_qp(self) -> None: ...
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
        sigma: NDArray[np.float64],
        added: NDArray[np.float64],
        trusted: NDArray[np.int64],
        qp_iters: NDArray[np.int64],
    ) -> tuple[int, bool]: ...

STEP_OUTSIDE: int
STEP_REVERSED: int
STEP_RESOLVED: int
STEP_TRUSTED: int
STEP_NON_FINITE: int
STEP_HARD_OUTSIDE: int
STEP_NOT_HELD: int
STEP_REFINED: int
STEP_HANDED_OVER: int
STEP_OFF_AFTER_STEP: int

class StepKernel:
    def __init__(
        self,
        rows: TaskRows | None,
        closed_form: ClosedForm,
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        hi: NDArray[np.float64],
        w: NDArray[np.float64],
        eps: NDArray[np.float64],
        lb: NDArray[np.float64],
        ub: NDArray[np.float64],
        vlim: NDArray[np.float64],
        ranks: NDArray[np.int64],
        sigma: NDArray[np.float64],
        added: NDArray[np.float64],
        trusted: NDArray[np.int64],
        qp_iters: NDArray[np.int64],
        nq: int,
        hard: tuple[int, int, int, int],
        reversal: bool,
        swing: float,
        start_tol: float,
        refine: list[int],
        max_iterations: int,
    ) -> None: ...
    @property
    def out_size(self) -> int: ...
    def keep_box_in(
        self,
        dq_prev: NDArray[np.float64],
        lb_prev: NDArray[np.float64],
        ub_prev: NDArray[np.float64],
    ) -> None: ...
    def set_smoothing(self, threshold: float, null_space: float) -> None: ...
    def set_level_qp(self, on: bool, eps: float) -> None: ...
    def step(
        self,
        q: NDArray[np.float64],
        dt: float,
        vdt: float,
        margin: float,
        trust: bool,
        have_prev: bool,
        tolerance: float,
        refine: bool,
        out: NDArray[np.float64],
    ) -> tuple[int, int]: ...

class Manipulability:
    def __init__(
        self,
        nv: int,
        active: list[int],
        keep: list[int],
        above: NDArray[np.int64],
        world: bool,
        r0: int,
        m: int,
        chol_rtol: float,
    ) -> None: ...
    @property
    def k(self) -> int: ...
    def gradient(self, J: NDArray[np.float64], grad: NDArray[np.float64]) -> float: ...

class PoseSettings:
    def __init__(
        self,
        tolerance: float,
        max_iterations: int,
        time_budget: float,
        restarts: int,
        damping: float,
        cpu_clock: bool,
        lm_scale: float,
        lm_floor: float,
        max_step: float,
        stall: int,
    ) -> None: ...

class PoseIK:
    def __init__(
        self,
        model: bytes,
        kinds: list[int],
        frames: list[int],
        rows: list[list[int]],
        lo: NDArray[np.float64],
        hi: NDArray[np.float64],
        q_ref: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        limited_q: list[int],
        limited_v: list[int],
        free_v: list[int],
        base_nv: int,
        r_lo: NDArray[np.float64],
        r_span: NDArray[np.float64],
    ) -> None: ...
    def set_goal(self, k: int, goal: NDArray[np.float64]) -> None: ...
    def solve(
        self, q0: NDArray[np.float64], settings: PoseSettings, seed: int
    ) -> tuple[NDArray[np.float64], bool, int, int, float, list[float], list[float]]: ...
    def solve_batch(
        self,
        q0s: NDArray[np.float64],
        goals: NDArray[np.float64],
        settings: PoseSettings,
        seeds: NDArray[np.uint64],
    ) -> tuple[
        NDArray[np.float64],
        NDArray[np.uint8],
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.float64],
    ]: ...

def pose_check(M: NDArray[np.float64], tol: float) -> int: ...

class TaskRows:
    def __init__(self, model: bytes) -> None: ...
    def add(self, kind: int, frame: int, row: int, selection: list[int]) -> int: ...
    def set(self, k: int, gain: float, goal: NDArray[np.float64]) -> None: ...
    def set_bounds(
        self, k: int, lower: NDArray[np.float64], upper: NDArray[np.float64]
    ) -> None: ...
    def fill(
        self,
        q: NDArray[np.float64],
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        hi: NDArray[np.float64],
    ) -> None: ...
    def refine(
        self,
        q: NDArray[np.float64],
        dq: NDArray[np.float64],
        lb: NDArray[np.float64],
        ub: NDArray[np.float64],
        tolerance: float,
        hard: list[int],
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        max_iterations: int,
    ) -> tuple[bool, bool, NDArray[np.float64], list[float]]: ...

def stable_order(keys: NDArray[np.float64], n: int) -> NDArray[np.int64]: ...

class MotionBounds:
    def __init__(
        self,
        R: NDArray[np.float64],
        low: NDArray[np.float64],
        dist: NDArray[np.float64],
        out: NDArray[np.int64],
    ) -> None: ...
    def advance(self, step: NDArray[np.float64], thr: NDArray[np.float64]) -> int: ...
    def may_be_under(
        self, idx: NDArray[np.int64], step: NDArray[np.float64], limit: NDArray[np.float64]
    ) -> int: ...

class ResultReader:
    def __init__(
        self,
        D: NDArray[np.float64],
        N: NDArray[np.float64],
        P: NDArray[np.float64],
        active: NDArray[np.bool_],
        on: NDArray[np.int64],
        off: NDArray[np.int64],
        found: NDArray[np.float64],
        PN: NDArray[np.float64],
    ) -> None: ...
    def activate(self, cand: NDArray[np.int64]) -> tuple[int, int]: ...
    def read(self, cand: NDArray[np.int64], thr: NDArray[np.float64], huge: float) -> int: ...

class RowKernel:
    def __init__(
        self,
        relmask: NDArray[np.float64],
        d_s: NDArray[np.float64],
        snap: float,
        which: NDArray[np.int64],
        geom: NDArray[np.int64],
        start: NDArray[np.int64],
        count: NDArray[np.int64],
        infl: NDArray[np.float64],
        V: NDArray[np.float64],
        V2: NDArray[np.float64],
        eps_p: float,
        eps_n: float,
        signs: NDArray[np.float64],
    ) -> None: ...
    @property
    def pairs(self) -> int: ...
    @property
    def nv(self) -> int: ...
    def set_step(
        self,
        damper: NDArray[np.float64],
        theta: NDArray[np.float64],
        tilt_under: NDArray[np.float64],
        cache_B: NDArray[np.float64],
        cache_reach: NDArray[np.float64],
        cache_ok: NDArray[np.bool_],
    ) -> None: ...
    def set_scratch(
        self,
        index: NDArray[np.int64],
        distance: NDArray[np.float64],
        Po: NDArray[np.float64],
        No: NDArray[np.float64],
        need: NDArray[np.int64],
    ) -> None: ...
    def block(
        self,
        cand: NDArray[np.int64],
        D: NDArray[np.float64],
        PN: NDArray[np.float64],
        thr: NDArray[np.float64],
        low: NDArray[np.float64],
        dist: NDArray[np.float64],
        Jw: NDArray[np.float64],
        max_rows: int,
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
    ) -> tuple[int, int, int]: ...
    def block_into(
        self,
        cand: NDArray[np.int64],
        D: NDArray[np.float64],
        PN: NDArray[np.float64],
        thr: NDArray[np.float64],
        low: NDArray[np.float64],
        dist: NDArray[np.float64],
        Jw: NDArray[np.float64],
        max_rows: int,
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        index: NDArray[np.int64],
        distance: NDArray[np.float64],
        Po: NDArray[np.float64],
        No: NDArray[np.float64],
        need: NDArray[np.int64],
    ) -> tuple[int, int, int]: ...
    def tilt(
        self,
        m: int,
        c: int,
        placements: NDArray[np.float64],
        Jw: NDArray[np.float64],
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
        max_tilt: int,
    ) -> int: ...
    def rows(
        self,
        idx: NDArray[np.int64],
        P: NDArray[np.float64],
        N: NDArray[np.float64],
        d: NDArray[np.float64],
        Jw: NDArray[np.float64],
        J: NDArray[np.float64],
        lo: NDArray[np.float64],
    ) -> None: ...
