"""Motion retargeting: human keypoint trajectories onto a robot, one strict cascade per frame.

* :mod:`~wbik.retarget.motion`: :class:`HumanMotion` and :func:`load_motion` (``.npy``,
  ``.npz``, BVH);
* :mod:`~wbik.retarget.skeletons`: named joint sets (``retarget/skeletons/*.toml``);
* :mod:`~wbik.retarget.mapping`: the human-to-robot mapping files
  (``retarget/mappings/*.toml``);
* :mod:`~wbik.retarget.terrain`: the ground and convex solids of the scene;
* :mod:`~wbik.retarget.contact`: foot contact of the human;
* :mod:`~wbik.retarget.pipeline`: the stack and the per-frame loop (:func:`retarget`);
* :mod:`~wbik.retarget.metrics`: penetration, sliding, contact, limits, tracking, jitter;
* :mod:`~wbik.retarget.outputs`: ``.npz``, CSV, metrics report, plot and HTML replay;
* :mod:`~wbik.retarget.data`: fetching holosoma-retargeting's real captures;
* :mod:`~wbik.retarget.dataset`: whole datasets, one task a clip, resumable, on Ray.

This package imports the core (robot, tasks, solver) and ``wbik.scenario``'s file reader;
nothing below it imports it.
"""

from wbik.retarget.data import example_clip, fetch_demo_data
from wbik.retarget.dataset import ClipJob, ClipOutcome, RetargetOptions, retarget_dataset
from wbik.retarget.mapping import RetargetMapping, load_mapping, mapping_names
from wbik.retarget.metrics import RetargetMetrics, evaluate
from wbik.retarget.motion import HumanMotion, MotionFileError, load_motion
from wbik.retarget.outputs import write_outputs
from wbik.retarget.pipeline import Retargeter, RetargetResult, retarget
from wbik.retarget.skeletons import Skeleton, load_skeleton, skeleton_names
from wbik.retarget.terrain import Solid, Terrain

__all__ = [
    "ClipJob",
    "ClipOutcome",
    "HumanMotion",
    "MotionFileError",
    "RetargetMapping",
    "RetargetMetrics",
    "RetargetOptions",
    "RetargetResult",
    "Retargeter",
    "Skeleton",
    "Solid",
    "Terrain",
    "evaluate",
    "example_clip",
    "fetch_demo_data",
    "load_mapping",
    "load_motion",
    "load_skeleton",
    "mapping_names",
    "retarget",
    "retarget_dataset",
    "skeleton_names",
    "write_outputs",
]
