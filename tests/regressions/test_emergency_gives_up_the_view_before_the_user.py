"""With the guided user right behind the camera, the emergency rung must not back into them.

Right behind the robot (bearing pi) the two view rows form a saddle: turning either way
helps one and hurts the other, so every step falls to the emergency rung. That rung
weighed the view and band rows like the personal-space row, and backing towards the user
helps both view rows: the reviewer's robot drove into the user (0.599 m from the centre,
inside the 0.6 m collision distance) at t = 2.2 s. The comfort rows (view, band) now give
way first: weight ``slack_weight``, against 100x for the collision rows."""
import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.envs.vector import StationVectorEnv


def behind() -> dict:
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided.yaml").read_text())
    data["dt"], data["filter"]["solver"] = 0.05, "exact"
    data["user"]["start"] = [-1.5, 0.0]  # on the camera's axis, behind it
    return data


def test_the_single_filter_keeps_out_of_the_users_personal_space():
    env = ShieldWrapper(StationEnv(behind()), timing=False)
    _, info = env.reset(seed=0)
    assert not info["user"]["in_view"]
    rungs = []
    for _ in range(200):  # 10 s
        _, _, terminated, truncated, info = env.step(np.zeros(3))
        assert not info["collision"] and not info["user"]["collision"], info["user"]["distance"]
        rungs.append(info["safety_filter"]["ladder"])
        if terminated or truncated:
            break
    assert 3 in rungs  # the saddle was met: the emergency rung answered it


@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_the_vector_shield_keeps_out_too(mode):
    venv = StationVectorEnv(4, behind(), shield=mode)
    venv.reset(seed=0)
    for _ in range(200):
        _, _, _, _, info = venv.step(np.zeros((4, 3)))
        assert not info["collision"].any()
