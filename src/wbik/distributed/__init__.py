"""Dataset-scale work on Ray: batch IK, whole datasets, capability maps.

:func:`~wbik.distributed.engine.cluster` connects to a Ray cluster or starts a local one, and
:func:`~wbik.distributed.engine.map_tasks` runs one function over many inputs on it, in input
order, retrying tasks whose worker died. Ray is an extra: ``pip install "wbik[distributed]"``.
"""

from wbik.distributed.engine import Cluster, cluster, map_tasks

__all__ = ["Cluster", "cluster", "map_tasks"]
