"""Helpers shared by several test files (tests import these, never each other or conftest).

Scenario dicts and their mutation, training-config files, task-table comparison, the
missions that the batched mission tests replay, and a planar rotation.
"""
import copy

import numpy as np
import pytest
import yaml

import stlcbf_gym as sg
from stlcbf_gym import CONFIG_DIR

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


def rot(theta):
    """Planar rotation acting on (v_x, v_y), omega untouched (3x3)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: the shipped train station's scenario file as a dict (copy it before changing it)
BASE = yaml.safe_load((CONFIG_DIR / "train_station.yaml").read_text())


def broken(mutate) -> str:
    """The ScenarioError message of the station after ``mutate(data)`` (which must break it)."""
    data = copy.deepcopy(BASE)
    mutate(data)
    with pytest.raises(sg.ScenarioError) as err:
        sg.Scenario.from_dict(data)
    return str(err.value)


def set_path(data: dict, path: tuple, value) -> None:
    """Set ``data[path[0]][path[1]]... = value`` in a nested scenario dict."""
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def exact_scenario(name: str, dt: float | None = None, short: bool = False) -> dict:
    """A shipped scenario (file ``name``) with the exact solver; optionally a coarser ``dt``
    (s) and (``short``) only the first task of the mission, so that episodes end within a test."""
    data = yaml.safe_load((CONFIG_DIR / name).read_text())
    data.setdefault("filter", {})["solver"] = "exact"
    if dt is not None:
        data["dt"] = dt
    if short:
        data["formula"], data["horizon"] = "F[0,10](dist(home_pose) <= 0.2) & F[5,15](dist(platform_1) <= 0.2)", 15.0
    return data


def write_train_config(tmp_path, **changes):
    """``configs/ppo.yaml`` on the random station with ``changes`` (``"ppo.gamma"`` sets a
    nested key), written to ``tmp_path / "ppo.yaml"``; returns the path."""
    data = yaml.safe_load((CONFIG_DIR / "ppo.yaml").read_text())
    data["scenario"] = str(CONFIG_DIR / "train_station_random.yaml")
    for key, value in changes.items():
        if "." in key:
            outer, inner = key.split(".")
            data[outer][inner] = value
        else:
            data[key] = value
    path = tmp_path / "ppo.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def same_rows(rows, expected) -> bool:
    """Task tables equal, floats to 1e-9 (robustness sums differ in their last bits)."""
    def close(a, b):
        if isinstance(a, float) and isinstance(b, float):
            return a == pytest.approx(b, abs=1e-9)
        return a == b
    return len(rows) == len(expected) and all(
        row.keys() == exp.keys() and all(close(row[k], exp[k]) for k in row) for row, exp in zip(rows, expected))


MISSION_PLACES = {"A": np.array([2.0, 3.0]), "B": np.array([8.0, 1.0]), "C": np.array([5.0, 6.0]),
                  "D": np.array([9.0, 8.0])}
#: missions over :data:`MISSION_PLACES` with F, G and U tasks, conjunctions, negations and
#: ``true``; goals that overlap (a task may be met at the sample it is activated: several
#: activations in one call)
MISSION_FORMULAS = [
    "F[0,30](dist(A) <= 0.5) & F[0,40](dist(B) <= 0.4 & dist(C) >= 1) & G[3,50](dist(D) >= 0.5) & "
    "(dist(C) >= 0.5 U[5,45] dist(D) <= 0.6)",
    "(true U[0,20] dist(B) <= 0.6) & G[0,60] !(dist(C) <= 0.3) & F[2,25](dist(B) <= 0.9) & "
    "F[0,50](dist(A) <= 0.6 & dist(A) <= 0.9)",
    "G[5,15](dist(A) >= 0.4) & F[0,12](dist(D) <= 0.5) & F[0,12.5](dist(D) <= 0.7) & F[0,45] true & G[0,8] true",
    "G[0,20](dist(C) >= 0.02 & dist(D) >= 0.02)",
]


def assert_same_pose(pose, expected, atol: float) -> None:
    """Poses (x, y, theta) (m, m, rad) equal to ``atol``, the heading as an angle: at the
    wrap point of [-pi, pi) a rounding-level turn sends the same heading to either end
    (tests/regressions/test_vector_heading_matches_single_at_the_wrap.py)."""
    pose, expected = np.asarray(pose, dtype=float), np.asarray(expected, dtype=float)
    np.testing.assert_allclose(pose[:2], expected[:2], rtol=0, atol=atol)
    assert abs(np.remainder(pose[2] - expected[2] + np.pi, 2 * np.pi) - np.pi) <= atol, (pose[2], expected[2])


def g_definition(robot, theta):
    """``R inv(B(theta).T)`` per heading theta (N,), (N, 3, 3), from OmniRobot.B (the paper's matrix)."""
    return robot.wheel_radius * np.linalg.inv(np.stack([robot.B(th).T for th in np.atleast_1d(theta)]))


def rk4_rows(robot, x, u, dt, n=1000):
    """Fine RK4 of ``xdot = g(theta) u`` (u held over dt) for rows x (N, 3), u (N, 3), g from its definition."""
    h = dt / n

    def f(s):
        return np.einsum("nij,nj->ni", g_definition(robot, s[:, 2]), u)

    x = np.array(x, dtype=float)
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
