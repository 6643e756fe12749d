"""Pictures of a motion: a self-contained HTML replay and matplotlib plots.

* :func:`replay_html` / :func:`write_replay` build one HTML file that replays a motion in
  meshcat's three.js viewer **offline**: the viewer's JavaScript bundle (shipped inside the
  ``meshcat`` Python package) is inlined, and every visual mesh of the robot is embedded as a
  binary triangle mesh (vertices and faces read from Pinocchio's visual ``GeometryModel``,
  optionally simplified by vertex clustering), so the page needs no server and no network.
  The page loops the motion; meshcat's control panel (top right) pauses, scrubs and slows it.
* :func:`plot_result` / :func:`write_plot` draw each task's error over time and each step's
  solve time (matplotlib, Agg: no display needed).

Both need the ``viz`` extra (``pip install "wbik[viz]"``: meshcat, matplotlib).

The package, one idea a module: :mod:`~wbik.viz.replay` (the HTML page),
:mod:`~wbik.viz.meshes` (triangle meshes of geometries and scene primitives),
:mod:`~wbik.viz.commands` (meshcat's msgpack commands), :mod:`~wbik.viz.plots` (matplotlib),
:mod:`~wbik.viz.extra` (the optional packages and :class:`VizUnavailableError`).
"""

from wbik.viz.extra import VizUnavailableError
from wbik.viz.extra import require_module as require_module
from wbik.viz.meshes import geometry_mesh as geometry_mesh
from wbik.viz.plots import plot_result, write_plot
from wbik.viz.replay import MARKER_COLORS as MARKER_COLORS
from wbik.viz.replay import animation_html, replay_html, write_replay

__all__ = [
    "VizUnavailableError",
    "animation_html",
    "plot_result",
    "replay_html",
    "write_plot",
    "write_replay",
]
