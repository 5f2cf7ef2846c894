"""The Gymnasium vector env: N robots of one scenario, stepped at once by the batched core.

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", shield=...)``
builds a :class:`StationVectorEnv` for every registered id. Sub-env ``i`` is the
:class:`~stlcbf_gym.envs.StationEnv` of the same scenario seeded ``seed + i``, step for
step: the same layouts, starts, rewards, costs and terminations (tests check it), with
the shield ``"adaptive"`` or ``"fixed"`` (the exact solver; :class:`~stlcbf_gym.core.shield.BatchShield`)
or ``None`` (the bare robot).

Autoreset: ``SAME_STEP`` (``metadata["autoreset_mode"]``). A sub-env that terminates or
truncates is reset within the same ``step``; the returned observation is the new
episode's first, and ``info["final_obs"]`` / ``info["final_info"]`` (masked by
``info["_final_obs"]`` / ``info["_final_info"]``) hold the last one's, as Gymnasium's
``SyncVectorEnv`` does in that mode. Its generator is not reseeded: its next episode
draws on, like ``StationEnv.reset(seed=None)``. Unlike ``SyncVectorEnv``, whose ended
sub-envs' top-level entries are those of their reset (``{"time": 0.0}``, the rest masked
off), every top-level entry here is the step's, for every sub-env (the recorders read
them so); ``final_info`` holds the same step's entries (of all N; valid where
``_final_info``). ``reset(options={"reset_mask": mask})`` resets the sub-envs where the
(N,) bool ``mask`` is True and leaves the others' episodes running (``SyncVectorEnv``'s
option; the info returned is ``{}``, as for a full reset, where ``SyncVectorEnv`` gives
the masked sub-envs' reset infos); other options are refused.

Info: a dict of arrays with a leading N (Gymnasium's convention): the single env's keys
(``time``, ``cost``, ``collision``, ``speed_violation``, ``speed``, ``v_max_here``,
``clearance``, ``mission_satisfied``, ``robustness``, ``mission_failed``), ``state``
(N, 3), each pose at the end of the step (before an autoreset), and with the
shield ``info["safety_filter"]``, the batched filter report (``ladder``,
``solver_status``, ``b``, ``v_max``, ``P_c``, ``stl_slack``, ``intervention_norm``,
``intervened``, ``u_ref``, ``u_safe``, ``stalled``, ``escaping``). With a guided user, ``info["user"]``: the single
env's keys as arrays (positions (N, 2)), and the observation's last 4 entries as the
single env's. ``info["tasks"]`` (an object array, masked by
``info["_tasks"]``) holds the per-task table of the sub-envs whose episode ended.
``render()`` draws sub-env ``render_index`` with its trail.
"""
from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ..core.generators import RobotGenerators
from ..core.mission import BatchMission
from ..core.observation import observe
from ..core.robot import action_to_wheels_batch, step_batch, twist_batch
from ..core.shield import BatchShield
from ..core.user import user_report
from ..core.world import BatchWorld
from ..interrupts import interruptible
from ..reward import RewardTerms, goal_distance
from ..scenario import Scenario
from ..shield.filter import MODES
from .station import COLLISION_PENALTY, FAILURE_PENALTY, SPEED_TOL, TASK_REWARD, StationEnv

SHIELDS = (*MODES, None)


