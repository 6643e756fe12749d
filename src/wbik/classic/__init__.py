"""The classical IK methods under one interface: ``robot, frame, target, q0 -> result``.

======================  =================================================  =====================
name                    class                                              targets
======================  =================================================  =====================
``closed-form``         :class:`URAnalyticIK` (UR arms, 8 branches)        pose
``planar-2link``        :class:`Planar2LinkIK` (both elbows)               position
``pinv``                :class:`PseudoInverseIK` (Whitney)                 pose or position
``dls``                 :class:`DampedLeastSquaresIK` (Wampler; adaptive)  pose or position
``nullspace``           :class:`NullSpaceIK` (Liégeois projection)         pose or position
``ccd``                 :class:`CCDIK`                                     position
``fabrik``              :class:`FABRIKIK`                                  position
``nlp``                 :class:`NLPIK` (CasADi + IPOPT)                    pose or position
``learned``             :class:`LearnedIK` (numpy MLP)                     pose or position
``learned+qp``          :class:`LearnedWarmStartIK`                        pose or position
``qp``                  :class:`QPStackIK` (``wbik.solve_ik``)             pose or position
======================  =================================================  =====================

Every ``method.solve(target, q0)`` returns a :class:`ClassicIKResult` (``q``, ``success``,
``position_error`` [m], ``rotation_error`` [rad], ``iterations``, ``time`` [s], ``status``, ...).
``python -m wbik.classic.compare`` (``wbik bench methods``) runs them side by side.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from wbik.classic.base import IKMethod
from wbik.classic.ccd import CCDIK
from wbik.classic.chain import Chain
from wbik.classic.dls import DampedLeastSquaresIK
from wbik.classic.fabrik import FABRIKIK
from wbik.classic.learned import MLP, LearnedIK, LearnedWarmStartIK
from wbik.classic.nullspace import NullSpaceIK
from wbik.classic.pinv import PseudoInverseIK
from wbik.classic.planar_2link import Planar2LinkIK, planar_2link
from wbik.classic.qp_stack import QPStackIK
from wbik.classic.result import STATUSES, ClassicIKResult
from wbik.classic.target import Target, parse_target
from wbik.classic.ur_analytic import UR_DH, URAnalyticIK, ur_inverse
from wbik.exceptions import InvalidInputError

if TYPE_CHECKING:
    from wbik.robot import Robot


#: Method name -> (class, default keyword arguments).
def _learned_qp(robot: Robot, frame: str | None = None, **options: Any) -> IKMethod:
    """``learned+qp``: a :class:`~wbik.classic.learned.LearnedIK` trained with the training
    options (``mode``, ``hidden``, ``samples``, ``epochs``, ``batch``, ``progress``), warm
    starting the QP IK (``fallback``, ``qp_options``; the rest go to both)."""
    training = {k: options.pop(k) for k in _TRAINING if k in options}
    warm = {k: options.pop(k) for k in ("fallback", "qp_options") if k in options}
    return LearnedWarmStartIK(LearnedIK(robot, frame, **training, **options), **warm, **options)


_TRAINING = ("mode", "hidden", "samples", "epochs", "batch", "progress")


#: Each method's builder ``(robot, frame, **options)`` and its default options. The learned
#: methods train their network when built (about 4 s with the defaults).
METHODS: dict[str, tuple[Callable[..., IKMethod], dict[str, Any]]] = {
    "closed-form": (URAnalyticIK, {}),
    "planar-2link": (Planar2LinkIK, {}),
    "pinv": (PseudoInverseIK, {}),
    "dls": (DampedLeastSquaresIK, {}),
    "dls-sigma": (DampedLeastSquaresIK, {"rule": "singular_value"}),
    "dls-manip": (DampedLeastSquaresIK, {"rule": "manipulability"}),
    "nullspace": (NullSpaceIK, {}),
    "ccd": (CCDIK, {}),
    "fabrik": (FABRIKIK, {}),
    "nlp": (None, {}),  # type: ignore[dict-item]  # imported lazily (CasADi build)
    "nlp-constrained": (None, {"formulation": "constrained"}),  # type: ignore[dict-item]
    "learned": (LearnedIK, {}),
    "learned+qp": (_learned_qp, {}),
    "qp": (QPStackIK, {}),
}


def make_method(name: str, robot: Robot, frame: str | None = None, **options: Any) -> IKMethod:
    """Build method ``name`` (a key of :data:`METHODS`) for ``robot`` and ``frame``."""
    if name not in METHODS:
        raise InvalidInputError(f"unknown IK method {name!r}; known: {sorted(METHODS)}")
    cls, defaults = METHODS[name]
    if cls is None:
        from wbik.classic.nlp import NLPIK

        cls = NLPIK
    return cls(robot, frame, **{**defaults, **options})


def solve(
    robot: Robot,
    frame: str | None,
    target: Any,
    q0: np.ndarray | None = None,
    *,
    method: str = "dls",
    **options: Any,
) -> ClassicIKResult:
    """One-shot ``make_method(method, robot, frame, **options).solve(target, q0)``."""
    return make_method(method, robot, frame, **options).solve(target, q0)


__all__ = [
    "CCDIK",
    "FABRIKIK",
    "METHODS",
    "STATUSES",
    "UR_DH",
    "Chain",
    "ClassicIKResult",
    "DampedLeastSquaresIK",
    "IKMethod",
    "LearnedIK",
    "LearnedWarmStartIK",
    "MLP",
    "NullSpaceIK",
    "Planar2LinkIK",
    "PseudoInverseIK",
    "QPStackIK",
    "Target",
    "URAnalyticIK",
    "make_method",
    "parse_target",
    "planar_2link",
    "solve",
    "ur_inverse",
]
