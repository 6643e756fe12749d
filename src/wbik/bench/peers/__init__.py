"""The same stacks through Pink and PlaCo, side by side with wbik, with ratios.

Both peers have two levels: hard equality tasks (Pink's ``constraints``, PlaCo's ``"hard"``)
and one weighted level (cost ``c`` in wbik is weight ``c**2`` in PlaCo, ``cost=c`` in Pink).
A scenario maps onto them only as it is:

* level 0 tasks become hard equalities and level 1 the weighted level; or, with nothing at
  level 0, level 1 becomes the hard equalities and level 2 the weighted level (the same
  solution as wbik's strict priorities while level 1 is feasible; a peer whose hard level is
  not feasible fails that step, which is reported); or a single level is weighted;
* a stack with more strict levels than that, an inequality task (bands, the support polygon,
  collision rows), a task type the peer lacks, per-axis costs or masks PlaCo cannot take, a
  hard position, orientation or masked task for Pink (its constraints take a task's whole
  error), acceleration limits, scaled velocity limits or limit margins, or a planar base
  (PlaCo's floating base is 6-D) is reported as not expressible, with the reason, and not run.

Every side is timed the same way: ``solve + integrate`` of each control step (kinematics
update included), the scenario's targets being set before the clock starts. Accuracy is
measured on every side with wbik's own tasks at the configuration reached (per-level error
norms, as in :mod:`wbik.bench.scenarios`). Ratios are ``peer / wbik`` (above 1: wbik faster).

The package, one module a peer: :mod:`~wbik.bench.peers.mapping` (the two-level mapping and
:class:`NotExpressible`), :mod:`~wbik.bench.peers.pink` (:class:`PinkSide`),
:mod:`~wbik.bench.peers.placo` (:class:`PlacoSide`), :mod:`~wbik.bench.peers.run` (wbik's own
side, :func:`drive` and :func:`run_peers`); and, for the reach protocol rather than the
scenarios, :mod:`~wbik.bench.peers.rtb` (Robotics Toolbox's ``ik_LM`` on the same URDF, see
:mod:`wbik.bench.reach`), imported only when asked for.
"""

from wbik.bench.peers.mapping import NotExpressible, two_levels
from wbik.bench.peers.pink import PinkSide, pink_solver
from wbik.bench.peers.placo import PlacoSide
from wbik.bench.peers.run import PEERS, Side, WbikSide, drive, peer_missing, run_peers

__all__ = [
    "PEERS",
    "NotExpressible",
    "PinkSide",
    "PlacoSide",
    "Side",
    "WbikSide",
    "drive",
    "peer_missing",
    "pink_solver",
    "run_peers",
    "two_levels",
]
