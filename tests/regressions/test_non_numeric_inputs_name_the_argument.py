"""Regression (fixed): non-numeric inputs surface numpy's or Python's own message
("could not convert string to float: 'abc'", "must be real number, not NoneType")
instead of one that names the argument and what is allowed. Seen for the env's
``action`` (bare and shielded) and the standalone filter's ``state``, ``u_ref`` and ``t``.
"""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym import OmniRobot, SafetyFilter, World
from stlcbf_gym.scenario import ObstaclesSpec, ZonesSpec

def make_filter():
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
    return SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world, (0, 10, 0, 10), 0.01)


@pytest.mark.parametrize("shielded", [False, True])
def test_string_action(shielded):
    env = sg.StationEnv(sg.CONFIG_DIR / "train_station.yaml")
    env = sg.ShieldWrapper(env, timing=False) if shielded else env
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be .*'abc'"):
        env.step("abc")


@pytest.mark.parametrize("arg,call", [
    ("state", lambda f: f("abc", 0.0, np.zeros(3))),
    ("u_ref", lambda f: f(np.array([1.0, 5.0, 0.0]), 0.0, "abc")),
    ("t", lambda f: f(np.array([1.0, 5.0, 0.0]), None, np.zeros(3))),
    ("t", lambda f: f(np.array([1.0, 5.0, 0.0]), "0.5", np.zeros(3))),
])
def test_non_numeric_filter_arguments(arg, call):
    with pytest.raises(ValueError, match=rf"^{arg} must be .*got"):
        call(make_filter())
