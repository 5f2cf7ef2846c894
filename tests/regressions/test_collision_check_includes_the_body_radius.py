"""Pins the env's collision check to the robot's body, not its centre: with the robot's
centre 0.1 m outside an obstacle's disc, the discs overlap by ``L - 0.1 = 0.1`` m.

Caught bug (injected into a copy): ``_clearance`` without ``- body_radius`` reported
``clearance = +0.1`` and no collision; the whole suite had passed with it."""
import numpy as np
import pytest

import stlcbf_gym as sg

from helpers import minimal_dict  # noqa: E402


def test_robot_0p1_m_from_an_obstacle_disc_collides_at_that_step():
    # obstacle centre (5, 5), radius 0.3; body radius L = 0.2 (the default); start 0.6 m
    # from the centre (clearance 0.6 - 0.3 - 0.2 = 0.1 m), then one step of 1 m/s along +x
    # for dt = 0.2 s: 0.4 m from the centre, 0.1 m outside the disc, clearance 0.1 - 0.2
    env = sg.StationEnv(minimal_dict(
        dt=0.2, places={"start": [4.4, 5.0], "goal": [7.0, 8.0]},
        obstacles={"static": [{"center": [5.0, 5.0], "radius": 0.3}]}))
    env.reset(seed=0)
    assert env.robot.body_radius == 0.2
    _, _, terminated, _, info = env.step(np.array([1.0 / 3.0, 0.0, 0.0]))  # twist_scale 3 m/s: 1 m/s
    assert env.state[0] == pytest.approx(4.6, abs=1e-12)
    assert info["clearance"] == pytest.approx(-0.1, abs=1e-12)
    assert info["collision"] is True and terminated
    assert info["speed_violation"] is False and info["cost"] == 1.0  # 1 m/s < 1.5 m/s: the collision alone
