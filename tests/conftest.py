"""Small shared fixtures for the robot / world / barrier / filter / scenario tests."""
import copy

import numpy as np
import pytest

import stlcbf_gym as sg


def minimal_dict(**overrides):
    """A small valid scenario dict: empty 20 m x 10 m hall, one F task, no obstacles.

    Keyword overrides replace top-level keys (deep-copied).
    """
    data = {
        "name": "test",
        "dt": 0.05,
        "horizon": 60.0,
        "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
        "robot": {"start_place": "start"},
        "places": {"start": [2.0, 5.0], "goal": [7.0, 5.0]},
        "formula": "F[0,20](dist(goal) <= 0.2)",
        "zones": {"default_limit": 1.5},
    }
    data.update(copy.deepcopy(overrides))
    return data


@pytest.fixture
def make_scenario():
    """Factory: ``make_scenario(**top_level_overrides) -> Scenario``."""

    def _make(**overrides):
        return sg.Scenario.from_dict(minimal_dict(**overrides))

    return _make


@pytest.fixture(scope="session")
def station():
    """The shipped train-station scenario."""
    return sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def rot(theta):
    """Planar rotation acting on (v_x, v_y), omega untouched (3x3)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def solve_with_a_bad_argument(solve, change: dict) -> None:
    """Call a batched QP solver (``solve(H, f, A, lo, hi, tol=, max_iter=)``) on a small
    valid problem (N = 2, m = 5, n = 3) with the arguments in ``change`` replaced."""
    args = dict(H=np.eye(3), f=np.zeros((2, 3)), A=np.zeros((2, 5, 3)), lo=np.zeros((2, 5)), hi=np.ones((2, 5)))
    args.update(change)
    kwargs = {k: args.pop(k) for k in ("tol", "max_iter") if k in args}
    solve(args["H"], args["f"], args["A"], args["lo"], args["hi"], **kwargs)
