"""Regression: ``dist(x) <= 1e-300`` was accepted, though no controller can steer the robot
into it: a step moves the robot at most ``v_max dt`` from coordinates up to ``C``, and
float64 resolves that to about ``2^-52 (C + v_max dt)`` m. A tolerance below that bound
is refused, by the scenario and by the standalone filter, with the bound in the message.
"""
import numpy as np
import pytest

from stlcbf_gym import OmniRobot, SafetyFilter, World
from stlcbf_gym.scenario import ObstaclesSpec, Scenario, ZonesSpec

from helpers import BASE, broken  # noqa: E402  (the scenario-mutation helper)

# The train station: coordinates up to C = 34 m (x in [0, 34]), highest limit 3 m/s (the
# corridor), dt = 0.01 s: 2.220446e-16 * (34 + 0.03) = 7.5562e-15 m
STATION_BOUND = 2.220446049250313e-16 * 34.03


def with_tolerance(eps):
    return lambda d: d.__setitem__("formula", BASE["formula"].replace("dist(home_pose) <= 0.2",
                                                                      f"dist(home_pose) <= {eps!r}"))


@pytest.mark.parametrize("eps", [1e-300, 5e-324, 7.5e-15])
def test_a_tolerance_below_one_step_resolution_is_refused_with_the_bound(eps):
    msg = broken(with_tolerance(eps))
    assert f"field 'formula': the tolerance eps of ['dist(home_pose) <= {eps!r}']" in msg
    assert "must be > 0 m and at least 7.56e-15 m" in msg
    assert "C = 34 m, v_max = 3 m/s and dt = 0.01 s" in msg


def test_the_bound_lies_at_the_hand_computed_value():
    broken(with_tolerance(STATION_BOUND * (1 - 1e-9)))  # just below: refused
    data = dict(BASE)
    with_tolerance(STATION_BOUND * (1 + 1e-9))(data)
    assert Scenario.from_dict(data).stl is not None  # just above the bound: accepted


def test_the_standalone_filter_refuses_it_too():
    # map within [0, 10] m, limit 1.5 m/s, dt 0.01 s: 2.220446e-16 * 10.015 = 2.2238e-15 m
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
    with pytest.raises(ValueError, match=r"must be > 0 m and at least 2\.22e-15 m.*C = 10 m, v_max = 1\.5 m/s "
                                         r"and dt = 0\.01 s"):
        SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 1e-300)", {"goal": (8.0, 5.0)}, world,
                     (0, 10, 0, 10), dt=0.01)
    assert SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 1e-14)", {"goal": (8.0, 5.0)}, world,
                        (0, 10, 0, 10), dt=0.01).nominal(np.array([1.0, 5.0, 0.0]), 0.0)[1]["ladder"] == 0
