"""Regression (fixed): the emergency rung (3) trades the STL demand against the
safety rows. Its QP keeps the STL row with a slack weighted ``slack_weight`` (100) next
to the speed/obstacle/wall slacks (100x that), so a large STL demand - a deadline that
cannot be met, e.g. after a rebuild just before a window's end - pulls the robot
toward its goal *through* a person, or makes OSQP return "solved inaccurate" so that
the filter brakes (u = 0) in front of a 6 m/s person.

Rung 3 is documented as "minimise the violation of speed, obstacle and wall
constraints": its answer must not depend on the STL row at all. By hand (fast-mover
set-up of tests/test_filter.py): the person at (13, 5) runs +y at 6 m/s, the robot is
0.7 m ahead. The obstacle row asks v_y >= 6 - 2 h / 1.4 = 5.732 m/s (h = 0.49 - 0.55^2),
the speed row v_y <= 1.5 cos(pi/32) = 1.4928 m/s; both slacks weigh the same, so the
minimiser splits the difference: v_y = (1.4928 + 5.732) / 2 = 3.61 m/s (the input cost
||z||^2 is 1e-4 of the slack cost: it moves this by < 0.01 m/s).
"""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot

#: the 6 m/s person outruns the robot by design (its ScenarioWarning is expected)
pytestmark = pytest.mark.filterwarnings("ignore::stlcbf_gym.ScenarioWarning")

V_ESCAPE = (1.5 * np.cos(np.pi / 32) + (6.0 - 2.0 * (0.49 - 0.55**2) / 1.4)) / 2.0


def escape(window):
    data = {
        "name": "mover", "dt": 0.05, "horizon": 30.0, "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
        "robot": {"start_place": "start"}, "places": {"start": [2.0, 2.0], "goal": [13.0, 1.0]},
        "formula": f"F{window}(dist(goal) <= 0.2)", "zones": {"default_limit": 1.5},
        "obstacles": {"moving": [{"center": [10.0, 5.0], "amplitude": 3.0, "petals": 1.0, "angular_speed": 2.0,
                                  "phase": 0.0, "radius": 0.3}]},
    }
    filt = sg.SafetyFilter.from_scenario(sg.Scenario.from_dict(data), mode="fixed")
    u, info = filt.nominal(np.array([13.0, 5.7, 0.0]), 0.0)
    return (OmniRobot().g(0.0) @ u)[:2], info


def test_emergency_escape_with_a_reachable_deadline():
    v, info = escape("[0,20]")  # the goal lies behind the person; its demand is small
    assert info["ladder"] == 3
    assert v[1] == pytest.approx(V_ESCAPE, abs=0.05)


@pytest.mark.parametrize("window", ["[0,0.05]", "[0,0.01]"])  # STL demand about 100 and 500 m/s toward the goal
def test_emergency_escape_does_not_depend_on_the_deadline(window):
    v, info = escape(window)
    assert info["ladder"] == 3
    assert "braking" not in info["solver_status"]
    assert v[1] == pytest.approx(V_ESCAPE, abs=0.05)
