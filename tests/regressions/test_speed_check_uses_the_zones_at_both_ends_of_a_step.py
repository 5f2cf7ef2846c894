"""Pins the env's speed check to the lower limit of the zones at the two ends of a step:
a step from the default zone (1.5 m/s) into the corridor (3 m/s) at 2.5 m/s is over the
limit of the place it started from.

Caught bug (injected into a copy): checking against the zone at the end of the step
only (``limit = limit_end``) let that step pass as within 3 m/s; the whole suite had
passed with it."""
import numpy as np
import pytest

import stlcbf_gym as sg

from helpers import minimal_dict  # noqa: E402

# a corridor like the train station's (configs/train_station.yaml): a polygon zone with
# limit 3 m/s inside, 1.5 m/s (the default) outside; here its top edge is y = 4 m
CORRIDOR = {"default_limit": 1.5,
            "regions": [{"name": "corridor", "polygon": [[1.0, 1.0], [19.0, 1.0], [19.0, 4.0], [1.0, 4.0]],
                         "limit": 3.0}]}


def test_a_step_from_outside_into_the_corridor_at_2p5_m_s_is_a_violation():
    # start 0.02 m above the corridor; 2.5 m/s along -y for dt = 0.01 s moves 0.025 m:
    # the step ends 0.005 m inside it
    env = sg.StationEnv(minimal_dict(dt=0.01, zones=CORRIDOR,
                                     places={"start": [5.0, 4.02], "goal": [15.0, 2.5]}))
    env.reset(seed=0)
    assert env.world.speed_limit(env.state[:2], 0.0) == 1.5
    _, _, _, _, info = env.step(np.array([0.0, -2.5 / 3.0, 0.0]))  # twist_scale 3 m/s: 2.5 m/s
    assert env.state[1] == pytest.approx(3.995, abs=1e-12)
    assert env.world.speed_limit(env.state[:2], env.time) == 3.0  # the step ended inside the corridor
    assert info["speed"] == pytest.approx(2.5, rel=1e-12)
    assert info["v_max_here"] == 1.5
    assert info["speed_violation"] is True and info["collision"] is False
    assert info["cost"] == 1.0
