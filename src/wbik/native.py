"""The native core's one entry: :mod:`wbik._core` (C++17 on Pinocchio's C++ API, nanobind).

``pip install .`` compiles it against the installed ``pin`` wheel; this module loads it after
Pinocchio (whose shared libraries it links) and checks that both were built from the same
Pinocchio release, since Pinocchio's C++ ABI changes between releases. Everything else in wbik
reaches the native core through the names exported here.
"""

from __future__ import annotations

import pinocchio

from wbik.model_files import model_bytes

try:
    from wbik import _core
except ImportError as exc:  # a source tree on sys.path, or a failed build
    raise ImportError(
        "wbik's native core (wbik._core) is missing: install wbik with `pip install .` (it "
        "compiles the core; a C++17 compiler such as g++ is needed) and import the installed "
        f"package rather than a source folder on sys.path ({exc})"
    ) from exc

if _core.PINOCCHIO_VERSION != pinocchio.__version__:
    raise ImportError(
        f"wbik's native core was built against Pinocchio {_core.PINOCCHIO_VERSION} but "
        f"Pinocchio {pinocchio.__version__} is installed: reinstall wbik (`pip install .`) so "
        "that it compiles against this one"
    )

#: The closed-form cascade of one row layout (see :class:`wbik.cascade.compiled.CompiledCascade`).
ClosedForm = _core.ClosedForm
#: Yoshikawa's manipulability index of a frame and its gradient (see
#: :class:`wbik.tasks.manipulability_task.ManipulabilityKernel`).
Manipulability = _core.Manipulability
#: Global IK's Levenberg-Marquardt loop on pose targets (see :mod:`wbik.pose_ik`).
PoseIK = _core.PoseIK
#: The common step in one call: rows, box, closed form, rule 3's trigger, the report's copies
#: (see :mod:`wbik.cascade.native_step`), and its flags.
StepKernel = _core.StepKernel
STEP_OUTSIDE: int = _core.STEP_OUTSIDE
STEP_REVERSED: int = _core.STEP_REVERSED
STEP_RESOLVED: int = _core.STEP_RESOLVED
STEP_TRUSTED: int = _core.STEP_TRUSTED
STEP_NON_FINITE: int = _core.STEP_NON_FINITE
STEP_HARD_OUTSIDE: int = _core.STEP_HARD_OUTSIDE
STEP_NOT_HELD: int = _core.STEP_NOT_HELD
STEP_REFINED: int = _core.STEP_REFINED
STEP_HANDED_OVER: int = _core.STEP_HANDED_OVER
STEP_OFF_AFTER_STEP: int = _core.STEP_OFF_AFTER_STEP
#: A target pose's check: 0 when finite with a rotation block (see
#: :func:`wbik.tasks.frame_task.as_se3`).
pose_check = _core.pose_check
#: The built-in tasks' rows (see :mod:`wbik.cascade.native_rows`).
TaskRows = _core.TaskRows
#: The settings of one :class:`PoseIK` solve.
PoseSettings = _core.PoseSettings
#: The collision rows' motion broad phase on a scene's bounds (see :mod:`wbik.collision.broadphase`).
MotionBounds = _core.MotionBounds
#: The batched distance queries' active pairs and results, read in place (see
#: :mod:`wbik.collision.queries`).
ResultReader = _core.ResultReader
#: The collision rows of a scene's pairs: witness rows, the cut, tilt rows (see
#: :mod:`wbik.collision.rows`).
RowKernel = _core.RowKernel
#: ``np.argsort(keys[:n], kind="stable")``, the order of the collision rows' cut.
stable_order = _core.stable_order
#: Smoothing rule 3's trigger, :func:`wbik.cascade.smoothing.reversed_between_bounds`, with the
#: step's ``dq`` and box copied into the previous step's buffers, in one pass.
reversal_and_keep = _core.reversal_and_keep
#: The active-set polish of :mod:`wbik.qp.polish` for the active sets whose multipliers it can
#: decide, and its codes (undecided: the NumPy reference must decide).
polish = _core.polish
POLISH_CERTIFIED: int = _core.POLISH_CERTIFIED
POLISH_REJECTED: int = _core.POLISH_REJECTED
POLISH_UNDECIDED: int = _core.POLISH_UNDECIDED
#: The Pinocchio release the core was compiled against.
PINOCCHIO_VERSION: str = _core.PINOCCHIO_VERSION
#: ``ClosedForm.solve``'s codes besides a level index (see :class:`~wbik.cascade.compiled.KernelCode`).
DONE: int = _core.DONE
INFEASIBLE: int = _core.INFEASIBLE


def serialize_model(model: pinocchio.Model) -> bytes:
    """``model`` as Pinocchio's binary archive (:func:`wbik.model_files.model_bytes`, what
    pickling a robot uses too), which the native classes read back."""
    return model_bytes(model)


__all__ = [
    "DONE", "INFEASIBLE", "PINOCCHIO_VERSION", "ClosedForm", "Manipulability",
    "MotionBounds", "PoseIK", "PoseSettings", "ResultReader", "RowKernel", "StepKernel",
    "TaskRows",
    "pose_check", "serialize_model", "stable_order",
]  # fmt: skip
