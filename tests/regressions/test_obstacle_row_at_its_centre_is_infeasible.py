"""Regression: with the robot at an obstacle's centre the obstacle row's normal was
(1, 0) / 1e-12, not a unit vector, so the row asked for a mere 0.3 m/s along +x and was
feasible: OSQP's failure on the badly scaled row hid it, until the exact solver solved it
(and would have driven the robot on, deep inside the obstacle). Its first fix, a unit
normal e_x there, put ~1e11 m/s into the row's bound, where the slack rungs' rounding
then decided (the batch and the single filter took different rungs at the centre). The
row is the CBF row ``2 (p - p_o)' (G u - v_o) >= -k_o h_o`` divided by ``2 max(|p - p_o|,
1 mm)``: the same half-space everywhere, with a bound of ``k_o keep^2 / 2 mm`` at most
(~300 m/s here)."""
import numpy as np
import pytest

from stlcbf_gym import OmniRobot
from stlcbf_gym.shield.constraints import ConstraintSet

CENTRE, THETA, RADIUS, K_OBSTACLE, MARGIN = np.array([5.0, 8.0]), 0.3, 0.3, 2.0, 0.05
VELOCITY = np.array([0.2, -0.1])  # the obstacle's, m/s


def obstacle_row(offset):
    robot = OmniRobot()
    cons = ConstraintSet(robot, 32, 1, (0.0, 20.0, 0.0, 10.0), 1.0, K_OBSTACLE, 2.0, MARGIN)
    cons.update(CENTRE + offset, THETA, np.inf, np.zeros(2), 0.0, 1.5, CENTRE[None], VELOCITY[None],
                np.array([RADIUS]))
    row = cons.obstacle.start
    return robot, cons.A[row], cons.lower[row]


@pytest.mark.parametrize("offset", [(0.5, 0.2), (-0.3, 0.0), (4e-4, -3e-4), (0.0, 1e-9)])
def test_the_row_is_the_cbf_row_divided_by_twice_the_distance_floored_at_a_millimetre(offset):
    offset = np.array(offset)
    robot, A, lower = obstacle_row(offset)
    G = robot.g(THETA)[:2]  # m/s per rad/s
    h = offset @ offset - (robot.body_radius + RADIUS + MARGIN) ** 2  # by hand: h_o = |p - p_o|^2 - keep^2
    scale = 2.0 * max(np.linalg.norm(offset), 1e-3)
    np.testing.assert_allclose(A * scale, 2.0 * offset @ G, rtol=1e-12, atol=1e-15)
    assert lower * scale == pytest.approx(2.0 * offset @ VELOCITY - K_OBSTACLE * h, rel=1e-12)


def test_at_the_centre_no_wheel_speed_satisfies_the_row_and_its_bound_is_moderate():
    robot, A, lower = obstacle_row(np.zeros(2))
    np.testing.assert_array_equal(A, 0.0)  # no direction of motion changes h_o to first order
    keep = robot.body_radius + RADIUS + MARGIN
    assert lower == pytest.approx(K_OBSTACLE * keep ** 2 / 2e-3, rel=1e-12)  # > 0: infeasible; ~300 m/s
