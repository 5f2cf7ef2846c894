"""Kinematics of the three-wheeled omnidirectional robot (METHOD.md §1)."""
import numpy as np
import pytest

from stlcbf_gym.robot import OmniRobot

from helpers import rk4_rows, rot

SQ3 = np.sqrt(3.0)


def hand_g0(R, L):
    """g(0) = R inv(B(0).T) derived by hand.

    B(0).T = [[0, 1, L], [-sqrt3/2, -1/2, L], [sqrt3/2, -1/2, L]], whose inverse is
    [[0, -1/sqrt3, 1/sqrt3], [2/3, -1/3, -1/3], [1/(3L), 1/(3L), 1/(3L)]].
    """
    return R * np.array([[0.0, -1.0 / SQ3, 1.0 / SQ3], [2.0 / 3.0, -1.0 / 3.0, -1.0 / 3.0],
                         [1.0 / (3 * L), 1.0 / (3 * L), 1.0 / (3 * L)]])


@pytest.mark.parametrize("R,L", [(0.02, 0.2), (0.05, 0.35)])
def test_g0_matches_hand_inverse(R, L):
    robot = OmniRobot(wheel_radius=R, body_radius=L, u_max=100.0)
    np.testing.assert_allclose(robot.g(0.0), hand_g0(R, L), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("theta", [0.0, 0.4, -2.1, 3.0])
def test_equal_wheel_speeds_give_pure_rotation(theta):
    robot = OmniRobot()
    c = 7.5
    twist = robot.g(theta) @ np.full(3, c)
    np.testing.assert_allclose(twist[:2], 0.0, atol=1e-14)
    assert twist[2] == pytest.approx(robot.wheel_radius * c / robot.body_radius, rel=1e-12)  # R u / L = 0.75


def test_x_velocity_of_antisymmetric_wheels_at_theta0():
    # wheel i speed = (row i of B(0).T) . v / R; for v = (vx, 0, 0): u = (0, -sqrt3/2, sqrt3/2) vx / R,
    # so u = c (0, -1, 1) gives vx = 2 R c / sqrt3, vy = 0, omega = 0.
    robot = OmniRobot()
    c = 10.0
    twist = robot.g(0.0) @ (c * np.array([0.0, -1.0, 1.0]))
    np.testing.assert_allclose(twist, [2 * 0.02 * c / SQ3, 0.0, 0.0], atol=1e-14)
    assert twist[0] == pytest.approx(0.2309401076758503, rel=1e-12)


def test_y_velocity_of_first_wheel_at_theta0():
    # v = (0, vy, 0): u = (vy, -vy/2, -vy/2) / R.
    robot = OmniRobot()
    vy = 0.8
    np.testing.assert_allclose(robot.g(0.0) @ (np.array([1.0, -0.5, -0.5]) * vy / 0.02), [0.0, vy, 0.0], atol=1e-13)


def test_wheel_speeds_inverts_g(rng):
    robot = OmniRobot()
    for _ in range(50):
        theta = rng.uniform(-np.pi, np.pi)
        v = rng.uniform(-3, 3, size=3)
        np.testing.assert_allclose(robot.g(theta) @ robot.wheel_speeds(theta, v), v, atol=1e-12)
        u = rng.uniform(-200, 200, size=3)
        np.testing.assert_allclose(robot.wheel_speeds(theta, robot.g(theta) @ u), u, atol=1e-9)


def test_g_is_rotation_of_g0(rng):
    robot = OmniRobot()
    for theta in rng.uniform(-4, 4, size=30):
        np.testing.assert_allclose(robot.g(theta), rot(theta) @ robot.g(0.0), atol=1e-15)


def test_max_planar_speed_reachable_in_every_direction():
    robot = OmniRobot()
    vmax = robot.max_planar_speed()
    assert vmax == pytest.approx(robot.wheel_radius * robot.u_max)
    for ang in np.linspace(0, 2 * np.pi, 73):
        for theta in (0.0, 1.0):
            u = robot.wheel_speeds(theta, [vmax * np.cos(ang), vmax * np.sin(ang), 0.0])
            assert np.max(np.abs(u)) <= robot.u_max * (1 + 1e-12)


def rk4(robot, x, u, dt, n=2000):
    """Fine RK4 of xdot = g(theta) u for one robot (u held), g from its definition."""
    return rk4_rows(robot, np.asarray(x, dtype=float)[None], np.asarray(u, dtype=float)[None], dt, n)[0]


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("seed", range(6))
def test_step_matches_fine_rk4(seed):
    rng = np.random.default_rng(seed)
    robot = OmniRobot()
    x0 = np.array([rng.uniform(0, 30), rng.uniform(0, 15), rng.uniform(-np.pi, np.pi)])
    u = rng.uniform(-200, 200, size=3)
    assert abs((robot.g(0) @ u)[2]) > 0.1  # genuinely rotating
    dt = rng.choice([0.01, 0.1, 0.5])
    x1 = robot.step(x0, u, dt)
    ref = rk4(robot, x0, u, dt)
    np.testing.assert_allclose(x1[:2], ref[:2], atol=1e-9)
    assert abs(wrap(x1[2] - ref[2])) < 1e-9
    assert -np.pi <= x1[2] < np.pi


def test_step_tiny_rotation_branch_matches_rk4():
    robot = OmniRobot()
    x0 = np.array([1.0, 2.0, 0.3])
    u = robot.wheel_speeds(0.0, [1.0, -0.5, 1e-8])  # omega*dt below 1e-9
    x1 = robot.step(x0, u, 0.05)
    np.testing.assert_allclose(x1, rk4(robot, x0, u, 0.05, n=200), atol=1e-12)


def test_step_without_rotation_is_straight(rng):
    robot = OmniRobot()
    for _ in range(10):
        theta = rng.uniform(-np.pi, np.pi)
        x0 = np.array([5.0, 5.0, theta])
        u = rng.uniform(-100, 100, size=3)
        u -= u.mean()  # omega = R sum(u) / (3L) = 0
        dt = 0.2
        v_world = robot.g(theta) @ u
        assert abs(v_world[2]) < 1e-12
        x1 = robot.step(x0, u, dt)
        disp = x1[:2] - x0[:2]
        assert np.linalg.norm(disp) == pytest.approx(np.linalg.norm(v_world[:2]) * dt, rel=1e-12)
        np.testing.assert_allclose(disp, v_world[:2] * dt, atol=1e-13)
        assert x1[2] == pytest.approx(theta, abs=1e-12)


def test_step_pure_rotation_keeps_position():
    robot = OmniRobot()
    x1 = robot.step(np.array([3.0, 4.0, 0.0]), np.full(3, 10.0), 0.5)  # omega = 1 rad/s
    np.testing.assert_allclose(x1, [3.0, 4.0, 0.5], atol=1e-14)
