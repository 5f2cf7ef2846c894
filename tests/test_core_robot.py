"""The batched kinematics (stlcbf_gym.core.robot) against OmniRobot and StationEnv, row for row."""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.core.robot import action_to_wheels_batch, planar_G, step_batch, twist_batch, wheel_speeds_batch
from stlcbf_gym.robot import OmniRobot

ROBOTS = [OmniRobot(), OmniRobot(wheel_radius=0.05, body_radius=0.35, u_max=40.0)]


def random_states(rng, n):
    return np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-np.pi, np.pi, n)])


@pytest.mark.parametrize("robot", ROBOTS)
def test_step_agrees_with_single_robot_over_random_states_and_inputs(robot, rng):
    n = 400
    state = random_states(rng, n)
    u = rng.uniform(-robot.u_max, robot.u_max, (n, 3))
    # turns too small for sin(wdt)/w (the series branch, |w dt| < 1e-9), slow turns
    # (1e-9 < |w dt| < 1e-4, where 1 - cos(w dt) used to cancel) and faster ones
    omega = rng.choice([0.0, 1e-13, -1e-12, 2e-10, 3e-7, -2e-5, 1e-4, -1e-3, 5e-3], size=100)
    u[:100] = [robot.wheel_speeds(0.0, (0.7, -0.4, w)) for w in omega]
    for dt in (0.01, 0.05, 0.3):
        batch = step_batch(robot, state, u, dt)
        single = np.array([robot.step(x, ui, dt) for x, ui in zip(state, u)])
        np.testing.assert_allclose(batch, single, rtol=0, atol=1e-12)
        assert np.all((batch[:, 2] >= -np.pi) & (batch[:, 2] < np.pi))


def test_step_hand_cases():
    """No turn: p + v dt; equal wheel speeds: a pure turn in place, heading wrapped."""
    robot = OmniRobot()
    theta = np.array([0.3, -2.0])
    v = np.array([[1.2, -0.5, 0.0], [0.0, 0.8, 0.0]])
    u = wheel_speeds_batch(robot, theta, v)
    out = step_batch(robot, np.array([[1.0, 2.0, 0.3], [-3.0, 4.0, -2.0]]), u, 0.5)
    np.testing.assert_allclose(out, [[1.6, 1.75, 0.3], [-3.0, 4.4, -2.0]], atol=1e-12)
    # u_i = L omega / R for a pure turn omega: 3 rad/s for 1.5 s from 2.0 rad ends at 6.5 - 2 pi rad
    omega = 3.0
    u = np.full((1, 3), robot.body_radius * omega / robot.wheel_radius)
    out = step_batch(robot, np.array([[5.0, 6.0, 2.0]]), u, 1.5)
    np.testing.assert_allclose(out, [[5.0, 6.0, 6.5 - 2 * np.pi]], atol=1e-12)


@pytest.mark.parametrize("robot", ROBOTS)
def test_twist_wheel_speeds_and_G_agree_with_single_robot(robot, rng):
    n = 300
    theta = rng.uniform(-4.0, 4.0, n)
    u = rng.uniform(-robot.u_max, robot.u_max, (n, 3))
    twist = rng.uniform(-3.0, 3.0, (n, 3))
    np.testing.assert_allclose(twist_batch(robot, theta, u),
                               [robot.twist(th, ui) for th, ui in zip(theta, u)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wheel_speeds_batch(robot, theta, twist),
                               [robot.wheel_speeds(th, v) for th, v in zip(theta, twist)], rtol=0, atol=1e-10)
    np.testing.assert_allclose(planar_G(robot, theta), [robot.g(th)[:2] for th in theta], rtol=0, atol=1e-15)
    # the two maps are inverse to each other
    np.testing.assert_allclose(twist_batch(robot, theta, wheel_speeds_batch(robot, theta, twist)), twist, atol=1e-12)


def test_equal_wheel_speeds_turn_in_place():
    """B(theta).T [0, 0, omega] = L omega for every wheel, so equal u gives omega = R u / L."""
    robot = OmniRobot()
    theta = np.array([0.0, 1.0, -2.5])
    out = twist_batch(robot, theta, np.full((3, 3), 10.0))
    np.testing.assert_allclose(out, [[0.0, 0.0, 0.02 * 10.0 / 0.2]] * 3, atol=1e-15)


@pytest.mark.parametrize("config", ["train_station.yaml", "train_station_random.yaml", "example1.yaml"])
def test_action_to_wheels_agrees_with_station_env(config, rng):
    env = sg.StationEnv(sg.CONFIG_DIR / config)
    n = 300
    theta = rng.uniform(-np.pi, np.pi, n)
    action = rng.uniform(-1.5, 1.5, (n, 3))  # beyond [-1, 1] too: clipped
    action[:50] *= 0.05  # small actions: no wheel saturates
    batch = action_to_wheels_batch(env.robot, env.twist_scale, theta, action.astype(np.float32))
    single = []
    for th, act in zip(theta, action.astype(np.float32)):
        env.state = np.array([0.0, 0.0, th])
        single.append(env.action_to_wheels(act))
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-10)
    assert np.max(np.abs(batch)) <= env.robot.u_max * (1 + 1e-15)
    assert np.any(np.isclose(np.max(np.abs(batch), axis=1), env.robot.u_max))  # saturation happened


def test_action_to_wheels_refuses_non_finite_and_misshaped_actions():
    robot = OmniRobot()
    action = np.zeros((4, 3))
    action[2, 1] = np.nan
    with pytest.raises(ValueError, match="action must be finite.*robot 2"):
        action_to_wheels_batch(robot, np.ones(3), np.zeros(4), action)
    with pytest.raises(ValueError, match=r"action must have shape \(N, 3\)"):
        action_to_wheels_batch(robot, np.ones(3), np.zeros(4), np.zeros((4, 2)))


def test_slow_turns_are_integrated_without_cancellation():
    """The arc's lateral term b = (1 - cos w dt) / w against its series
    dt (w dt) / 2 (1 - (w dt)^2 / 12), exact to ~1e-20 here: 1 - cos cancelled and lost up to
    1e-9 m per step for 1e-9 < |w dt| < 1e-4."""
    robot = OmniRobot()
    dt, v = 0.05, 2.0
    for wdt in (3e-9, 1e-7, 4e-6, 8e-5):
        w = wdt / dt
        u = robot.wheel_speeds(0.0, (v, 0.0, w))
        w_exact = (robot.g(0.0) @ u)[2]  # the turn the wheels give, in the code's own rounding
        x = robot.step(np.zeros(3), u, dt)
        k = w_exact * dt
        a, b = dt * (1.0 - k * k / 6.0), dt * k / 2.0 * (1.0 - k * k / 12.0)
        vx, vy = (robot.g(0.0) @ u)[:2]
        assert abs(x[1] - (b * vx + a * vy)) < 1e-15
        batch = step_batch(robot, np.zeros((1, 3)), u[None], dt)[0]
        assert abs(batch[1] - (b * vx + a * vy)) < 1e-15
