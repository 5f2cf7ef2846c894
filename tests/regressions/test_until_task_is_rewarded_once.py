"""Regression: an U task paid the task reward twice (+10 for its right side and +10 for
its left side, which the mission keeps as a second, internal task). It is one temporal
task of the formula: +10 once, when its right side is met."""
import numpy as np

from stlcbf_gym import ShieldWrapper, StationEnv
from stlcbf_gym.envs.station import TASK_REWARD


def test_an_until_pays_the_task_reward_once(make_scenario):
    sc = make_scenario(formula="(dist(start) <= 50) U[0,10] (dist(goal) <= 0.2)",
                       places={"start": [2.0, 5.0], "goal": [4.0, 5.0]},
                       obstacles={"static": [{"center": [12.0, 8.0], "radius": 0.3}]})
    env = ShieldWrapper(StationEnv(sc), timing=False)
    env.reset(seed=0)
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(3))
        if terminated or truncated:
            break
    # the last step meets the right side, which decides the mission: no progress is paid on
    # it (the task switched off), no cost, no penalty, so its reward is the task reward alone
    assert terminated and info["mission_satisfied"] and info["cost"] == 0.0
    assert reward == TASK_REWARD
