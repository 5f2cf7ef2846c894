"""Pins the ω term of the STL row's discrete-time margin (``v_max |ω_ref| dt^2 / 2``,
``SafetyFilter`` docstring): with a turn held over the step the robot moves on an arc,
off its straight-line prediction, and ``b`` at the next sample must still be at least
``(1 - k_alpha dt) b`` at this one.

Caught bug (injected into a copy): the margin without its ω term let ``b`` fall below
``(1 - k_alpha dt) b`` in one step (by 1.4 mm for ω = 2 rad/s, dt = 0.25 s); before,
only the statistical soak test noticed."""
import math

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot

from helpers import minimal_dict  # noqa: E402

GOAL = np.array([12.0, 5.0])
EPS, B0, T = 0.2, 0.5, 8.0  # tolerance m, build margin m, window end s (fixed mode: t* = 8 s)


def h(p) -> float:
    """The reach predicate's h: eps minus the distance to the goal, m."""
    return EPS - math.hypot(p[0] - GOAL[0], p[1] - GOAL[1])


@pytest.mark.parametrize("omega", [2.0, -2.0])
@pytest.mark.parametrize("theta", [0.0, 1.0])
def test_b_keeps_its_decay_rate_over_one_step_with_the_turn_held(omega, theta):
    dt = 0.25
    sc = sg.Scenario.from_dict(minimal_dict(dt=dt, formula=f"F[0,{T:g}](dist(goal) <= {EPS})",
                                            places={"start": [2.0, 5.0], "goal": GOAL.tolist()}))
    k_alpha = sc.filter.k_alpha
    assert (k_alpha, sc.filter.b0) == (1.0, B0)
    filt = sg.SafetyFilter.from_scenario(sc, mode="fixed")
    robot = OmniRobot(sc.robot.wheel_radius, sc.robot.body_radius, sc.robot.u_max)
    x0 = np.array([2.0, 5.0, theta])
    u_ref = robot.wheel_speeds(theta, [0.0, 0.0, omega])  # turn on the spot: the STL row adds the translation
    u, info = filt(x0, 0.0, u_ref)
    assert info["ladder"] == 0 and info["b"] == pytest.approx(B0, abs=1e-12)
    assert robot.twist(theta, u)[2] == pytest.approx(omega, abs=1e-9)  # the turn is held over the step
    assert info["speed"] > 0.5  # and the robot moves: on an arc
    x1 = robot.step(x0, u, dt)
    # b by its definition: h - gamma, gamma linear from h(x0) - b0 at t = 0 to 0.5 eps at t* = 8 s
    gamma_0, gamma_inf = h(x0) - B0, 0.5 * EPS
    b1 = h(x1) - (gamma_0 + (gamma_inf - gamma_0) * dt / T)
    assert b1 >= (1.0 - k_alpha * dt) * B0
