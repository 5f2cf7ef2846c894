"""Regression (fixed): a slack rung's answer is accepted without checking its own
rows. ``SafetyFilter._solve`` checks the rows it keeps hard (rung 2: speed, obstacles,
walls, wheels; rung 3: the wheels only) but never that ``A u + S s`` meets the bounds
with the slacks ``s`` the solver returned. So a solver that reports *solved* with an
answer breaking a row its slack does not cover is accepted:

* rung 3: the unfiltered reference (2.5 m/s in a 1.5 m/s zone) with zero slacks passes
  as the emergency input - the unchecked action is applied;
* rung 2: an answer breaking the STL row with a reported slack of 0 passes, and
  ``info["stl_slack"]`` says the STL constraint held.

The documented rule (filter docstring, METHOD.md §5): "a solution counts only if OSQP
reports solved and every constraint holds within tolerance". Expected: both answers
rejected; with every rung rejected the filter brakes (u = 0) and says so.
"""
import numpy as np

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot
from stlcbf_gym.shield.backend import QPResult


def setup(make_scenario, formula="F[0,20](dist(goal) <= 0.2)", goal=(7.0, 5.0)):
    sc = make_scenario(formula=formula, places={"start": [2.0, 5.0], "goal": list(goal)},
                       obstacles={"static": [{"center": [12.0, 8.0], "radius": 0.3}]})
    return sg.SafetyFilter.from_scenario(sc, mode="fixed"), OmniRobot()


def answer(z, n_s):
    x = np.concatenate([z, np.zeros(n_s)])
    return lambda *a, **k: QPResult(x.copy(), "solved", 3, 0.0)


def fake(qp, z):
    """Both of the rung's solvers (OSQP and the exact certifier) report ``z`` as solved."""
    qp.solve = qp.certify = answer(z, qp.n_s)


def test_emergency_answer_breaking_its_rows_is_rejected(make_scenario):
    filt, robot = setup(make_scenario)
    u_ref = robot.wheel_speeds(0.0, [2.5, 0.0, 0.0])
    z = u_ref / robot.u_max
    for qp in (filt.qp, filt.qp_stl_relaxed, filt.qp_emergency):
        fake(qp, z)
    u, info = filt(np.array([2.0, 5.0, 0.0]), 0.0, u_ref)
    assert info["ladder"] == 3
    assert not np.allclose(u, u_ref)  # the unchecked reference must not be applied
    np.testing.assert_array_equal(u, np.zeros(3))
    assert "braking" in info["solver_status"]


def test_relaxed_answer_must_cover_the_stl_row_with_its_slack(make_scenario):
    # 10 m in 2 s needs v_x >= 4.7 m/s (tests/test_filter.py): u = 0 breaks the STL row by 4.7 m/s
    filt, robot = setup(make_scenario, formula="F[0,2](dist(goal) <= 0.2)", goal=(12.0, 5.0))
    fake(filt.qp, np.zeros(3))
    fake(filt.qp_stl_relaxed, np.zeros(3))  # u = 0 with slack 0
    u, info = filt(np.array([2.0, 5.0, 0.0]), 0.0, robot.wheel_speeds(0.0, [2.5, 0.0, 0.0]))
    stl_row = filt.cons.A[filt.cons.stl] @ u - filt.cons.lower[filt.cons.stl]
    # the faked rung-2 answer (u = 0, slack 0) breaks the STL row, so it is rejected and the
    # emergency rung (a real solve) answers; its reported slack covers the STL row's violation
    assert info["ladder"] == 3 and not np.allclose(u, 0.0)
    assert info["stl_slack"] >= -stl_row - 1e-6 > 0
