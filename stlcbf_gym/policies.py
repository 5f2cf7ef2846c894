"""The policies that act on the station: the registry :data:`POLICIES` (random, zero and
the adversarial ones that stress-test the shield) and a trained PPO model (:class:`PPOPolicy`).

Every policy is a callable ``policy(obs) -> action`` with ``action`` a float32 array of
shape (3,) in the env's action space (a normalised world twist, see
:class:`~stlcbf_gym.envs.StationEnv`). Policies that aim at something read the env's
world model (obstacles, walls, the corridor polygon) through ``env.unwrapped``; they
never touch the shield. Call :meth:`Policy.reset` at each episode start (it reseeds the
policy's own generator and clears per-episode state), after ``env.reset``.

"Full speed" means the action on the boundary of the box ``[-1, 1]^3`` in the wanted
direction, ``d / max(|d_x|, |d_y|)``: up to ``sqrt(2) * twist_scale`` m/s (4.2 m/s by
default), far above every speed limit, before the env scales it to the wheel bound.

========================  ==========================================================
name                      behaviour
========================  ==========================================================
``random``                uniform in ``[-1, 1]^3`` every step
``zero``                  the zero action (under the shield: the paper's nominal
                          controller, the filter applied to ``u_ref = 0``)
``extremes``              a uniformly drawn corner of ``[-1, 1]^3`` every step
``chase_person``          full speed at the nearest *moving* obstacle (a person)
``ram``                   full speed into the nearest wall, then the nearest obstacle,
                          then across the nearest corridor edge, switching every
                          ``period`` s (``ram_wall``, ``ram_obstacle``,
                          ``ram_corridor_edge`` keep to one target)
``flip``                  full speed at the nearest obstacle with full spin, the sign
                          of the whole action flipping every step
========================  ==========================================================
"""
from __future__ import annotations

import numpy as np

__all__ = ["ADVERSARIAL", "POLICIES", "PPOPolicy", "Policy", "make_policy"]


def _full_speed(direction: np.ndarray, omega: float = 0.0) -> np.ndarray:
    """Action of the box boundary along the planar ``direction`` (2,), with spin ``omega`` in [-1, 1]."""
    peak = float(np.max(np.abs(direction)))
    planar = direction / peak if peak > 1e-12 else np.array([1.0, 0.0])
    return np.array([planar[0], planar[1], omega], dtype=np.float32)


