"""Regression: random placement kept obstacles clear of the start place only, not of
the box that ``robot.start_perturbation`` draws the start from, so with
``clearance: 0`` some seeds of the random station started inside an obstacle."""
import copy

import numpy as np
import pytest
import yaml

import stlcbf_gym as sg
from stlcbf_gym.scenario import ObstaclesSpec

RANDOM = yaml.safe_load((sg.CONFIG_DIR / "train_station_random.yaml").read_text())
L = RANDOM["robot"]["body_radius"]
START = np.array(RANDOM["places"]["charge_pose"])
HALF = RANDOM["robot"]["start_perturbation"]


def random_station(clearance):
    data = copy.deepcopy(RANDOM)
    data["obstacles"]["random"]["clearance"] = clearance
    return data


def test_random_placement_without_clearance_never_starts_in_collision():
    env = sg.StationEnv(random_station(0.0))
    bad = {}
    for seed in range(10_000):
        env.reset(seed=seed)
        p = env.state[:2]
        # clearance from the world's obstacle discs at t = 0 and the robot's body radius
        positions, _, radii = env.world.obstacles(0.0)
        clearance = np.min(np.sqrt(((positions - p) ** 2).sum(axis=1)) - radii) - L
        if clearance < 0.0:
            bad[seed] = round(float(clearance), 3)
    assert not bad, f"seeds starting in collision (seed: clearance m): {bad}"


def test_every_sweep_keeps_the_clearance_from_the_whole_start_box():
    sc = sg.Scenario.from_dict(random_station(0.5))
    world = sg.World.from_scenario(sc)
    for seed in range(2000):
        world.reset(np.random.default_rng(seed))
        # a person's path stays within its amplitude of its centre; a static one's is its centre
        centres = np.array([o.center for o in world.static_obstacles] + [o.center for o in world.moving_obstacles])
        sweep = np.array([o.radius for o in world.static_obstacles]
                         + [o.radius + o.amplitude for o in world.moving_obstacles])
        # distance from each centre to the square [START - HALF, START + HALF]^2
        outside = np.clip(np.abs(centres - START) - HALF, 0.0, None)
        gap = np.hypot(outside[:, 0], outside[:, 1]) - sweep - L
        assert gap.min() > 0.5, f"seed {seed}: a sweep comes within {gap.min():.3f} m of a possible start"


def test_reset_refuses_to_return_a_start_in_collision():
    # An obstacle put on the start behind validation's back: reset must not hand the
    # state out, and must name the seed.
    env = sg.StationEnv(sg.CONFIG_DIR / "train_station.yaml")
    zones, obstacles = env.scenario.zones, ObstaclesSpec(static=[{"center": START, "radius": 0.3}])
    env.world = sg.World(zones, obstacles)
    with pytest.raises(RuntimeError, match=r"reset\(seed=3\).*collision"):
        env.reset(seed=3)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(3))
