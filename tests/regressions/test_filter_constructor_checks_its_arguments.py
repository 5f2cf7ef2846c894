"""Regression (fixed): the standalone ``SafetyFilter`` constructor does not check
its arguments. A formula place missing from ``places`` raises a bare ``KeyError:
'goal'`` from deep in ``Mission``; ``map_bounds`` of the wrong length raises Python's
"not enough values to unpack"; a non-SPD ``Q`` is refused without showing the value.
"""
import numpy as np
import pytest

from stlcbf_gym import OmniRobot, SafetyFilter, World
from stlcbf_gym.scenario import ObstaclesSpec, ZonesSpec

WORLD = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
FORMULA = "F[0,10](dist(goal) <= 0.2)"


def test_formula_place_missing_from_places():
    with pytest.raises(ValueError, match=r"places.*'goal'.*\['home'\]"):
        SafetyFilter(OmniRobot(), FORMULA, {"home": (1.0, 1.0)}, WORLD, (0, 10, 0, 10), 0.01)


def test_map_bounds_wrong_length():
    with pytest.raises(ValueError, match=r"map_bounds.*\(0, 10, 0\)"):
        SafetyFilter(OmniRobot(), FORMULA, {"goal": (8.0, 5.0)}, WORLD, (0, 10, 0), 0.01)


def test_q_error_shows_the_value():
    with pytest.raises(ValueError, match=r"Q must be .*got .*-1"):
        SafetyFilter(OmniRobot(), FORMULA, {"goal": (8.0, 5.0)}, WORLD, (0, 10, 0, 10), 0.01, Q=-np.eye(3))
