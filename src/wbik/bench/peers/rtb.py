"""Robotics Toolbox for Python's ``ik_LM`` as a peer of the reach protocol
(:mod:`wbik.bench.reach`).

The toolbox's model is read from the URDF file that wbik loads (the registry robot's
``urdf``) with the toolbox's own URDF reader; its elementary-transform sequence (ETS) from the
URDF root to the end-effector link is what ``ik_LM`` solves on. wbik's locked joints (Panda's
fingers, Z1's gripper) are fixed at wbik's values in that ETS (``ETS.fixjoint``'s
construction: a constant transform in the joint's place). :meth:`RtbArm.check_fk` compares
the toolbox's forward kinematics with Pinocchio's at random configurations and raises
:class:`KinematicsMismatch` beyond ``1e-9``: the reach run calls it before timing anything.

Coordinates. The URDF's: a revolute joint is one angle on both sides; a continuous joint
(Pinocchio's ``(cos, sin)`` pair) is its angle for the toolbox, with the toolbox's own range
for such a joint, ``[-2 pi, 2 pi]`` (its random restarts draw inside the joint ranges).

Stopping. ``ik_LM`` stops a search when ``E = 0.5 |e|^2 < tol``, ``e`` being the position and
angle-axis errors in the world frame; ``tol = 0.5 tolerance^2`` makes ``|e| < tolerance``, so
each of the six axes in any frame, the target's included, is within ``tolerance``: its
stopping test implies the protocol's criterion (which is still checked independently). It has
no time budget: ``slimit`` searches of ``ilimit`` iterations each, random restarts drawn
inside the joint limits; the reach run gives it enough searches that the budget, not
``slimit``, ends the failures, and counts the calls that ran out of searches inside it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from wbik._resources import example_robot_data_dir
from wbik.model_files import set_joint_value
from wbik.robot import Robot

#: The Python module and the package that provides it.
MODULE, PACKAGE = "roboticstoolbox", "roboticstoolbox-python"
#: Largest allowed difference between the toolbox's and Pinocchio's forward kinematics
#: (homogeneous matrix entries, metres and rotation-matrix units).
FK_TOLERANCE = 1e-9


class KinematicsMismatch(RuntimeError):
    """The toolbox's forward kinematics differs from Pinocchio's on the same URDF."""


def rtb_missing() -> str:
    """Why the toolbox cannot run here (``""`` when it can)."""
    try:
        found = importlib.util.find_spec(MODULE) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        return (
            f"Robotics Toolbox ({PACKAGE}) is not installed: its ik_LM is skipped "
            f"(pip install {PACKAGE}, or wbik[compare])"
        )
    return ""


def rtb_version() -> str:
    """The installed toolbox's version."""
    import roboticstoolbox

    return str(getattr(roboticstoolbox, "__version__", "?"))


def _urdf_joints(path: Path) -> dict[str, str]:
    """URDF child link name -> joint name."""
    root = ElementTree.parse(path).getroot()
    out = {}
    for joint in root.iter("joint"):
        child = joint.find("child")
        if child is not None:
            out[child.get("link", "")] = joint.get("name", "")
    return out


def _full_configuration(robot: Robot, path: Path) -> tuple[pin.Model, np.ndarray]:
    """The URDF's full model and the configuration wbik locks joints at (its reference
    posture: the SRDF state, then the explicit joint values of ``robots/NAME.toml``)."""
    spec = robot.spec
    full = pin.buildModelFromUrdf(str(path))
    q = pin.neutral(full)
    posture = spec.get("reference_posture", {})
    state = posture.get("srdf_state")
    if state is not None:
        pin.loadReferenceConfigurations(full, str(example_robot_data_dir() / spec["srdf"]), False)
        q = full.referenceConfigurations[state].copy()
    for joint, value in posture.get("joints", {}).items():
        set_joint_value(full, q, joint, value, robot.name)
    return full, q


