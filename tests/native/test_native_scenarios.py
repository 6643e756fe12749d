"""The native path against the NumPy reference on every shipped scenario: 100 steps of each
(or its whole motion when shorter), with the file's backend, DAQP and OSQP, both solvers
stepped from the same configuration at every step (so the comparison is step by step, not
two trajectories drifting apart)."""

from __future__ import annotations

import numpy as np
import pytest

import wbik

#: Steps agree to TOL (relative to the step's size, at least 1): measured, every scenario's
#: worst step is within 1.4e-13 of NumPy's, but one.
TOL = 1e-10
#: tiago_reach_far drives the arm towards the edge of its reach: its hand level nears a
#: singularity (still above the rank threshold), and its undamped least squares passes the two
#: paths' different rounding on amplified by the condition squared (the native closed form
#: reads a level's rows in the QR basis from R, NumPy multiplies them out). Measured worst:
#: 7.6e-6 (the retired numba kernel: 1.2e-9 in the first 12 steps, where the native core is at
#: 1.3e-8). Issue #18's singularity-robust levels are the cure; until then this bound.
#: tiago_dual_bimanual's hand level QP (step 57) has a Hessian of condition 1e12 (flat
#: directions held only by the 1e-12 damping floor): its certified optimum moves 2e-4 for a 1e-16
#: change of g, and the native and NumPy polishes of it, both exact to 4e-19 in stationarity,
#: differ by 5e-8. Measured worst step: 6.3e-10.
NEAR_SINGULAR = {"tiago_reach_far": 1e-4, "tiago_dual_bimanual": 1e-8}


@pytest.mark.parametrize("name", wbik.scenario_names())
def test_native_steps_equal_the_numpy_reference_on_every_scenario(name):
    scenario = wbik.load_stack(name)
    for qp in dict.fromkeys([scenario.qp, "daqp", "osqp"]):
        options = {k: v for k, v in scenario.solver_options.items() if k != "jit"}
        fast = wbik.Solver(scenario.stack, qp, **options)
        ref = wbik.Solver(scenario.stack, qp, jit=False, **options)
        conf_fast, conf_ref = scenario.configuration(), scenario.configuration()
        for k in range(min(scenario.steps, 100)):
            scenario.set_targets((k + 1) * scenario.dt)
            conf_fast.update(conf_ref.q)
            a = fast.step(conf_fast, scenario.dt)
            b = ref.step(conf_ref, scenario.dt)
            scale = max(1.0, float(np.abs(b.velocity).max()))
            err = float(np.abs(a.velocity - b.velocity).max())
            assert err <= NEAR_SINGULAR.get(name, TOL) * scale, (name, qp, k, err)
            assert a.status == b.status, (name, qp, k, a.violated, b.violated)
            conf_ref.integrate_inplace(b.velocity, scenario.dt)
