"""Pins the paper's adaptive rebuild (METHOD.md §4, Step 2) when the speed limit changes:
the moment the robot's look-ahead first reaches a slower zone, the active ``F`` task is
rebuilt at once with ``t* = t + Delta s / (P_i v_max_new)`` (``P_c = 0``: no infeasible
QP came first), and the plain QP (rung 0) answers.

Caught bug (injected into a copy): without the rebuild on a ``v_max`` change, the
ladder's ``P_c`` rung rescued the robot a little later, so every other test passed."""
import math

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot

from helpers import minimal_dict  # noqa: E402

GOAL = (10.0, 5.0)
SLOW = 0.75  # m/s, the zone from x = 6 m on; 1.5 m/s (the default) before it
P_I = 0.9


def test_a_drop_of_v_max_rebuilds_t_star_by_hand_on_rung_0():
    sc = sg.Scenario.from_dict(minimal_dict(
        places={"start": [2.0, 5.0], "goal": list(GOAL)}, formula="F[0,30](dist(goal) <= 0.2)",
        zones={"default_limit": 1.5,
               "regions": [{"name": "slow", "polygon": [[6.0, 0.0], [20.0, 0.0], [20.0, 10.0], [6.0, 10.0]],
                            "limit": SLOW}]}))
    assert sc.filter.P_i == P_I and sc.dt == 0.05
    filt = sg.SafetyFilter.from_scenario(sc, mode="adaptive")
    robot = OmniRobot(sc.robot.wheel_radius, sc.robot.body_radius, sc.robot.u_max)
    x = np.array([2.0, 5.0, 0.0])
    u, info = filt.nominal(x, 0.0)
    assert info["v_max"] == 1.5 and info["t_star"]["phi_1"] == pytest.approx(8.0 / (P_I * 1.5), rel=1e-12)
    for k in range(1, 400):
        x = robot.step(x, u, sc.dt)
        t = k * sc.dt
        u, info = filt.nominal(x, t)
        if info["v_max"] != 1.5:
            break
        assert info["ladder"] == 0
    else:
        raise AssertionError("the robot never came near the slow zone")
    assert info["v_max"] == SLOW and x[0] < 6.0  # the look-ahead saw the zone before the robot entered it
    delta_s = math.hypot(x[0] - GOAL[0], x[1] - GOAL[1])  # straight-line distance left, m
    assert info["ladder"] == 0 and info["P_c"] == 0
    assert info["t_star"]["phi_1"] == pytest.approx(t + delta_s / (P_I * SLOW), rel=1e-12)
    assert info["b"] == pytest.approx(sc.filter.b0, abs=1e-12)  # rebuilt at this very state
