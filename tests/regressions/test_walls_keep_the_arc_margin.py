"""A robot pushed into a wall while it slides along it and turns must not cross the wall.

The input is held over a step, so a turning robot moves along an arc that bends up to
``v w dt^2 / 2`` past the straight prediction of the rows (1.9 mm at dt = 0.05 s). The
wall rows had no margin for it: the reviewer's policy crossed the north wall by 0.84 mm
on rung 0 (plain QP solved). The walls now keep ``filter.obstacle_margin``, which the
dt rule sizes for that bend."""
import numpy as np
import pytest

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.envs.vector import StationVectorEnv


def slide(k: int, y: float, y_top: float) -> np.ndarray:
    """North to the wall, then into it, sliding east or west and turning either way."""
    if y < y_top - 0.5:
        return np.array([0.0, 1.0, 0.0])
    return np.array([1.0 if (k // 200) % 2 == 0 else -1.0, 1.0, 1.0 if (k // 7) % 2 else -1.0])


@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_a_turning_robot_pressed_into_a_wall_stays_inside(mode):
    env = ShieldWrapper(StationEnv(CONFIG_DIR / "train_station_random.yaml"), mode=mode, timing=False)
    env.reset(seed=0)
    base = env.unwrapped
    y_top = base.scenario.map.y.high - base.robot.body_radius
    closest = np.inf
    for k in range(1200):
        _, _, terminated, truncated, info = env.step(slide(k, base.state[1], y_top).astype(np.float32))
        assert not info["collision"], (k, info["safety_filter"]["ladder"], base.state[1] - y_top)
        closest = min(closest, y_top - base.state[1])
        if terminated or truncated:
            break
    assert closest < base.scenario.filter.obstacle_margin + 1e-3  # it did reach the wall's band


def test_the_vector_env_keeps_the_margin_too():
    n = 8
    venv = StationVectorEnv(n, CONFIG_DIR / "train_station_random.yaml", shield="adaptive")
    venv.reset(seed=0)
    y_top = venv.scenario.map.y.high - venv.robot.body_radius
    closest = np.full(n, np.inf)
    for k in range(1200):
        y = venv.state[:, 1]
        action = np.stack([slide(k, y[i], y_top) for i in range(n)])
        _, _, terminated, truncated, info = venv.step(action)
        assert not info["collision"].any(), (k, np.flatnonzero(info["collision"]))
        closest = np.minimum(closest, y_top - venv.state[:, 1])
    assert (closest < venv.scenario.filter.obstacle_margin + 1e-3).sum() >= n // 2
