"""Quality of a retargeted clip, measured on the configurations alone.

The definitions follow holosoma-retargeting's evaluation (``evaluation/eval_retargeting.py``),
written anew for wbik and computed from ``q`` with Pinocchio and coal directly (not through
the collision rows the solver used), so any trajectory can be scored, a peer's included:

* **penetration**: share of frames in which any robot collision body (convex hulls of the
  meshes) is deeper than ``PENETRATION_TOL`` (1 cm) in the ground or a terrain solid, and the
  deepest penetration [m];
* **foot sliding**: horizontal displacement of the robot toe point per frame [m] over the
  frames in which the human toe is in contact (this and the previous frame), mean and max,
  and the share of those frames above ``SLIDING_TOL`` (2 mm);
* **contact precision**: of the (frame, keypoint) pairs where the human keypoint (scaled) is
  within ``CONTACT_DISTANCE`` (2 cm) of a surface, the share whose robot link (the collision
  bodies of the link that carries the mapped point) is within 2 cm of the scene too;
* **self-collision**: share of frames with any watched self pair penetrating (distance < 0);
* **limits**: (frame, joint) samples outside the position limits, and outside the velocity
  limits by finite differences at the clip's rate (both by more than 1e-6 relative);
* **tracking error**: mean distance [m] from each robot point to its scaled target, in all
  and per level;
* **jitter**: RMS joint acceleration [rad/s^2] by second differences;
* **flips**: frames whose base turns by more than ``FLIP_ANGLE`` (0.5 rad) from the previous;
* **frames per second** of the solve.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from wbik.collision.geometry import convex_collision_model, points_vector
from wbik.exceptions import InvalidInputError
from wbik.retarget.mapping import RetargetMapping
from wbik.retarget.terrain import Terrain
from wbik.robot import Robot

PENETRATION_TOL = 0.01  # m
SLIDING_TOL = 0.002  # m per frame
CONTACT_DISTANCE = 0.02  # m
FLIP_ANGLE = 0.5  # rad per frame
LIMIT_RTOL = 1e-6


@dataclass
class RetargetMetrics:
    """The metrics of one clip (see the module docstring); ``series`` holds per-frame values
    for the plot: ``tracking`` [m], ``terrain_distance`` [m] (most negative signed distance
    to the scene), ``self_distance`` [m], ``sliding`` [m per frame]."""

    frames: int
    frames_per_second: float
    penetration_frames: float
    penetration_max: float
    sliding_mean: float
    sliding_max: float
    sliding_frames: float
    contact_precision: float
    self_collision_frames: float
    position_limit_violations: int
    velocity_limit_violations: int
    tracking_error: float
    tracking_by_level: dict[str, float]
    jitter: float
    flips: int
    conflict_frames: int
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict[str, object]:
        """The scalar metrics (JSON-ready)."""
        out = asdict(self)
        out.pop("series")
        return out

    def save_json(self, path: str | Path, run: dict[str, object] | None = None) -> Path:
        """Write :meth:`as_dict` to ``path``, with ``run`` (what produced them: clip and
        options, for a resumed dataset run to compare) under the key ``"run"``."""
        path = Path(path)
        values = self.as_dict() if run is None else {**self.as_dict(), "run": run}
        path.write_text(json.dumps(values, indent=2) + "\n", encoding="utf-8")
        return path

    @staticmethod
    def load_run(path: str | Path) -> dict[str, object] | None:
        """The ``run`` record :meth:`save_json` wrote beside the metrics, or ``None``."""
        try:
            run = json.loads(Path(path).read_text(encoding="utf-8")).get("run")
        except (OSError, ValueError, AttributeError):
            return None
        return run if isinstance(run, dict) else None

    @classmethod
    def load_json(cls, path: str | Path) -> RetargetMetrics:
        """The metrics :meth:`save_json` wrote (without the per-frame ``series``)."""
        path = Path(path)
        try:
            values = json.loads(path.read_text(encoding="utf-8"))
            values.pop("run", None)
            return cls(**values)
        except (OSError, ValueError, TypeError, AttributeError) as error:
            raise InvalidInputError(f"{path}: not a metrics file of wbik: {error}") from None

    def table(self) -> str:
        """The metrics as an aligned text table."""
        return format_table({"wbik": self})


#: Rows of the metrics table: label, attribute, format (a scale for lengths).
ROWS: tuple[tuple[str, str, str], ...] = (
    ("frames", "frames", "{:d}"),
    ("frames/s (solve)", "frames_per_second", "{:.1f}"),
    ("penetration > 1 cm (frames)", "penetration_frames", "{:.2%}"),
    ("penetration max (mm)", "penetration_max", "mm"),
    ("foot sliding mean (mm/frame)", "sliding_mean", "mm"),
    ("foot sliding max (mm/frame)", "sliding_max", "mm"),
    ("sliding > 2 mm (contact frames)", "sliding_frames", "{:.2%}"),
    ("contact precision", "contact_precision", "{:.2%}"),
    ("self-collision (frames)", "self_collision_frames", "{:.2%}"),
    ("position limit violations", "position_limit_violations", "{:d}"),
    ("velocity limit violations", "velocity_limit_violations", "{:d}"),
    ("tracking error (mm)", "tracking_error", "mm"),
    ("jitter, RMS joint acc. (rad/s^2)", "jitter", "{:.2f}"),
    ("flips", "flips", "{:d}"),
    ("frames with hard conflicts", "conflict_frames", "{:d}"),
)


def format_table(columns: dict[str, RetargetMetrics]) -> str:
    """Metrics side by side, one column per name."""
    names = list(columns)
    label_w = max(len(r[0]) for r in ROWS)
    widths = [max(len(n), 10) for n in names]
    lines = [" " * label_w + "  " + "  ".join(n.rjust(w) for n, w in zip(names, widths))]
    for label, attr, fmt in ROWS:
        cells = []
        for n, w in zip(names, widths):
            v = getattr(columns[n], attr)
            text = f"{1000 * v:.2f}" if fmt == "mm" else fmt.format(v)
            cells.append(text.rjust(w))
        lines.append(label.ljust(label_w) + "  " + "  ".join(cells))
    return "\n".join(lines)


#: Columns of the dataset table: header, attribute, format ("mm": a length shown in mm).
DATASET_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("frames", "frames", "{:d}"),
    ("frames/s", "frames_per_second", "{:.1f}"),
    ("penetr.", "penetration_frames", "{:.1%}"),
    ("slide mm", "sliding_mean", "mm"),
    ("slide max", "sliding_max", "mm"),
    ("contact", "contact_precision", "{:.1%}"),
    ("self-coll.", "self_collision_frames", "{:.1%}"),
    ("limits", "position_limit_violations", "{:d}"),
    ("track mm", "tracking_error", "mm"),
    ("jitter", "jitter", "{:.2f}"),
    ("flips", "flips", "{:d}"),
    ("conflicts", "conflict_frames", "{:d}"),
)
#: How the dataset table's last line combines clips: by frames (means), sum or max.
_COMBINE = {
    "frames": "sum", "position_limit_violations": "sum", "flips": "sum",
    "conflict_frames": "sum", "sliding_max": "max", "frames_per_second": "rate",
}  # fmt: skip


def dataset_table(rows: dict[str, RetargetMetrics], failed: Sequence[str] = ()) -> str:
    """One line a clip and a last line for them all (frame-weighted means, sums of counts,
    the largest slide, all frames over all the solve time), then the clips in ``failed``."""
    label_w = max([len(n) for n in rows] + [len("all clips"), 4])
    widths = [max(len(h), 8) for h, _, _ in DATASET_COLUMNS]

    def line(label: str, values: dict[str, float]) -> str:
        cells = []
        for (_, attr, fmt), w in zip(DATASET_COLUMNS, widths):
            v = values[attr]
            cells.append((f"{1000 * v:.2f}" if fmt == "mm" else fmt.format(v)).rjust(w))
        return label.ljust(label_w) + "  " + "  ".join(cells)

    header = (
        "clip".ljust(label_w)
        + "  "
        + "  ".join(h.rjust(w) for (h, _, _), w in zip(DATASET_COLUMNS, widths))
    )
    lines = [header] + [line(n, vars(m)) for n, m in rows.items()]
    if len(rows) > 1:
        frames = np.array([m.frames for m in rows.values()], dtype=float)
        total: dict[str, float] = {}
        for _, attr, _ in DATASET_COLUMNS:
            v = np.array([getattr(m, attr) for m in rows.values()], dtype=float)
            how = _COMBINE.get(attr, "mean")
            if how == "rate":  # all frames over all the time
                x = frames.sum() / (frames / v).sum()
            else:
                x = (
                    v.sum()
                    if how == "sum"
                    else v.max()
                    if how == "max"
                    else v @ frames / frames.sum()
                )
            total[attr] = int(x) if isinstance(getattr(next(iter(rows.values())), attr), int) else x
        lines.append(line("all clips", total))
    lines += [f"{name}: FAILED" for name in failed]
    return "\n".join(lines)


def _point_distance(p: np.ndarray, solid: coal.ConvexBase, floor: float | None) -> float:
    """Signed distance [m] from point ``p`` to the scene (a solid and the floor)."""
    d = math.inf if floor is None else float(p[2] - floor)
    if solid is not None:
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        tf = coal.Transform3s(np.eye(3), np.asarray(p, dtype=float))
        d = min(d, coal.distance(_POINT, tf, solid, coal.Transform3s(), req, res))
    return d


_POINT = coal.Sphere(1e-9)


def evaluate(
    robot: Robot,
    q: np.ndarray,
    fps: float,
    targets: dict[str, np.ndarray],
    contact: np.ndarray,
    mapping: RetargetMapping,
    terrain: Terrain,
    self_pairs: Sequence[tuple[str, str]] = (),
    solve_time: float = math.nan,
    conflict_frames: int = 0,
    human_points: dict[str, np.ndarray] | None = None,
) -> RetargetMetrics:
    """Score configurations ``q`` (T, nq) of ``robot`` retargeted from a clip.

    Parameters
    ----------
    targets : dict
        Scaled keypoint targets (T, 3) by human keypoint name (:func:`keypoint_targets`).
    contact : array (T, 2) of bool
        Human toe contact (left, right).
    self_pairs : list of (str, str)
        Collision geometry names of the self pairs to check.
    human_points : dict, optional
        Scaled human keypoints (T, 3) for contact precision (default: ``targets``).
    """
    q = np.asarray(q, dtype=float)
    T = len(q)
    model = robot.model
    # Tracking: every mapped robot point against its target.
    kps = list(mapping.keypoints)
    fids = [model.getFrameId(k.robot) for k in kps]
    toe_ids = [model.getFrameId(f.robot_toe) for f in mapping.feet]
    points = np.zeros((T, len(fids) + len(toe_ids), 3))  # mapped points, then toes (one FK)

    # Collision bodies (convex hulls) against the scene and each other.
    objects = convex_collision_model(robot)
    names = [o.name for o in objects]
    data = model.createData()
    solids = [coal.ConvexBase.convexHull(points_vector(s.vertices), True, "Qt")
              for s in terrain.solids]  # fmt: skip
    floor_shape = None if terrain.floor is None else coal.Halfspace(np.array([0, 0, 1.0]),
                                                                    float(terrain.floor))  # fmt: skip
    pair_idx = [(names.index(a), names.index(b)) for a, b in self_pairs]
    # The collision bodies of the link that carries each mapped point.
    link_objects = [[i for i, o in enumerate(objects)
                     if o.parentJoint == model.frames[f].parentJoint] for f in fids]  # fmt: skip
    object_d = np.full((T, len(objects)), math.inf)  # each body's distance to the scene
    terrain_d = np.zeros(T)
    self_d = np.full(T, math.inf)
    ident = coal.Transform3s()
    req = coal.DistanceRequest()
    for t in range(T):
        pin.forwardKinematics(model, data, q[t])
        pin.updateFramePlacements(model, data)
        for n, f in enumerate(fids + toe_ids):
            points[t, n] = data.oMf[f].translation
        tfs = []
        for o in objects:
            M = data.oMf[o.parentFrame] * o.placement
            tfs.append(coal.Transform3s(M.rotation, M.translation))
        for i, (o, tf) in enumerate(zip(objects, tfs)):
            for shape in ([floor_shape] if floor_shape is not None else []) + solids:
                res = coal.DistanceResult()
                d = coal.distance(o.geometry, tf, shape, ident, req, res)
                object_d[t, i] = min(object_d[t, i], d)
        terrain_d[t] = object_d[t].min() if len(objects) else math.inf
        for i, j in pair_idx:
            res = coal.DistanceResult()
            d = coal.distance(objects[i].geometry, tfs[i], objects[j].geometry, tfs[j], req, res)
            self_d[t] = min(self_d[t], d)

    P, toes = points[:, : len(fids)], points[:, len(fids) :]  # (T, K, 3), (T, 2, 3)
    err = np.stack([np.linalg.norm(P[:, i] - targets[k.human], axis=1) for i, k in
                    enumerate(kps)], axis=1)  # fmt: skip
    by_level = {
        f"level {lv}": float(err[:, [i for i, k in enumerate(kps) if k.level == lv]].mean())
        for lv in sorted({k.level for k in kps})
    }

    # Foot sliding at the robot toe points, while the human toe is in contact.
    slide = np.zeros((T, 2))
    slide[1:] = np.linalg.norm(np.diff(toes[:, :, :2], axis=0), axis=2)
    held = np.asarray(contact, dtype=bool).copy()
    held[1:] &= held[:-1]
    held[0] = False
    sliding = slide[held]
    per_frame_slide = np.where(held, slide, 0.0).max(axis=1)

    # Contact precision: human keypoints near a surface, and the robot links they map to.
    hits = total = 0
    for i, k in enumerate(kps):
        human = (human_points or {}).get(k.human, targets[k.human])
        if not link_objects[i]:
            continue
        link_d = object_d[:, link_objects[i]].min(axis=1)
        for t in range(T):
            if _surface_distance(human[t], terrain, solids) <= CONTACT_DISTANCE:
                total += 1
                hits += bool(link_d[t] <= CONTACT_DISTANCE)

    # Limits, jitter and flips.
    lo, hi = robot.lower, robot.upper
    ql = q[:, robot.limited_q]
    span = np.maximum(np.abs(hi - lo), 1.0)
    pos_viol = int(np.sum((ql < lo - LIMIT_RTOL * span) | (ql > hi + LIMIT_RTOL * span)))
    v = np.array([pin.difference(model, q[t - 1], q[t]) for t in range(1, T)]) * fps
    vmax = robot.velocity_limit
    vel_viol = int(np.sum(np.abs(v) > vmax * (1 + LIMIT_RTOL))) if T > 1 else 0
    joints = slice(robot.base_nv, model.nv)
    acc = np.diff(v[:, joints], axis=0) * fps if T > 2 else np.zeros((0, 1))
    jitter = float(np.sqrt(np.mean(acc**2))) if acc.size else 0.0
    flips = 0
    if robot.base == "free_flyer" and T > 1:
        turn = np.linalg.norm(v[:, 3:6], axis=1) / fps
        flips = int(np.sum(turn > FLIP_ANGLE))

    return RetargetMetrics(
        frames=T,
        frames_per_second=T / solve_time if solve_time > 0 else math.nan,
        penetration_frames=float(np.mean(terrain_d < -PENETRATION_TOL)),
        penetration_max=float(max(0.0, -terrain_d.min())),
        sliding_mean=float(sliding.mean()) if sliding.size else 0.0,
        sliding_max=float(sliding.max()) if sliding.size else 0.0,
        sliding_frames=float(np.mean(sliding > SLIDING_TOL)) if sliding.size else 0.0,
        contact_precision=hits / total if total else 1.0,
        self_collision_frames=float(np.mean(self_d < 0.0)) if pair_idx else 0.0,
        position_limit_violations=pos_viol,
        velocity_limit_violations=vel_viol,
        tracking_error=float(err.mean()),
        tracking_by_level=by_level,
        jitter=jitter,
        flips=flips,
        conflict_frames=conflict_frames,
        series={
            "tracking": err.mean(axis=1),
            "terrain_distance": terrain_d,
            "self_distance": self_d,
            "sliding": per_frame_slide,
        },
    )


def _surface_distance(p: np.ndarray, terrain: Terrain, solids: list) -> float:
    """Unsigned-from-outside distance [m] from ``p`` to the nearest surface (floor, solids)."""
    d = math.inf if terrain.floor is None else abs(float(p[2] - terrain.floor))
    for s in solids:
        d = min(d, abs(_point_distance(p, s, None)))
    return d
