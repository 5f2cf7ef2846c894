"""The vector env's poses against the single env's, on a robot that faces west.

The guided station starts the robot at ``start_heading = pi`` and the nominal controller
(zero action) commands no turn, so the heading sits on the wrap point of [-pi, pi) for
the whole episode: the shield's wheel speeds carry a turn rate of order 1e-15 rad/s whose
sign is rounding, and ``(theta + w dt + pi) % 2 pi - pi`` sends the same heading to
about -pi or to about +pi. The two paths' wheel speeds agree to ~1e-12 rad/s, yet their
reported headings differed by 2 pi from step 164 on (seed 0, adaptive; found by a probe
of the batch against the single path), and the pose comparison of
``tests/test_vector_env.py``, which compared the raw numbers, would have failed although
the robots were at the same pose. No wrap convention avoids this (any representation of
the circle on an interval is discontinuous somewhere, and nothing downstream uses the raw
angle: the observation and the rows take its cosine and sine); poses are compared with
the heading as an angle (``helpers.assert_same_pose``), as this test does.
"""
import math

import numpy as np
import yaml
from helpers import assert_same_pose

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.envs.vector import StationVectorEnv


def test_sub_env_pose_equals_the_single_envs_on_the_wrap_point():
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided.yaml").read_text())
    data["filter"]["solver"] = "exact"
    assert data["robot"]["start_heading"] == math.pi  # facing west: on the wrap point
    venv = StationVectorEnv(1, data, shield="adaptive")
    env = ShieldWrapper(StationEnv(data), mode="adaptive", timing=False)
    venv.reset(seed=0)
    env.reset(seed=0)
    for step in range(200):
        venv.step(np.zeros((1, 3)))
        env.step(np.zeros(3))
        single, batch = env.unwrapped.state, venv.state[0]
        assert_same_pose(batch, single, 1e-9)
        assert abs(single[2]) >= math.pi - 1e-9  # on the wrap point, where the raw number is rounding's
