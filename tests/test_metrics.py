"""The shared trajectory metrics against hand computations."""
import math

import numpy as np
import pytest

from stlcbf_gym.metrics import disc_gaps, jerk


def test_jerk_by_hand():
    # p3 - 3 p2 + 3 p1 - p0 = (7 - 9 + 3 - 0, 1) = (1, 1); |.| / dt^3 = sqrt(2) / 0.125
    p = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [7.0, 1.0]])
    np.testing.assert_allclose(jerk(p, 0.5), [8.0 * math.sqrt(2.0)], rtol=1e-12)
    # five positions give two samples; the second window is (1,0), (3,0), (7,1), (7,1):
    # 7 - 21 + 9 - 1 = -6, 1 - 3 + 0 - 0 = -2 -> sqrt(40) / 0.125
    p5 = np.vstack([p, [7.0, 1.0]])
    np.testing.assert_allclose(jerk(p5, 0.5), [8.0 * math.sqrt(2.0), 8.0 * math.sqrt(40.0)], rtol=1e-12)
    # a batch of trajectories is a leading axis
    np.testing.assert_allclose(jerk(np.stack([p5, 2.0 * p5]), 0.5), [jerk(p5, 0.5), 2.0 * jerk(p5, 0.5)], rtol=1e-12)
    assert jerk(p[:3], 0.5).shape == (0,)


def test_jerk_refuses_bad_input():
    with pytest.raises(ValueError, match="dt must be > 0"):
        jerk(np.zeros((4, 2)), 0.0)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., K, 2\)"):
        jerk(np.zeros(4), 0.1)


def test_disc_gaps_by_hand():
    # robot at (1, 1), L = 0.2: a disc 5 m away (3-4-5) of radius 0.3, and one overlapping it
    centres = np.array([[4.0, 5.0], [1.0, 1.5]])
    gaps = disc_gaps(np.array([1.0, 1.0]), centres, np.array([0.3, 0.4]), 0.2)
    np.testing.assert_allclose(gaps, [4.5, -0.1], atol=1e-12)
    # N robots, each with its own discs
    batch = disc_gaps(np.array([[1.0, 1.0], [4.0, 1.0]]), np.stack([centres, centres]), np.array([[0.3, 0.4]] * 2), 0.2)
    np.testing.assert_allclose(batch, [[4.5, -0.1], [4.0 - 0.5, math.hypot(3.0, 0.5) - 0.6]], atol=1e-12)
