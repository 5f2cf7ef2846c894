"""BatchRows equals ConstraintSet robot by robot (the same rows, float for float)."""
import numpy as np
import pytest

from stlcbf_gym import OmniRobot
from stlcbf_gym.core.rows import BatchRows
from stlcbf_gym.shield.constraints import ConstraintSet

ARGS = (OmniRobot(), 32, 5, (0.0, 20.0, 0.0, 10.0), 1.0, 2.0, 2.0, 0.05)


@pytest.mark.parametrize("order", ["indices", "all", "shuffled"])
def test_rows_of_every_robot_equal_the_single_robot_rows(order):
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
    vel, radius = rng.normal(size=(n, M, 2)), rng.uniform(0.2, 0.5, (n, M))
    keep_out2 = (ARGS[0].body_radius + radius + ARGS[7]) ** 2
    robots = {"indices": np.arange(n), "all": slice(None), "shuffled": rng.permutation(n)}[order]
    j = np.arange(n)[robots]  # robot j[i] gets the i-th entry of each array
    rows.update(robots, p[j], theta[j], b[j], db_dp[j], db_dt[j], v_max[j], pos[j], vel[j], keep_out2[j], margin[j])
    for i in range(n):
        single.update(p[i], theta[i], b[i], db_dp[i], db_dt[i], v_max[i], pos[i], vel[i], radius[i], stl_margin=margin[i])
        np.testing.assert_allclose(rows.A[i], single.A, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(rows.lower[i], single.lower)
        np.testing.assert_array_equal(rows.upper[i], single.upper)
        np.testing.assert_array_equal(rows.h_obstacles[i], single.h_obstacles)
        u = rng.normal(size=3) * 100
        assert rows.violation(np.array([i]), u[None], slice(0, rows.m))[0] == pytest.approx(single.violation(u), abs=1e-11)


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
