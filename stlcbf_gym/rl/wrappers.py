"""Wrappers for training: the RL reward, the training seeds, and a compact info.

The RL reward (:class:`RLRewardWrapper`), per step of ``dt`` seconds::

    r = r_env                                   progress (m) + 10 per task met in its window
                                                - 10 if the mission fails - 10 on a collision
                                                - info["cost"]               (StationEnv)
        + holding      * progress toward the next task's goal while waiting for its window (m)
        - time         * dt * [a task is active]             (finish each task sooner)
        - intervention * dt * intervention_norm * R          (R: wheel radius, so m/s of rim speed)
        - jerk         * dt * |j|                            (m/s^3, from the applied motion)
        - comfort      * dt * sum_people max(0, 1 - s / comfort_distance)
        - cost         * info["cost"]                        (collisions, speed violations)
        - user         * dt * discomfort                     (a guided user only)

* ``holding``: the env rewards progress only while a task is active; between tasks the
  robot may already head for the next goal (the next formula's window has not opened,
  the previous one is met), which finishes the next phase sooner. With ``holding = 1``
  the total progress reward is the same whenever the robot covers the distance.
* ``intervention_norm`` is ``|u_safe - u_ref|`` from ``info["safety_filter"]``: the policy
  pays for every rad/s the shield has to change, so it learns to propose safe actions.
  Without the shield the term is 0.
* ``j`` is :func:`stlcbf_gym.metrics.jerk` of the robot's last four positions (the
  evaluation's ``mean_jerk`` averages the same quantity); 0 for the first 2 steps.
* ``s`` is the gap (m, :func:`stlcbf_gym.metrics.disc_gaps`) between the robot's disc and
  a person's disc beyond the hard margin (``obstacle_margin``): inside ``comfort_distance`` of that margin the robot pays,
  linearly more the closer it gets. People are the moving obstacles.
* ``discomfort`` (:func:`stlcbf_gym.reward.user_discomfort`): the guided user's view
  angle beyond half the camera's half-angle, over the half-angle, plus their distance
  from the comfort distance, over the band's width; the term ``user`` exists only with a
  user (the filter keeps view and band hard; this asks the policy for comfort inside them).
* ``cost`` adds to the env's own ``- info["cost"]`` and ``- 10`` per collision: it matters
  when the shield is off (with it on, the costs are 0).

Penalties are per second (``* dt``), so the weights mean the same at any ``dt``. Every
term is reported in ``info["reward_terms"]`` (the terms as added to the reward).

:class:`TrainingSeeds` gives every training episode a seed from a documented range that
is disjoint from the evaluation's held-out seeds (:data:`~stlcbf_gym.rl.config.HELD_OUT_SEEDS`);
:class:`CompactInfo` keeps only what training logs.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from ..envs import StationEnv
from ..reward import RewardTerms, goal_distance
from .config import RewardSpec


class RLRewardWrapper(gym.Wrapper):
    """Adds the RL reward terms of the module docstring to the env's reward.

    Put it over a :class:`ShieldWrapper` (for the intervention term) or directly over a
    :class:`StationEnv` (no shield: that term is 0).

    Args:
        env: the (maybe shielded) station env.
        weights: a :class:`RewardSpec` (defaults if None).
    """

    def __init__(self, env: gym.Env, weights: RewardSpec | None = None):
        super().__init__(env)
        self.weights = weights or RewardSpec()
        base = env.unwrapped
        if not isinstance(base, StationEnv):
            raise TypeError(f"RLRewardWrapper needs a StationEnv underneath, got {type(base).__name__}")
        self.terms = RewardTerms(self.weights, 1, base.dt, base.robot.wheel_radius, base.robot.body_radius,
                                 base.scenario.filter.obstacle_margin, base.scenario.user)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.terms.reset(np.zeros(1, dtype=int), self.env.unwrapped.state[None, :2], goal_distance(obs[None]))
        return obs, info

    def step(self, action):
        base: StationEnv = self.env.unwrapped
        task = base.mission.current
        active = task is not None and task.active
        obs, reward, terminated, truncated, info = self.env.step(action)
        holding = task is not None and not active and base.mission.current is task and not task.active
        sf = info.get("safety_filter")
        pos, _, radii = base.world.obstacles(base.time)
        people = slice(base.world.n_static, None)
        terms = self.terms(np.array([reward]), np.array([info["cost"]]), base.state[None, :2], goal_distance(obs[None]),
                           np.array([active]), np.array([holding]),
                           None if sf is None else np.array([sf["intervention_norm"]]), pos[None, people],
                           radii[None, people],
                           None if "user" not in info else {key: np.array([info["user"][key]])
                                                             for key in ("distance", "bearing")})
        info["reward_terms"] = {k: float(v[0]) for k, v in terms.items()}
        return obs, float(sum(info["reward_terms"].values())), terminated, truncated, info


def training_seed(low: int, high: int, n_envs: int, offset: int, rank: int, episode: int) -> int:
    """The reset seed of env ``rank``'s ``episode``-th episode (:class:`TrainingSeeds`):
    ``low + (offset + rank + n_envs * episode) mod (high - low)``. With the first four
    arguments bound (``functools.partial``) it is the vector env's ``episode_seeds``."""
    return low + (offset + rank + n_envs * episode) % (high - low)


class TrainingSeeds(gym.Wrapper):
    """Every reset uses the next seed of a deterministic sequence in ``[low, high)``.

    Env ``rank`` of ``n_envs`` uses ``low + (offset + rank + n_envs * k) mod (high - low)``
    for its k-th episode, so parallel envs never share a seed until the range wraps. A
    seed passed to ``reset`` is replaced (SB3 passes the run's seed, which could be any
    number); the evaluation seeds stay out of training whatever ``--seed`` is.
    """

    def __init__(self, env: gym.Env, low: int, high: int, rank: int = 0, n_envs: int = 1, offset: int = 0):
        super().__init__(env)
        if not 0 <= low < high:
            raise ValueError(f"seed range must satisfy 0 <= low < high, got [{low}, {high})")
        if not 0 <= rank < n_envs:
            raise ValueError(f"rank must lie in [0, n_envs = {n_envs}), got {rank}")
        self.low, self.high, self.rank, self.n_envs, self.offset = low, high, rank, n_envs, offset
        self.episode = 0
        self.last_seed: int | None = None

    def reset(self, *, seed=None, options=None):
        self.last_seed = training_seed(self.low, self.high, self.n_envs, self.offset, self.rank, self.episode)
        self.episode += 1
        obs, info = self.env.reset(seed=self.last_seed, options=options)
        info["seed"] = self.last_seed
        return obs, info


INFO_KEYS = ("time", "cost", "collision", "speed_violation", "mission_satisfied", "mission_failed", "tasks",
             "reward_terms", "seed")
FILTER_KEYS = ("intervened", "intervention_norm", "ladder")


class CompactInfo(gym.Wrapper):
    """Keeps only the info entries that training logs (:data:`INFO_KEYS`, and :data:`FILTER_KEYS`
    of ``info["safety_filter"]``): vec envs copy or pickle every info, every step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        small = {k: info[k] for k in INFO_KEYS if k in info}
        if "safety_filter" in info:
            small["safety_filter"] = {k: info["safety_filter"][k] for k in FILTER_KEYS}
        return obs, reward, terminated, truncated, small