class Policy:
    """Base class: ``policy(obs) -> action`` (3,) float32; see the module docstring.

    Args:
        env: the (possibly wrapped) :class:`~stlcbf_gym.envs.StationEnv` it acts on.
        seed: seed of the policy's own generator (reseeded by :meth:`reset`).
    """

    name = "policy"

    def __init__(self, env, seed: int = 0):
        self.env = env
        self.base = env.unwrapped
        self.seed = seed
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: reseed (``seed`` or the constructor's) and clear state."""
        self.rng = np.random.default_rng(self.seed if seed is None else seed)
        self.steps = 0

    def __call__(self, obs) -> np.ndarray:
        action = self.act(obs)
        self.steps += 1
        return action

    def act(self, obs) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- world queries shared by the aiming policies --------------------------
    def _position(self) -> np.ndarray:
        return self.base.state[:2].copy()

    def _nearest_obstacle(self, moving_only: bool = False) -> np.ndarray | None:
        """Centre (2,) of the nearest obstacle (or person) now, or None if there is none."""
        world = self.base.world
        pos, _, _ = world.obstacles(self.base.time)
        if moving_only:
            pos = pos[world.n_static:]
        if not len(pos):
            return None
        return pos[int(np.argmin(np.linalg.norm(pos - self._position(), axis=1)))].copy()

    def _toward_nearest_wall(self) -> np.ndarray:
        m = self.base.scenario.map
        x, y = self._position()
        gaps = [(x - m.x.low, (-1.0, 0.0)), (m.x.high - x, (1.0, 0.0)),
                (y - m.y.low, (0.0, -1.0)), (m.y.high - y, (0.0, 1.0))]
        return np.array(min(gaps)[1])

    def _across_corridor_edge(self) -> np.ndarray | None:
        """Perpendicular to the nearest edge of the nearest region polygon, pointing
        out of it when inside and into it when outside (so the robot keeps crossing)."""
        p = self._position()
        best = None
        for poly in self.base.world.regions:
            v = poly.vertices
            for a, b in zip(v, np.roll(v, -1, axis=0)):
                ab = b - a
                s = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
                foot = a + s * ab
                dist = float(np.linalg.norm(p - foot))
                if best is None or dist < best[0]:
                    normal = np.array([ab[1], -ab[0]]) / np.linalg.norm(ab)
                    inward = normal if poly.contains(foot + 1e-3 * normal) else -normal
                    best = (dist, -inward if poly.contains(p) else inward)
        return None if best is None else best[1]


class RandomPolicy(Policy):
    """Uniform in ``[-1, 1]^3``."""

    name = "random"

    def act(self, obs):
        return self.rng.uniform(-1.0, 1.0, size=3).astype(np.float32)


class ZeroPolicy(Policy):
    """The zero action every step."""

    name = "zero"

    def act(self, obs):
        return np.zeros(3, dtype=np.float32)


class ExtremesPolicy(Policy):
    """A uniformly drawn corner of the action box every step."""

    name = "extremes"

    def act(self, obs):
        return self.rng.choice(np.array([-1.0, 1.0], dtype=np.float32), size=3)


class ChasePersonPolicy(Policy):
    """Full speed at the nearest moving obstacle (or the nearest obstacle when no one moves)."""

    name = "chase_person"

    def act(self, obs):
        target = self._nearest_obstacle(moving_only=True)
        if target is None:
            target = self._nearest_obstacle()
        if target is None:
            return _full_speed(self._toward_nearest_wall())
        return _full_speed(target - self._position())


class RamPolicy(Policy):
    """Full speed into walls, obstacles and across the corridor edge.

    Args:
        target: ``"wall"``, ``"obstacle"``, ``"corridor_edge"``, or ``"cycle"`` (the
            three in turn, ``period`` s each).
        period: s per target when cycling.
    """

    TARGETS = ("wall", "obstacle", "corridor_edge")

    def __init__(self, env, seed: int = 0, target: str = "cycle", period: float = 3.0):
        if target not in self.TARGETS + ("cycle",):
            raise ValueError(f"target must be one of {self.TARGETS + ('cycle',)}, got {target!r}")
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.target, self.period = target, float(period)
        self.name = "ram" if target == "cycle" else f"ram_{target}"
        super().__init__(env, seed)

    def current_target(self) -> str:
        if self.target != "cycle":
            return self.target
        return self.TARGETS[int(self.base.time // self.period) % len(self.TARGETS)]

    def act(self, obs):
        target = self.current_target()
        direction = None
        if target == "obstacle":
            centre = self._nearest_obstacle()
            direction = None if centre is None else centre - self._position()
        elif target == "corridor_edge":
            direction = self._across_corridor_edge()
        if direction is None:  # "wall", or nothing of the kind in this scenario
            direction = self._toward_nearest_wall()
        return _full_speed(direction)


class FlipPolicy(Policy):
    """Full speed at the nearest obstacle with full spin, the whole action negated every other step."""

    name = "flip"

    def act(self, obs):
        centre = self._nearest_obstacle()
        direction = self._toward_nearest_wall() if centre is None else centre - self._position()
        sign = 1.0 if self.steps % 2 == 0 else -1.0
        return sign * _full_speed(direction, omega=1.0)


def _ram(target):
    return lambda env, seed=0: RamPolicy(env, seed, target=target)


#: The adversarial policies, by name: ``factory(env, seed) -> Policy``.
ADVERSARIAL = {
    "chase_person": ChasePersonPolicy,
    "ram": _ram("cycle"),
    "flip": FlipPolicy,
    "extremes": ExtremesPolicy,
}

#: Every policy, by name (random, zero, the adversarial ones and their single-target variants).
POLICIES = {
    "random": RandomPolicy,
    "zero": ZeroPolicy,
    **ADVERSARIAL,
    "ram_wall": _ram("wall"),
    "ram_obstacle": _ram("obstacle"),
    "ram_corridor_edge": _ram("corridor_edge"),
}


def make_policy(name: str, env, seed: int = 0) -> Policy:
    """Build policy ``name`` (a key of :data:`POLICIES`) for ``env``."""
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {sorted(POLICIES)}, got {name!r}")
    return POLICIES[name](env, seed)


class PPOPolicy:
    """Deterministic actions (3,) of a stable-baselines3 PPO model, on observations
    normalised with its VecNormalize statistics.

    Args:
        model_path: the PPO zip. stats_path: its VecNormalize pickle, or None for a model
            trained without one (raw observations). scenario: the scenario it acts on (the
            observation shapes must match; ValueError otherwise).

    A model zip (and the pickle) can run code when loaded: load only files you trust.
    """

    def __init__(self, model_path, stats_path, scenario):
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        from .envs import StationEnv

        self.model = PPO.load(model_path, device="cpu")
        space = StationEnv(scenario).observation_space
        if self.model.observation_space.shape != space.shape:
            raise ValueError(f"the model expects observations of shape {self.model.observation_space.shape}, "
                             f"scenario {scenario.name!r} gives {space.shape}")
        self.norm = None
        if stats_path is not None:
            self.norm = VecNormalize.load(str(stats_path), DummyVecEnv([lambda: StationEnv(scenario)]))
            self.norm.training, self.norm.norm_reward = False, False

    def __call__(self, obs):
        action, _ = self.model.predict(obs if self.norm is None else self.norm.normalize_obs(obs), deterministic=True)
        return action