class RtbArm:
    """The toolbox's ETS of one registry robot's end-effector frame, and the maps between its
    coordinates and Pinocchio's.

    Parameters
    ----------
    robot : Robot
        A registry robot (:func:`wbik.load_robot`): its URDF, locked joints and limits.
    frame : str
        The end-effector frame: a URDF link.
    """

    def __init__(self, robot: Robot, frame: str) -> None:
        from roboticstoolbox import Robot as ToolboxRobot
        from roboticstoolbox.ets.ET import ET
        from roboticstoolbox.ets.ETS import ETS
        from roboticstoolbox.models.URDF.URDFRobot import URDF_read
        from xacrodoc import packages

        if not hasattr(robot, "spec"):
            raise ValueError("RtbArm needs a registry robot (wbik.load_robot)")
        erd = example_robot_data_dir()
        path = erd / robot.spec["urdf"]
        # The URDF's meshes are package://example-robot-data/robots/... URIs.
        packages.update_package_cache({"example-robot-data": str(erd.parent)})
        links, name, _ = URDF_read(path)
        toolbox = ToolboxRobot(links, name=name)
        joint_of = _urdf_joints(path)
        link_of = {link.jindex: link.name for link in toolbox.links if link.isjoint}
        model = robot.model
        full, q_full = _full_configuration(robot, path)
        self.robot, self.frame, self.path = robot, frame, path
        self.fid = robot.frame_id(frame)
        parts: list[Any] = []
        #: Per toolbox joint: Pinocchio's q index, and whether it is a continuous joint.
        self.idx_q: list[int] = []
        self.continuous: list[bool] = []
        #: wbik's locked joints on the chain and their values (fixed in the ETS).
        self.locked: dict[str, float] = {}
        for et in toolbox.ets(end=frame):
            if not et.isjoint:
                parts.append(et)
                continue
            jname = joint_of[link_of[et.jindex]]
            if not model.existJointName(jname):  # locked by wbik: a constant transform
                j = full.joints[full.getJointId(jname)]
                if j.nq == 2:
                    value = float(np.arctan2(q_full[j.idx_q + 1], q_full[j.idx_q]))
                else:
                    value = float(q_full[j.idx_q])
                self.locked[jname] = value
                parts.append(ET.SE3(et.A(value)))
                continue
            j = model.joints[model.getJointId(jname)]
            continuous = j.nq == 2 and j.nv == 1
            lo, hi = model.lowerPositionLimit[j.idx_q], model.upperPositionLimit[j.idx_q]
            if continuous:
                lo, hi = -2.0 * np.pi, 2.0 * np.pi  # the toolbox's own range for such a joint
            # wbik's limits (the URDF's), the joints numbered along the chain
            parts.append(
                getattr(ET, et.kind)(jindex=len(self.idx_q), flip=et.isflip, qlim=[lo, hi])
            )
            self.idx_q.append(int(j.idx_q))
            self.continuous.append(bool(continuous))
        self.ets = ETS(parts)
        self.n = len(self.idx_q)
        self.qlim = np.asarray(self.ets.qlim, dtype=float)
        self._cont = np.asarray(self.continuous, dtype=bool)
        self._idx = np.asarray(self.idx_q, dtype=int)

    # ------------------------------------------------------------------ coordinates
    def to_pin(self, qr: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """Pinocchio's configuration of the toolbox's ``qr`` (joints off the chain from
        ``base``, default the robot's reference posture)."""
        q = (self.robot.q_ref if base is None else base).copy()
        angle = np.asarray(qr, dtype=float)
        for k, i in enumerate(self.idx_q):
            if self.continuous[k]:
                q[i], q[i + 1] = np.cos(angle[k]), np.sin(angle[k])
            else:
                q[i] = angle[k]
        return q

    def from_pin(self, q: np.ndarray) -> np.ndarray:
        """The toolbox's coordinates of Pinocchio's ``q``."""
        q = np.asarray(q, dtype=float)
        out = q[self._idx].copy()
        cont = self._idx[self._cont]
        out[self._cont] = np.arctan2(q[cont + 1], q[cont])
        return out

    def fk(self, qr: np.ndarray) -> np.ndarray:
        """The toolbox's forward kinematics of the end-effector frame (4 x 4)."""
        return np.asarray(self.ets.eval(np.asarray(qr, dtype=float)), dtype=float)

    def check_fk(self, samples: int = 200, seed: int = 0) -> float:
        """Largest difference between the toolbox's and Pinocchio's end-effector placement at
        ``samples`` random configurations inside the limits; raises
        :class:`KinematicsMismatch` beyond :data:`FK_TOLERANCE`."""
        robot, data = self.robot, self.robot.model.createData()
        rng = np.random.default_rng([seed, 7])
        worst = 0.0
        for _ in range(samples):
            q = robot.random_configuration(rng)
            qr = self.from_pin(q)
            pin.framesForwardKinematics(robot.model, data, q)
            ref = data.oMf[self.fid].homogeneous
            worst = max(worst, float(np.abs(self.fk(qr) - ref).max()))
            # and back: the toolbox's coordinates give Pinocchio the same placement
            pin.framesForwardKinematics(robot.model, data, self.to_pin(qr))
            worst = max(worst, float(np.abs(data.oMf[self.fid].homogeneous - ref).max()))
        if not worst <= FK_TOLERANCE:
            raise KinematicsMismatch(
                f"{robot.name}: Robotics Toolbox's forward kinematics of {self.frame!r} "
                f"differs from Pinocchio's by {worst:.3g} (> {FK_TOLERANCE:g}) on {self.path}"
            )
        return worst

    # ------------------------------------------------------------------ the solver
    def solve(
        self, goal: np.ndarray, q0: np.ndarray, *, tol: float, ilimit: int, slimit: int
    ) -> Any:
        """One ``ik_LM`` call (joint limits enforced): its ``IKSolution``."""
        return self.ets.ik_LM(goal, q0=q0, ilimit=ilimit, slimit=slimit, tol=tol, joint_limits=True)
