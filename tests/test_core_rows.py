"""BatchRows against the definition (the module docstring's table, in numpy, one robot
at a time), and ConstraintSet as its N = 1 view."""
import copy
import math
import pickle

import numpy as np
import pytest

from stlcbf_gym import OmniRobot
from stlcbf_gym.core.rows import BatchRows
from stlcbf_gym.shield.constraints import NO_BOUND, ConstraintSet

ARGS = (OmniRobot(), 32, 5, (0.0, 20.0, 0.0, 10.0), 1.0, 2.0, 2.0, 0.05)


def reference_rows(p, theta, b, db_dp, db_dt, v_max, pos, vel, radius, margin):
    """One robot's A (m, 3), lower, upper (m,) from the table: planar rows N G(theta),
    G = the first two rows of g(theta); then the wheel rows."""
    robot, n_sides, M, (x0, x1, y0, y1), k_alpha, k_obstacle, k_wall, obstacle_margin = ARGS
    L, G = robot.body_radius, robot.g(theta)[:2]
    normals, lower, upper = [], [], []
    normals.append(db_dp if b < np.inf else np.zeros(2))  # STL
    lower.append(-k_alpha * b - db_dt + margin if b < np.inf else -NO_BOUND)
    upper.append(NO_BOUND)
    for k in range(n_sides):  # the inscribed speed polygon
        normals.append([math.cos(2 * math.pi * k / n_sides), math.sin(2 * math.pi * k / n_sides)])
        lower.append(-NO_BOUND)
        upper.append(v_max * math.cos(math.pi / n_sides))
    for o in range(M):
        d = p - pos[o]
        dist = np.linalg.norm(d)
        h = dist ** 2 - (L + radius[o] + obstacle_margin) ** 2
        scale = 2.0 * max(dist, 1e-3)  # the CBF row 2 d'(v - v_o) >= -k h, divided by 2 max(|d|, 1 mm)
        normals.append(2.0 * d / scale)
        lower.append(2.0 * d @ vel[o] / scale - k_obstacle * h / scale)
        upper.append(NO_BOUND)
    for n, gap in (([1, 0], p[0] - x0), ([-1, 0], x1 - p[0]), ([0, 1], p[1] - y0), ([0, -1], y1 - p[1])):
        normals.append(n)
        lower.append(-k_wall * (gap - L - obstacle_margin))  # the walls keep the obstacles' margin
        upper.append(NO_BOUND)
    A = np.vstack([np.array(normals, dtype=float) @ G, np.eye(3)])
    return A, np.array(lower + [-robot.u_max] * 3), np.array(upper + [robot.u_max] * 3)


@pytest.mark.parametrize("order", ["indices", "all", "shuffled"])
def test_rows_of_every_robot_follow_the_table(order):
    rng = np.random.default_rng(0)
    n, M = 64, ARGS[2]
    rows, single = BatchRows(n, *ARGS), ConstraintSet(*ARGS)
    p = rng.uniform([0.5, 0.5], [19.5, 9.5], (n, 2))
    theta = rng.uniform(-np.pi, np.pi, n)
    b = np.where(rng.random(n) < 0.3, np.inf, rng.uniform(-1, 2, n))
    db_dp, db_dt = rng.normal(size=(n, 2)), rng.normal(size=n)
    v_max, margin = rng.uniform(0.5, 3.0, n), rng.uniform(0, 0.1, n)
    pos = rng.uniform(0, 20, (n, M, 2))
    pos[3, 2] = p[3]  # a robot at an obstacle's centre
    pos[5, 1] = p[5] + [3e-4, -2e-4]  # and one within 1 mm of it
    vel, radius = rng.normal(size=(n, M, 2)), rng.uniform(0.2, 0.5, (n, M))
    keep_out2 = (ARGS[0].body_radius + radius + ARGS[7]) ** 2
    robots = {"indices": np.arange(n), "all": slice(None), "shuffled": rng.permutation(n)}[order]
    j = np.arange(n)[robots]  # robot j[i] gets the i-th entry of each array
    rows.update(robots, p[j], theta[j], b[j], db_dp[j], db_dt[j], v_max[j], pos[j], vel[j], keep_out2[j], margin[j])
    for i in range(n):
        A, lower, upper = reference_rows(p[i], theta[i], b[i], db_dp[i], db_dt[i], v_max[i], pos[i], vel[i],
                                         radius[i], margin[i])
        np.testing.assert_allclose(rows.A[i], A, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(rows.lower[i], lower, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(rows.upper[i], upper)
        dist = np.linalg.norm(p[i] - pos[i], axis=1)
        np.testing.assert_allclose(rows.h_obstacles[i], dist ** 2 - keep_out2[i], rtol=1e-12, atol=1e-12)
        # the single robot's rows are the batch's with N = 1, bit for bit
        single.update(p[i], theta[i], b[i], db_dp[i], db_dt[i], v_max[i], pos[i], vel[i], radius[i], stl_margin=margin[i])
        np.testing.assert_array_equal(single.A, rows.A[i])
        np.testing.assert_array_equal(single.lower, rows.lower[i])
        np.testing.assert_array_equal(single.upper, rows.upper[i])
        np.testing.assert_array_equal(single.h_obstacles, rows.h_obstacles[i])
        u = rng.normal(size=3) * 100
        Au = A @ u
        assert rows.violation(np.array([i]), u[None], slice(0, rows.m))[0] == pytest.approx(
            max(0.0, np.max(np.maximum(lower - Au, Au - upper))), rel=1e-12, abs=1e-11)
        assert single.violation(u) == rows.violation(np.array([i]), u[None], slice(0, rows.m))[0]


def test_a_subset_update_leaves_the_other_robots_alone():
    rows = BatchRows(4, *ARGS)
    before = rows.A.copy(), rows.lower.copy(), rows.upper.copy()
    M = ARGS[2]
    z = np.zeros
    rows.update(np.array([2]), np.array([[3.0, 4.0]]), np.array([0.3]), np.array([1.0]), np.ones((1, 2)),
                np.zeros(1), np.array([2.0]), np.full((1, M, 2), 8.0), z((1, M, 2)), np.ones((1, M)), z(1))
    for arr, old in zip((rows.A, rows.lower, rows.upper), before):
        np.testing.assert_array_equal(np.delete(arr, 2, axis=0), np.delete(old, 2, axis=0))
        assert not np.array_equal(arr[2], old[2])


@pytest.mark.parametrize("copy_of", [copy.deepcopy, lambda c: pickle.loads(pickle.dumps(c))], ids=["deepcopy", "pickle"])
def test_a_copied_constraint_set_keeps_its_rows_tied_to_its_batch(copy_of):
    cons = copy_of(ConstraintSet(*ARGS))
    M = ARGS[2]
    pos, radius = np.full((M, 2), 8.0), np.full(M, 0.3)
    cons.update(np.array([3.0, 4.0]), 0.3, 1.0, np.ones(2), 0.0, 2.0, pos, np.zeros((M, 2)), radius)
    for name in ("A", "lower", "upper", "h_obstacles", "h_user"):
        view = getattr(cons, name)
        assert view.size == 0 or np.shares_memory(view, getattr(cons.batch, name)), name
    want = reference_rows(np.array([3.0, 4.0]), 0.3, 1.0, np.ones(2), 0.0, 2.0, pos, np.zeros((M, 2)), radius, 0.0)
    np.testing.assert_allclose(cons.A, want[0], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(cons.lower, want[1], rtol=1e-12, atol=1e-12)
