"""The strict-priority cascade: one level after another, each never degrading those above.

- :mod:`~wbik.cascade.records`: a level's rows (:class:`LevelRows`), how it was solved
  (:class:`LevelInfo`), the result, and the thresholds.
- :mod:`~wbik.cascade.layout`: where each task's rows live in the solver's arrays.
- :mod:`~wbik.cascade.spaces`: the free space each level leaves, and its least squares.
- :mod:`~wbik.cascade.smoothing`: how much each level is damped (singularities, reversals).
- :mod:`~wbik.cascade.level_qp`: one level's QP and the certification of its answer.
- :mod:`~wbik.cascade.reference`: the cascade in NumPy (:func:`solve_cascade`).
- :mod:`~wbik.cascade.compiled`: the same closed forms compiled, for the common step.

It imports the QP backends (:mod:`wbik.qp`) and nothing above them; the solver
(:mod:`wbik.solver`) drives it.
"""

from wbik.cascade.records import CascadeResult, LevelInfo, LevelRows
from wbik.cascade.reference import solve_cascade

__all__ = ["CascadeResult", "LevelInfo", "LevelRows", "solve_cascade"]
