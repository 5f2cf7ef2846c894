"""Regression: a call with the robot exactly at an obstacle's centre put NaN rows
(n = d / |d| with |d| = 0) into OSQP, and the corrupted factorisation made every later
call brake at ladder 3, even after reset() and at a harmless state."""
import numpy as np

import stlcbf_gym as sg


def test_robot_at_obstacle_centre_does_not_poison_the_solver(make_scenario):
    sc = make_scenario(obstacles={"static": [{"center": [5.0, 8.0], "radius": 0.3}]})
    filt = sg.SafetyFilter.from_scenario(sc)
    u, info = filt.nominal(np.array([5.0, 8.0, 0.0]), 0.0)
    assert np.all(np.isfinite(u)) and info["ladder"] == 3  # this part holds
    filt.reset()
    fresh = sg.SafetyFilter.from_scenario(sc)
    benign = np.array([2.0, 5.0, 0.0])
    u_fresh, info_fresh = fresh.nominal(benign, 0.0)
    assert info_fresh["ladder"] == 0
    u, info = filt.nominal(benign, 0.0)
    assert info["ladder"] == 0, info["solver_status"]
    np.testing.assert_allclose(u, u_fresh, atol=1e-6)


