"""The RL reward's terms for N robots at once (the formula is in :mod:`stlcbf_gym.rl.wrappers`).

One implementation for both paths: :class:`~stlcbf_gym.rl.RLRewardWrapper` runs it with
N = 1 over a single env, :class:`~stlcbf_gym.envs.vector.StationVectorEnv` over its batch.
"""
from __future__ import annotations

import numpy as np

from .core.observation import GOAL_OFFSET
from .metrics import disc_gaps, jerk

#: The terms, in the order they are reported (``info["reward_terms"]``); with a guided
#: user, :data:`USER_TERM` follows them.
TERMS = ("env", "holding", "time", "intervention", "jerk", "comfort", "cost")
USER_TERM = "user"


class RewardTerms:
    """Per-robot state of the reward (the last four positions, for the jerk; the goal distance).

    Args:
        weights: a :class:`~stlcbf_gym.rl.RewardSpec`. n: robots. dt: step, s.
        wheel_radius: R, m (intervention as rim speed). body_radius: L, m.
        margin: the filter's obstacle margin, m (people's gaps are measured beyond it).
        user: the scenario's ``user`` section (a :class:`~stlcbf_gym.scenario.UserSpec`),
            or None: without it there is no user term.
    """

    def __init__(self, weights, n: int, dt: float, wheel_radius: float, body_radius: float, margin: float,
                 user=None):
        self.weights, self.dt, self.user = weights, dt, user
        self.wheel_radius, self.body_radius, self.margin = wheel_radius, body_radius, margin
        self._positions = np.zeros((n, 4, 2))  # oldest first
        self._count = np.zeros(n, dtype=np.int64)  # positions recorded this episode (at most 4)
        self._goal_distance = np.zeros(n)

    def reset(self, index: np.ndarray, position: np.ndarray, goal_distance: np.ndarray) -> None:
        """New episodes for robots ``index`` (k,): positions (k, 2) m, goal distances (k,) m."""
        self._positions[index, -1] = position
        self._count[index] = 1
        self._goal_distance[index] = goal_distance

    def __call__(self, env_reward: np.ndarray, cost: np.ndarray, position: np.ndarray, goal_distance: np.ndarray,
                 active: np.ndarray, holding: np.ndarray, intervention_norm: np.ndarray | None,
                 people: np.ndarray, people_radii: np.ndarray,
                 user: dict | None = None) -> dict[str, np.ndarray]:
        """The terms of one step, each (N,).

        Args:
            env_reward, cost: the env's reward and ``info["cost"]`` (N,).
            position: (N, 2) m after the step. goal_distance: (N,) m to the goal the
                observation points at. active: (N,) a task was active at the step's start.
            holding: (N,) the robot was holding between tasks and still is (holding
                progress counts). intervention_norm: (N,) rad/s, or None without a shield.
            people: (N, P, 2) m, people_radii: (N, P) m, at the step's end.
            user: with a guided user, its ``distance`` (N,) m and ``bearing`` (N,) rad at
                the step's end (``info["user"]``).
        """
        w, dt = self.weights, self.dt
        progress = np.where(holding, self._goal_distance - goal_distance, 0.0)
        self._goal_distance = goal_distance.copy()
        window = self._positions
        window[:, :3] = window[:, 1:].copy()
        window[:, 3] = position
        self._count = np.minimum(self._count + 1, 4)
        j = np.where(self._count == 4, jerk(window, dt)[:, 0], 0.0)
        rim = np.zeros_like(cost) if intervention_norm is None else intervention_norm * self.wheel_radius
        gaps = disc_gaps(position, people, people_radii, self.body_radius) - self.margin
        discomfort = np.sum(np.maximum(0.0, 1.0 - gaps / w.comfort_distance), axis=-1)
        terms = {
            "env": env_reward,
            "holding": w.holding * progress,
            "time": -w.time * dt * active,
            "intervention": -w.intervention * dt * rim,
            "jerk": -w.jerk * dt * j,
            "comfort": -w.comfort * dt * discomfort,
            "cost": -w.cost * cost,
        }
        if self.user is not None:
            terms[USER_TERM] = -w.user * dt * user_discomfort(self.user, user["distance"], user["bearing"])
        return terms


def user_discomfort(spec, distance: np.ndarray, bearing: np.ndarray) -> np.ndarray:
    """The guided user's discomfort (N,), unitless: ``max(0, |bearing| / alpha - 1/2)``
    (0 while the user is within half the camera's half-angle alpha, 1/2 at its edge) plus
    ``|distance - comfort_distance| / (d_max - d_min)`` (0 at the comfort distance, about
    1/2 at the band's edges). distance (N,) m, bearing (N,) rad; ``spec``: a UserSpec."""
    alpha = np.radians(spec.fov_half_angle_deg)
    view = np.maximum(0.0, np.abs(bearing) / alpha - 0.5)
    return view + np.abs(distance - spec.comfort_distance) / (spec.d_max - spec.d_min)


def goal_distance(obs: np.ndarray) -> np.ndarray:
    """(N,) distance (m) to the goal the observations (N, obs_dim) point at (their ``GOAL_OFFSET``)."""
    offset = obs[:, GOAL_OFFSET].astype(float)
    return np.hypot(offset[:, 0], offset[:, 1])
