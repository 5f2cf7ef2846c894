"""Regression: with the robot at an obstacle's centre the obstacle row's normal was
(1, 0) / 1e-12, not a unit vector, so the row asked for a mere 0.3 m/s along +x and was
feasible: OSQP's failure on the badly scaled row hid it, until the exact solver solved it
(and would have driven the robot on, deep inside the obstacle)."""
import numpy as np

from stlcbf_gym import OmniRobot
from stlcbf_gym.shield.constraints import ConstraintSet


def test_at_the_centre_the_normal_is_a_unit_vector_and_no_wheel_speed_satisfies_the_row():
    robot = OmniRobot()
    cons = ConstraintSet(robot, 32, 1, (0.0, 20.0, 0.0, 10.0), 1.0, 2.0, 2.0, 0.05)
    centre = np.array([[5.0, 8.0]])
    cons.update(centre[0], 0.3, np.inf, np.zeros(2), 0.0, 1.5, centre, np.zeros((1, 2)), np.array([0.3]))
    row = cons.obstacle.start
    G = robot.g(0.3)[:2]  # the row is n' G(theta): recover its normal n
    normal = np.linalg.solve(G @ G.T, G @ cons.A[row])
    np.testing.assert_allclose(normal, [1.0, 0.0], atol=1e-12)  # e_x, a unit vector
    # the most any wheel speeds within the box can give the row: u_max * |A_row|_1
    best = robot.u_max * np.abs(cons.A[row]).sum()
    assert best < cons.lower[row]