def _is_seed(value) -> bool:
    """An integer seed >= 0 (Python's or numpy's, not a bool)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0


def robot_bytes(polygon_sides: int, n_obstacles: int, user: bool) -> int:
    """Bytes one robot adds to a shielded vector env: the slope of the traced peak
    (``benchmarks/bench_vector.py``'s ``memory()``), fitted over the randomised station
    with 6 to 24 obstacles, 32 to 128 speed-polygon sides and the guided user (3,970 B on
    the station itself; within 1 % of each fitted case)."""
    return 1580 + 40 * polygon_sides + 185 * n_obstacles + (445 if user else 0)


def _memory_limit() -> int | None:
    """This process's memory, bytes: the machine's, or its cgroup's limit where lower
    (None where neither can be read)."""
    try:
        limits = [os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")]
    except (AttributeError, ValueError, OSError):  # not a POSIX system
        limits = []
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            limits.append(int(Path(path).read_text().strip()))
        except (OSError, ValueError):  # absent, or "max" (no limit)
            pass
    return min(limits, default=None)


def _check_memory(num_envs: int, per_robot: int) -> None:
    """MemoryError, before anything is allocated, where ``num_envs`` robots of
    ``per_robot`` bytes (:func:`robot_bytes`) would not fit in this process's memory (the
    OOM killer would end it without a word)."""
    have = _memory_limit()
    need = num_envs * per_robot
    if have is not None and need > have:
        raise MemoryError(f"num_envs = {num_envs} needs about {need / 1e9:.3g} GB (about {per_robot / 1e3:.2g} kB a "
                          f"robot for this scenario), more than the {have / 1e9:.3g} GB of memory here; use fewer "
                          f"than {have // per_robot}")


class StationVectorEnv(gym.vector.VectorEnv):
    """N copies of a scenario, stepped as arrays.

    Args:
        num_envs: N >= 1.
        config: a scenario file, a :class:`~stlcbf_gym.scenario.Scenario` or a dict (as StationEnv).
        shield: ``"adaptive"``, ``"fixed"`` or ``None``.
        reward: a :class:`~stlcbf_gym.rl.RewardSpec` to add the RL reward's terms (as
            :class:`~stlcbf_gym.rl.RLRewardWrapper` does; ``info["reward_terms"]``), or None.
        episode_seeds: ``episode_seeds(i, k)`` gives the seed of sub-env i's k-th episode
            (k = 0, 1, ...), replacing any seed passed to :meth:`reset` (as
            :class:`~stlcbf_gym.rl.TrainingSeeds` does; :func:`~stlcbf_gym.rl.training_seed`);
            None: sub-envs draw on from their generators.
        device: where the shield's QPs are solved: None (numpy) or a torch device
            (``"cpu"``, ``"cuda"``; :class:`~stlcbf_gym.core.shield.BatchShield`).
        render_mode: ``None`` or ``"rgb_array"``. render_index: the sub-env ``render()`` draws.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, config: str | Path | Scenario | dict, shield: str | None = "adaptive",
                 reward=None, episode_seeds=None, device: str | None = None, render_mode: str | None = None,
                 render_index: int = 0):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if shield not in SHIELDS:
            raise ValueError(f"shield must be one of {SHIELDS}, got {shield!r}")
        if isinstance(render_index, bool) or not isinstance(render_index, (int, np.integer)) \
                or not 0 <= render_index < num_envs:
            raise ValueError(f"render_index must be an integer in [0, num_envs = {num_envs}), got {render_index!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']} (the vector env "
                             f"draws one sub-env as an image), got {render_mode!r}")
        if episode_seeds is not None and not callable(episode_seeds):
            raise ValueError(f"episode_seeds must be None or a callable (i, k) -> seed, got {episode_seeds!r:.80}")
        self.template = StationEnv(config, render_mode=render_mode)
        sc = self.scenario = self.template.scenario
        _check_memory(int(num_envs), robot_bytes(sc.filter.polygon_sides, self.template.world.n_obstacles,
                                                 sc.user is not None))
        self.metadata = {**self.metadata, "render_fps": self.template.metadata["render_fps"]}
        self.num_envs, self.shield, self.render_mode, self.render_index = int(num_envs), shield, render_mode, render_index
        n = self.num_envs
        self.single_action_space = self.template.action_space
        self.single_observation_space = self.template.observation_space
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.robot, self.dt, self.n_steps = self.template.robot, sc.dt, self.template.n_steps
        self.twist_scale = self.template.twist_scale
        self.world = BatchWorld(sc, n)
        self.mission = BatchMission(sc.stl, self.template.places, sc.filter.eta, n)
        self.filter = BatchShield(sc, self.world, self.mission, mode=shield, device=device) if shield else None
        self.reward_terms = None if reward is None else RewardTerms(
            reward, n, sc.dt, self.robot.wheel_radius, self.robot.body_radius, sc.filter.obstacle_margin, sc.user)
        tasks = self.mission.tasks
        #: per task: the first reach goal (T, 2) m (NaN without one) and the window (T,) s
        self._task_goal = np.array([t.literals.q[t.literals.reach][0] if t.literals.reach.any() else (np.nan, np.nan)
                                    for t in tasks]).reshape(-1, 2)
        self._task_a = np.array([t.a for t in tasks])
        self._task_b = np.array([t.b for t in tasks])
        self._entry_main = np.array([entry.main for entry in self.mission.entries])
        self.state = np.zeros((n, 3))
        self.step_index = np.zeros(n, dtype=np.int64)
        self._generators = RobotGenerators(n)  # sub-env i's StationEnv.np_random, kept as its state
        self.episode_seeds = episode_seeds
        self._episodes = np.zeros(n, dtype=np.int64)  # episodes started, per sub-env
        self._activated = np.zeros((n, self.mission.T), dtype=bool)
        self._limit_here = np.zeros(n)
        self._distance = np.zeros(n)
        self._n_satisfied = np.zeros(n, dtype=np.int64)
        self._started = False
        self._trail: list[np.ndarray] = []  # sub-env render_index's positions this episode (when rendering)

    @property
    def time(self) -> np.ndarray:
        """(N,) times, s."""
        return self.step_index * self.dt

    # ------------------------------------------------------------------ gym API
    @interruptible
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every sub-env (or those of ``options["reset_mask"]``, (N,) bool); ``seed``
        int gives sub-env i ``seed + i``, a list one each (only the masked ones' are used).

        An int also seeds the vector env's own ``np_random`` with it (Gymnasium's
        ``VectorEnv.reset``); a list or None leaves it as it is (as ``SyncVectorEnv``, whose
        seeds go to the sub-envs only)."""
        n = self.num_envs
        mask = self._reset_mask(options)
        if isinstance(seed, np.ndarray) and seed.ndim == 0:  # a numpy scalar as an array
            seed = seed.item()
        if seed is None:
            seeds = [None] * n
        elif _is_seed(seed):
            seeds = [int(seed) + i for i in range(n)]
            super().reset(seed=int(seed))
        else:
            seeds = list(seed) if isinstance(seed, (list, tuple, np.ndarray)) else None
            if seeds is None or len(seeds) != n or not all(s is None or _is_seed(s) for s in seeds):
                raise ValueError(f"seed must be an integer >= 0, None or a list of {n} such seeds (or None each), "
                                 f"got {seed!r:.80}")
            seeds = [None if s is None else int(s) for s in seeds]
        index = np.flatnonzero(mask)
        fresh = [int(i) for i in index if seeds[i] is not None or not self._started]
        self._generators.seed(fresh, [seeds[i] for i in fresh])
        self._started = True
        self._reset(index)
        obs = self._observe()
        if self.reward_terms is not None:
            self.reward_terms.reset(index, self.state[index, :2], goal_distance(obs[index]))
        return obs, {}

    def _reset_mask(self, options) -> np.ndarray:
        """The (N,) bool sub-envs :meth:`reset` resets: all, or ``options["reset_mask"]``."""
        n = self.num_envs
        if options is None:
            options = {}
        if not isinstance(options, dict) or set(options) - {"reset_mask"}:
            raise ValueError(f"options must be None or a dict with at most the key 'reset_mask' (an ({n},) bool "
                             f"array of the sub-envs to reset), got {options!r:.80}")
        if "reset_mask" not in options:
            return np.ones(n, dtype=bool)
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,) or not mask.any():
            raise ValueError(f"options['reset_mask'] must be a numpy bool array of shape ({n},) with at least one "
                             f"True, got {mask!r:.80}")
        if not self._started and not mask.all():
            raise ValueError("options['reset_mask'] resets some sub-envs only: the first reset() must reset all")
        return mask.copy()

    @interruptible
    def step(self, actions):
        n = self.num_envs
        try:
            actions = np.asarray(actions, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be a numeric array of shape ({n}, 3) (normalised world twists), "
                             f"got {type(actions).__name__} {actions!r:.80}") from None
        if actions.shape != (n, 3):
            raise ValueError(f"actions must be an array of shape ({n}, 3) (normalised world twists), "
                             f"got shape {actions.shape}")
        if not np.all(np.isfinite(actions)):
            i = int(np.flatnonzero(~np.isfinite(actions).all(axis=1))[0])
            raise ValueError(f"actions must be finite (normalised world twists, clipped to [-1, 1]), got "
                             f"{actions[i].tolist()} for sub-env {i}")
        if not self._started:
            raise RuntimeError("StationVectorEnv.step() was called before reset(); call reset(seed=...) first")
        u = action_to_wheels_batch(self.robot, self.twist_scale, self.state[:, 2], actions)
        report = None
        if self.filter is not None:
            u, report = self.filter(self.state, self.time, u, self._activated)
        mission = self.mission
        current = mission.current.copy()
        rows = np.arange(n)
        was_active = (current >= 0) & mission.active[rows, np.maximum(current, 0)]
        self.state = step_batch(self.robot, self.state, u, self.dt)
        self.step_index += 1
        t, p = self.time, self.state[:, :2]
        if self.render_mode is not None:
            self._trail.append(p[self.render_index].copy())
        user = None
        if self.world.user is not None:
            self.world.user.step(p, t)
            user = self._user_info()

        v = twist_batch(self.robot, np.zeros(n), u)
        speed = np.hypot(v[:, 0], v[:, 1])
        limit_end = self.world.speed_limit(p, t)
        limit = np.minimum(self._limit_here, limit_end)
        self._limit_here = limit_end
        speed_violation = speed > limit + SPEED_TOL
        clearance = self.world.clearance(p, t)
        collision = (clearance < 0.0) | ~self.world.inside_walls(p)
        if user is not None:
            collision |= user["collision"]
        self._activated = mission.update(t, p)
        n_satisfied = self._count_satisfied()
        satisfied = n_satisfied - self._n_satisfied
        self._n_satisfied = n_satisfied
        distance = self._goal_distance(p)
        after = mission.current
        now_active = mission.active[rows, np.maximum(after, 0)]
        same = (current >= 0) & (current == after) & now_active
        progress = np.where(same, self._distance - distance, 0.0)
        self._distance = distance
        failed = mission.failed
        cost = (collision | speed_violation).astype(float)
        reward = progress + TASK_REWARD * satisfied - FAILURE_PENALTY * failed - COLLISION_PENALTY * collision - cost
        terminated = mission.decided | collision
        truncated = ~terminated & (self.step_index >= self.n_steps)
        info = {"time": t.copy(), "cost": cost, "collision": collision, "speed_violation": speed_violation,
                "speed": speed, "v_max_here": limit, "clearance": clearance,
                "mission_satisfied": mission.satisfied.copy(), "robustness": mission.robustness.copy(),
                "mission_failed": failed.copy(), "state": self.state.copy()}
        if report is not None:
            info["safety_filter"] = report
        if user is not None:
            info["user"] = user
        obs = self._observe()
        if self.reward_terms is not None:
            pos, _, radii = self.world.obstacles(t)
            people = slice(self.world.n_static, None)
            holding = (current >= 0) & ~was_active & (current == after) & ~now_active
            norm = None if report is None else report["intervention_norm"]
            terms = self.reward_terms(reward, cost, p, goal_distance(obs), was_active, holding, norm,
                                      pos[:, people], radii[:, people], user)
            info["reward_terms"] = terms
            reward = sum(terms.values())
        done = terminated | truncated
        if done.any():
            ended = np.flatnonzero(done)
            tasks = np.empty(n, dtype=object)
            for i in ended:
                tasks[i] = mission.table(int(i))
            info["tasks"], info["_tasks"] = tasks, done.copy()
            final_obs = obs.copy()
            final_info = {key: value for key, value in info.items()}
            self._reset(ended)
            obs = self._observe()
            if self.reward_terms is not None:
                self.reward_terms.reset(ended, self.state[ended, :2], goal_distance(obs[ended]))
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return obs, reward, terminated, truncated, info

    # --------------------------------------------------------------- internals
    def _reset(self, index: np.ndarray) -> None:
        """Start new episodes for sub-envs ``index`` (k,), drawing from their generators
        in the single env's order: the layout, then the start perturbation."""
        if self.episode_seeds is not None:
            self._generators.seed(index, [int(self.episode_seeds(int(i), int(self._episodes[i]))) for i in index])
        self._episodes[index] += 1
        for chunk, rngs in self._generators.drawing(index):
            self.world.reset(chunk, rngs)
            self.state[chunk] = self.world.start_states(chunk, rngs)
            if self.world.user is not None:
                self.world.user.reset(chunk, self.state[chunk], rngs)
        self.step_index[index] = 0
        if self.render_mode is not None and self.render_index in index:
            self._trail = [self.state[self.render_index, :2].copy()]
        zero = np.zeros(self.num_envs)
        self.mission.reset(index)
        reset_mask = np.zeros(self.num_envs, dtype=bool)
        reset_mask[index] = True
        activated = self.mission.update(zero, self.state[:, :2], reset_mask)
        self._activated[index] = activated[index]
        if self.filter is not None:
            self.filter.reset(index)
        self._n_satisfied[index] = self._count_satisfied()[index]
        self._limit_here[index] = self.world.speed_limit(self.state[:, :2], zero)[index]
        self._distance[index] = self._goal_distance(self.state[:, :2])[index]

    def _count_satisfied(self) -> np.ndarray:
        """(N,) temporal tasks met so far (as StationEnv counts them)."""
        return np.sum(~np.isnan(self.mission.satisfied_at[:, self._entry_main]), axis=1)

    def _goal_distance(self, p: np.ndarray) -> np.ndarray:
        """(N,) distance (m) to each robot's current task's farthest reach goal (0 if none)."""
        current = self.mission.current
        remaining = self.mission.remaining_distance(p)
        return np.where(current >= 0, remaining[np.arange(self.num_envs), np.maximum(current, 0)], 0.0)

    def _observe(self) -> np.ndarray:
        """(N, obs_dim) float32: StationEnv's observation of every robot."""
        current = self.mission.current
        has = current >= 0
        task = np.maximum(current, 0)
        rows = np.arange(self.num_envs)
        goal = np.where(has[:, None], self._task_goal[task], np.nan)
        a = np.where(has, self._task_a[task], np.nan)
        b = np.where(has, self._task_b[task], np.nan)
        active = has & self.mission.active[rows, task]
        obs = observe(self.world, self.state, self.time, goal, a, b, active, self.dt, self.template.k_nearest)
        user = self.world.user
        if user is None:
            return obs
        return np.concatenate([obs, (user.position - self.state[:, :2]).astype(np.float32),
                               user.velocity.astype(np.float32)], axis=1)

    def _user_info(self) -> dict[str, np.ndarray]:
        """``info["user"]``: StationEnv's keys as arrays with a leading N."""
        user = self.world.user
        info = user_report(self.scenario.user, self.state[:, :2], self.state[:, 2], user.position, user.velocity,
                           self.robot.body_radius)
        info["hesitating"] = user.hesitating(self.time)
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from ..plotting import StationRenderer

        if getattr(self, "_renderer", None) is None:
            self._renderer = StationRenderer(self.scenario, human=False)
        i = self.render_index
        current = int(self.mission.current[i])
        status = SimpleNamespace(current=self.mission.tasks[current] if current >= 0 else None)
        return self._renderer.draw(self.world.world(i), float(self.time[i]), self.state[i], np.array(self._trail),
                                   status)

    def close(self, **kwargs):
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None
