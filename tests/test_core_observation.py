"""The batched observation (stlcbf_gym.core.observation) against StationEnv's, robot for robot.

Single envs are driven towards their current goals; robot i starts its comparison i * lag
seconds into its episode, so one batch holds robots at different times and task phases,
and robots whose episode ends are reset (a new seed) mid-batch.
"""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.core.observation import observe
from stlcbf_gym.core.world import BatchWorld

from helpers import minimal_dict

ONE_PERSON = minimal_dict(  # fewer obstacles (1) than observation slots (3)
    obstacles={"moving": [{"center": [5.0, 8.0], "amplitude": 1.0, "petals": 2.0, "angular_speed": 0.4,
                           "radius": 0.3}]},
    observation={"k_nearest": 3})


def make_env(config):
    return sg.StationEnv(config if isinstance(config, dict) else sg.CONFIG_DIR / config)


def task_inputs(envs):
    """goal (N, 2), a, b (N,), active (N,) from each env's current task (NaN / False without one)."""
    n = len(envs)
    goal, a, b, active = np.full((n, 2), np.nan), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, dtype=bool)
    for i, env in enumerate(envs):
        task = env.mission.current
        if task is None:
            continue
        goals = task.literals.q[task.literals.reach]
        if len(goals):
            goal[i] = goals[0]
        a[i], b[i], active[i] = task.a, task.b, task.active
    return goal, a, b, active


def towards_goal(env):
    """A normalised twist towards the current goal, pushed away from obstacles within 1.5 m, slowly turning."""
    task = env.mission.current
    goals = task.literals.q[task.literals.reach] if task is not None else np.zeros((0, 2))
    p = env.state[:2]
    move = np.clip(goals[0] - p, -0.5, 0.5) if len(goals) else np.zeros(2)
    if env.world.n_obstacles:
        pos, _, radii = env.world.obstacles(env.time)
        away = p - pos
        d = np.hypot(away[:, 0], away[:, 1])
        move = move + np.sum(away / d[:, None] * np.maximum(1.5 + radii - d, 0.0)[:, None], axis=0)
    return np.array([*np.clip(move, -1.0, 1.0), 0.3], dtype=np.float32)


def observe_envs(batch, envs, out=None):
    """The batched observation of the envs' current states, times and tasks."""
    state = np.stack([env.state for env in envs])
    t = np.array([env.time for env in envs])
    return observe(batch, state, t, *task_inputs(envs), envs[0].dt, envs[0].k_nearest, out=out)


def advance(envs, i, batch, seeds):
    """Step env i towards its goal; when its episode ends, check its last observation and
    reset it and batch robot i with the next seed."""
    env = envs[i]
    obs, _, terminated, truncated, _ = env.step(towards_goal(env))
    if terminated or truncated:
        np.testing.assert_array_equal(observe_envs(batch, envs)[i], obs)
        seed = seeds.pop()
        rng = np.random.default_rng(seed)
        batch.reset(np.array([i]), [rng])
        batch.start_states(np.array([i]), [rng])
        obs = env.reset(seed=seed)[0]
    return obs


@pytest.mark.parametrize("config,lag,steps", [
    ("train_station_random.yaml", 9.0, 500),
    ("train_station.yaml", 7.0, 300),
    ("example1.yaml", 1.5, 300),
    (ONE_PERSON, 3.0, 200),
])
def test_observation_agrees_with_station_env(config, lag, steps):
    seeds = [11, 100003, 5, 29]
    envs = [make_env(config) for _ in seeds]
    batch = BatchWorld(envs[0].scenario, len(seeds))
    rngs = [np.random.default_rng(s) for s in seeds]
    batch.reset(np.arange(len(seeds)), rngs)
    starts = batch.start_states(np.arange(len(seeds)), rngs)
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)])
    np.testing.assert_array_equal(starts, [env.state for env in envs])
    new_seeds = list(range(1000, 1100))
    for i, env in enumerate(envs):  # robot i runs i * lag s ahead
        for _ in range(int(round(i * lag / env.dt))):
            obs[i] = advance(envs, i, batch, new_seeds)
    phases, buffer = set(), np.zeros((len(envs), 11 + 6 * envs[0].k_nearest), dtype=np.float32)
    for _ in range(steps):
        np.testing.assert_array_equal(observe_envs(batch, envs, out=buffer), obs)
        phases.update((env.mission.current.index, env.mission.current.active) for env in envs if env.mission.current)
        for i in range(len(envs)):
            obs[i] = advance(envs, i, batch, new_seeds)
    if len(envs[0].mission.tasks) > 1:  # the batch held robots in different tasks, active and holding
        assert len({task for task, _ in phases}) >= 2 and {active for _, active in phases} == {True, False}


def test_observation_hand_values():
    """One robot at (3, 4), heading pi/2, t = 2 s, goal (7, 5), window [1, 20]; one static
    obstacle of radius 0.5 at (6, 4); no crowd, default limit 1.5 m/s."""
    sc = sg.Scenario.from_dict(minimal_dict(obstacles={"static": [{"center": [6.0, 4.0], "radius": 0.5}]},
                                            observation={"k_nearest": 2}))
    world = BatchWorld(sc, 2)
    state = np.array([[3.0, 4.0, np.pi / 2], [3.0, 4.0, 0.0]])
    goal = np.array([[7.0, 5.0], [np.nan, np.nan]])  # robot 1: no current task
    got = observe(world, state, np.array([2.0, 30.0]), goal, np.array([1.0, np.nan]), np.array([20.0, np.nan]),
                  np.array([True, False]), 0.05, 2)
    assert got.dtype == np.float32 and got.shape == (2, 11 + 12)
    slot = [3.0, 0.0, 0.0, 0.0, 0.5, 1.0]
    np.testing.assert_allclose(got[0], [3, 4, 0, 1, 2, 4, 1, 18, 0, 1.5, 1, *slot, 0, 0, 0, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(got[1], [3, 4, 1, 0, 30, 0, 0, 0, 0, 1.5, 0, *slot, 0, 0, 0, 0, 0, 0], atol=1e-7)


def test_observation_refuses_a_wrong_output_buffer():
    world = BatchWorld(sg.Scenario.from_dict(minimal_dict()), 2)
    args = (world, np.zeros((2, 3)), np.zeros(2), np.full((2, 2), np.nan), np.full(2, np.nan), np.full(2, np.nan),
            np.zeros(2, dtype=bool), 0.05, 3)
    with pytest.raises(ValueError, match=r"out must be a C-contiguous float32 array of shape \(2, 29\)"):
        observe(*args, out=np.zeros((2, 29)))
    with pytest.raises(ValueError, match=r"out must be a C-contiguous float32 array of shape \(2, 29\)"):
        observe(*args, out=np.zeros((2, 29), dtype=np.float32, order="F"))
    assert observe(*args, out=np.ones((2, 29), dtype=np.float32))[:, 11:].sum() == 0.0  # stale slots cleared
