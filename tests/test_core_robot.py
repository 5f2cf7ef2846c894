"""The kinematics' row kernels (stlcbf_gym.core.robot) against the definition over N rows:
``g(theta) = R inv(B(theta).T)`` (METHOD.md §1), a fine RK4 of ``xdot = g(theta) u``, and
hand cases. OmniRobot and StationEnv call the same kernels with N = 1 (tests/test_robot.py
checks that case against hand values); here a row of a batch equals its N = 1 call bit
for bit, so the single and the vector env cannot step apart."""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.core.robot import action_to_wheels_batch, step_batch, twist_batch, wheel_speeds_batch
from stlcbf_gym.robot import OmniRobot

from helpers import g_definition, rk4_rows

ROBOTS = [OmniRobot(), OmniRobot(wheel_radius=0.05, body_radius=0.35, u_max=40.0)]


def random_states(rng, n):
    return np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-np.pi, np.pi, n)])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("robot", ROBOTS)
def test_step_matches_a_fine_rk4_of_the_definition_row_for_row(robot, rng):
    n = 40
    state = random_states(rng, n)
    u = rng.uniform(-robot.u_max, robot.u_max, (n, 3))
    # turns too small for sin(wdt)/w (the series branch, |w dt| < 1e-9), slow turns
    # (1e-9 < |w dt| < 1e-4, where 1 - cos(w dt) used to cancel) and faster ones
    omega = np.array([0.0, 1e-13, -1e-12, 2e-10, 3e-7, -2e-5, 1e-4, -1e-3, 5e-3, 0.2])
    u[:10] = wheel_speeds_batch(robot, np.zeros(10), np.column_stack([np.full(10, 0.7), np.full(10, -0.4), omega]))
    for dt in (0.01, 0.3):
        out = step_batch(robot, state, u, dt)
        ref = rk4_rows(robot, state, u, dt, n=300)
        np.testing.assert_allclose(out[:, :2], ref[:, :2], rtol=0, atol=1e-9)
        assert np.max(np.abs(wrap(out[:, 2] - ref[:, 2]))) < 1e-9
        assert np.all((out[:, 2] >= -np.pi) & (out[:, 2] < np.pi))


@pytest.mark.parametrize("robot", ROBOTS)
def test_a_row_of_the_batch_is_its_single_robot_call_bit_for_bit(robot, rng):
    n = 64
    state, theta = random_states(rng, n), rng.uniform(-4.0, 4.0, n)
    u, twist = rng.uniform(-robot.u_max, robot.u_max, (n, 3)), rng.uniform(-3.0, 3.0, (n, 3))
    np.testing.assert_array_equal(step_batch(robot, state, u, 0.05),
                                  [robot.step(x, ui, 0.05) for x, ui in zip(state, u)])
    np.testing.assert_array_equal(twist_batch(robot, theta, u), [robot.twist(th, ui) for th, ui in zip(theta, u)])
    np.testing.assert_array_equal(wheel_speeds_batch(robot, theta, twist),
                                  [robot.wheel_speeds(th, v) for th, v in zip(theta, twist)])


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
def test_twist_and_wheel_speeds_are_the_definition_and_its_inverse(robot, rng):
    n = 300
    theta = rng.uniform(-4.0, 4.0, n)
    u = rng.uniform(-robot.u_max, robot.u_max, (n, 3))
    twist = rng.uniform(-3.0, 3.0, (n, 3))
    g = g_definition(robot, theta)
    np.testing.assert_allclose(twist_batch(robot, theta, u), np.einsum("nij,nj->ni", g, u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(wheel_speeds_batch(robot, theta, twist), np.linalg.solve(g, twist[..., None])[..., 0],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(twist_batch(robot, theta, wheel_speeds_batch(robot, theta, twist)), twist, atol=1e-12)


def test_equal_wheel_speeds_turn_in_place():
    """B(theta).T [0, 0, omega] = L omega for every wheel, so equal u gives omega = R u / L."""
    robot = OmniRobot()
    theta = np.array([0.0, 1.0, -2.5])
    out = twist_batch(robot, theta, np.full((3, 3), 10.0))
    np.testing.assert_allclose(out, [[0.0, 0.0, 0.02 * 10.0 / 0.2]] * 3, atol=1e-15)


@pytest.mark.parametrize("config", ["train_station.yaml", "train_station_random.yaml", "example1.yaml"])
def test_action_to_wheels_clips_scales_and_saturates_as_defined(config, rng):
    """Against the definition: clip to [-1, 1], scale, ``g(theta)^-1``, and a row whose
    fastest wheel exceeds u_max divided by its peak over u_max; StationEnv gives the same."""
    env = sg.StationEnv(sg.CONFIG_DIR / config)
    robot, n = env.robot, 300
    theta = rng.uniform(-np.pi, np.pi, n)
    action = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)  # beyond [-1, 1] too: clipped
    action[:50] *= 0.05  # small actions: no wheel saturates
    wanted = np.linalg.solve(g_definition(robot, theta), (np.clip(action.astype(float), -1, 1) * env.twist_scale)[..., None])[..., 0]
    peak = np.max(np.abs(wanted), axis=1)
    wanted /= np.maximum(1.0, peak / robot.u_max)[:, None]
    batch = action_to_wheels_batch(robot, env.twist_scale, theta, action)
    np.testing.assert_allclose(batch, wanted, rtol=1e-12, atol=1e-9)
    assert np.max(np.abs(batch)) <= robot.u_max * (1 + 1e-15)
    assert np.any(peak > robot.u_max) and np.all(peak[:50] < robot.u_max)  # both cases happened
    for th, act, row in zip(theta[:20], action[:20], batch[:20]):
        env.state = np.array([0.0, 0.0, th])
        np.testing.assert_array_equal(env.action_to_wheels(act), row)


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
        vx, vy, w_exact = robot.g0 @ u  # the turn the wheels give, in the code's own rounding
        k = w_exact * dt
        a, b = dt * (1.0 - k * k / 6.0), dt * k / 2.0 * (1.0 - k * k / 12.0)
        x = step_batch(robot, np.zeros((1, 3)), u[None], dt)[0]
        assert abs(x[1] - (b * vx + a * vy)) < 1e-15
