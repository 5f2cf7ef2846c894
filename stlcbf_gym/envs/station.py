"""The Gymnasium environment: an omnidirectional robot guiding a person through a scenario.

Action (``Box(-1, 1, (3,), float32)``): a normalised twist in the **world frame**,
``(v_x, v_y, omega) = action * robot.twist_scale`` (m/s, m/s, rad/s; default scale
3, 3, 1). Actions outside ``[-1, 1]`` are clipped; NaN, inf or a wrong shape raise
``ValueError``. The twist is turned into wheel speeds ``u = g(theta)^-1 v``; if a wheel
would exceed ``u_max`` the whole ``u`` is scaled down (direction kept). Without the
shield nothing else limits the robot: it may speed or collide, and ``info["cost"]``
says so.

Observation (``Box(low, high, (11 + 6 K [+ 4],), float32)``, K = ``observation.k_nearest``),
world frame, SI units, with finite bounds from the map size, the horizon and the limits:

====  ===============================================================================
idx   entry
====  ===============================================================================
0-1   robot position ``p_x, p_y`` (m)
2-3   ``cos theta, sin theta``
4     time ``t`` (s)
5-6   current goal minus position (m): the active sequenced task's place, or the next
      one's while the robot holds between tasks; zeros once all are done
7     time left to the current task's window end, ``b - t`` (s)
8     time until the current task's window opens, ``max(a - t, 0)`` (s)
9     local speed limit ``v_max`` at the robot (m/s, with the step's look-ahead)
10    1 if the current task is active, 0 while holding (or when done)
11+   for each of the K nearest obstacles (by centre distance):
      ``dx, dy`` (obstacle minus robot, m), ``vx, vy`` (m/s), radius (m), present (1/0);
      absent slots are zeros
last  with a guided user (the scenario's ``user:`` section) only, 4 more: the user's
4     ``dx, dy`` (user minus robot, m) and ``vx, vy`` (the user's velocity, m/s)
====  ===============================================================================

The guided user (METHOD.md §11, :mod:`stlcbf_gym.core.user`) follows the robot and
counts as an obstacle: a robot within ``user.personal_space`` of the user's centre is a
collision. ``info["user"]`` (at reset and every step): ``position``, ``velocity`` (2,)
(world, m, m/s), ``distance`` (m), ``in_view``, ``bearing`` (rad from the heading),
``in_band``, ``collision``, ``hesitating``. Scenarios without a user have neither the 4
entries nor the key. A user who hesitates makes the robot wait (the filter keeps the
band); the STL row is relaxed first, so a long hesitation costs a missed deadline
(``mission_failed``), never a lost view or band while the user rows are feasible.

Reward (the env's own, kept simple; :mod:`stlcbf_gym.rl.wrappers` adds the RL terms):
``progress`` (m the robot came closer to the active goal this step) ``+ 10`` per temporal
task of the formula met (an ``U`` once, when its right side is met; a ``G`` at its window's
end) ``- 10`` if the mission fails (a window missed or a ``G`` task violated)
``- 10`` on a collision ``- info["cost"]``.

``info["cost"]`` is 1 on a step with a collision or a speed violation (speed above the
limit of the place the robot is in, at either end of the step), else 0, as in
safety-gymnasium. ``terminated`` when the formula is decided (all tasks satisfied, or
one failed) or on a collision; ``truncated`` at the horizon. After either, ``step()``
raises ``RuntimeError`` until ``reset()``.

``info["robustness"]`` (m) is the STL monitor's ``rho(formula, 0)`` on the trajectory so
far (windows clipped to it, as :func:`stlcbf_gym.stl.monitor.robustness` does), and
``info["mission_satisfied"]`` is ``robustness > 0``: at the episode's end it is the
evaluation's verdict. ``info["mission_failed"]``: the task plan broke (a window missed,
a ``G`` side violated). At the end, ``info["tasks"]`` reports every temporal task once,
in written order (:meth:`~stlcbf_gym.mission.Mission.table`).
"""
from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..checks import finite_vector
from ..core.observation import (GOAL_OFFSET, HEAD, HEADING, POSITION, SLOT, SLOT_OFFSET, SLOT_PRESENT, SLOT_RADIUS,
                                SLOT_VELOCITY, SPEED_LIMIT, TASK_ACTIVE, TIME, TIME_TO_END, TIME_TO_START, USER_OFFSET,
                                USER_VELOCITY)
from ..core.geometry import inside_walls
from ..core.robot import action_to_wheels_batch, step_batch
from ..core.user import user_report
from ..interrupts import interruptible
from ..metrics import disc_gaps
from ..mission import Mission
from ..robot import OmniRobot
from ..scenario import Scenario, load_scenario
from ..world import World

SPEED_TOL = 1e-9  # m/s: speeds this close to the limit count as within it (round-off)
TASK_REWARD = 10.0
FAILURE_PENALTY = 10.0
COLLISION_PENALTY = 10.0


class StationEnv(gym.Env):
    """Navigation under an STL mission in a scenario (the train station by default).

    Args:
        config: a scenario file path, a :class:`~stlcbf_gym.scenario.Scenario`, or a dict
            with a scenario file's fields (validated as the file would be).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``. An instance's
            ``metadata["render_fps"]`` is ``1 / dt``: one frame per step plays in simulated
            time (Gymnasium's ``RecordVideo``); :func:`stlcbf_gym.video.record_video` keeps
            every ``stride``-th frame and plays them at ``1 / (stride dt)`` frames/s.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(self, config: str | Path | Scenario | dict, render_mode: str | None = None):
        if isinstance(config, Scenario):
            self.scenario = config
        elif isinstance(config, dict):
            self.scenario = Scenario.from_dict(config, source="given as a dict")
        else:
            self.scenario = load_scenario(config)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        sc = self.scenario
        # one frame per step: a video at render_fps plays in simulated time (dt = 0.01 s: 100 fps)
        self.metadata = {**self.metadata, "render_fps": 1.0 / sc.dt}
        r = sc.robot
        self.robot = OmniRobot(r.wheel_radius, r.body_radius, r.u_max)
        self.twist_scale = np.array(r.twist_scale, dtype=float)
        self.world = World.from_scenario(sc)
        self.places = {k: np.asarray(v, dtype=float) for k, v in sc.places.items()}
        self.mission = Mission(sc.stl, self.places, sc.filter.eta)
        self.dt, self.horizon = sc.dt, sc.horizon
        self.n_steps = int(round(self.horizon / self.dt))
        self.k_nearest = sc.observation.k_nearest
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = self._observation_bounds()
        self._reach = self.world.highest_limit * self.dt
        self._obs_buffer = np.zeros(self.observation_space.shape, dtype=np.float32)
        self._obs_block = np.zeros((self.k_nearest, SLOT))
        m = sc.map
        self._bounds = (m.x.low, m.x.high, m.y.low, m.y.high)
        self._renderer = None
        self.state = np.zeros(3)
        self.step_index = 0
        self._trail = None  # set by reset(); step() refuses to run before it
        self._ended: str | None = None  # "terminated" or "truncated" once the episode is over
        self._shield = None  # the ShieldWrapper, once one is attached
        self._pending_wheels: np.ndarray | None = None
        self.last_wheels: np.ndarray | None = None  # the wheel speeds of the last step, rad/s

    def _observation_bounds(self) -> gym.spaces.Box:
        m, T = self.scenario.map, self.horizon
        span = float(np.hypot(m.x.high - m.x.low, m.y.high - m.y.low)) + 10.0
        v_obs = self.world.max_obstacle_speed() + 1.0
        low, high = [0.0] * HEAD, [0.0] * HEAD  # every field's bounds, by name
        low[POSITION], high[POSITION] = (m.x.low - 1.0, m.y.low - 1.0), (m.x.high + 1.0, m.y.high + 1.0)
        low[HEADING], high[HEADING] = (-1.0, -1.0), (1.0, 1.0)
        high[TIME] = T + 1.0
        low[GOAL_OFFSET], high[GOAL_OFFSET] = (-span, -span), (span, span)
        low[TIME_TO_END], high[TIME_TO_END] = -T, T
        high[TIME_TO_START] = T
        high[SPEED_LIMIT] = self.world.highest_limit
        high[TASK_ACTIVE] = 1.0
        slot_low, slot_high = [0.0] * SLOT, [0.0] * SLOT
        slot_low[SLOT_OFFSET], slot_high[SLOT_OFFSET] = (-span, -span), (span, span)
        slot_low[SLOT_VELOCITY], slot_high[SLOT_VELOCITY] = (-v_obs, -v_obs), (v_obs, v_obs)
        slot_high[SLOT_RADIUS] = span
        slot_high[SLOT_PRESENT] = 1.0
        low += slot_low * self.k_nearest
        high += slot_high * self.k_nearest
        if self.world.user is not None:
            v_user = self.scenario.user.speed_max
            low += [-span, -span, -v_user, -v_user]
            high += [span, span, v_user, v_user]
        return gym.spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32)

    # --------------------------------------------------------------- properties
    @property
    def time(self) -> float:
        """Current time, s (``step_index * dt``, so no drift accumulates)."""
        return self.step_index * self.dt

    # ------------------------------------------------------------ action mapping
    def action_to_wheels(self, action) -> np.ndarray:
        """Normalised world twist (3,) -> wheel speeds (3,) rad/s (clipped, saturated)."""
        a = finite_vector(action, "action", 3, "normalised world twist v_x, v_y, omega; clipped to [-1, 1]")
        return action_to_wheels_batch(self.robot, self.twist_scale, self.state[2:], a[None])[0]

    # ------------------------------------------------------------------ gym API
    @interruptible
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sc = self.scenario
        if sc.obstacles.placement == "random":
            self.world.reset(self.np_random)
        self._obstacle_reach = self.world.max_obstacle_speed() * self.dt
        start = self.places[sc.robot.start_place].copy()
        if sc.robot.start_perturbation > 0:
            start += self.np_random.uniform(-1.0, 1.0, size=2) * sc.robot.start_perturbation
        clearance = self._clearance(start, 0.0)
        if clearance < 0.0 or not self._inside_walls(start):
            # validation and random placement keep every possible start clear: this is a bug
            self._trail = None  # step() refuses to run until a reset succeeds
            raise RuntimeError(
                f"reset(seed={seed}) would start the robot in collision at {start.tolist()} m "
                f"(clearance {clearance:.4g} m, inside the walls: {self._inside_walls(start)}); scenario "
                f"validation and obstacle placement should make this impossible: please report it as a bug"
            )
        self.state = np.array([start[0], start[1], sc.robot.start_heading])
        self.step_index = 0
        self._ended = None
        self._pending_wheels = None
        self.last_wheels = None
        self.mission.reset()
        self.mission.update(0.0, self.state[:2])
        self._n_satisfied = self._count_satisfied()
        self._limit_here = self.world.speed_limit(self.state[:2], 0.0)
        self._distance = self._goal_distance()
        self._trail = [self.state[:2].copy()]
        info = {"time": 0.0}
        if self.world.user is not None:
            self.world.reset_user(self.state, self.np_random)
            self._user_trail = [self.world.user.position[0].copy()]
            info["user"] = self._user_info()
        return self._observation(), info

    @interruptible
    def step(self, action):
        """Gymnasium's step: ``action`` (normalised world twist) -> wheel speeds -> robot.

        Under a :class:`~stlcbf_gym.wrappers.ShieldWrapper` the wrapper has handed over the
        filter's wheel speeds first (:meth:`execute_next`): those are executed exactly and
        ``action`` only travels through the wrappers in between. A shielded env refuses a
        step that does not come through its shield.
        """
        wheels, self._pending_wheels = self._pending_wheels, None
        if wheels is None:
            if self._shield is not None:
                raise RuntimeError(f"this StationEnv is shielded by {self._shield!r}: step it through that "
                                   "ShieldWrapper, which executes the filter's wheel speeds")
            wheels = self.action_to_wheels(action)
        return self._advance(wheels)

    @interruptible
    def step_wheels(self, u):
        """Step with wheel speeds ``u`` (3,) rad/s, executed as given: no clipping, no
        scaling. ``|u_i|`` may exceed ``u_max`` by at most the filter's ``feasibility_tol``
        (``ValueError`` beyond). Returns Gymnasium's 5-tuple, like :meth:`step`."""
        if self._shield is not None:
            raise RuntimeError(f"this StationEnv is shielded by {self._shield!r}: step it through that ShieldWrapper")
        u = finite_vector(u, "u", 3, "wheel speeds, rad/s")
        bound = self.robot.u_max + self.scenario.filter.feasibility_tol
        if max(map(abs, u.tolist())) > bound:
            raise ValueError(f"wheel speeds u must lie within +-(u_max + feasibility_tol) = +-{bound:g} rad/s, "
                             f"got {u.tolist()}")
        return self._advance(u)

    def execute_next(self, u: np.ndarray, shield) -> None:
        """Hand the next :meth:`step` the wheel speeds ``u`` (3,) rad/s to execute exactly
        (``shield`` must be the ShieldWrapper attached by :meth:`attach_shield`)."""
        if shield is not self._shield:
            raise RuntimeError("execute_next() is for the ShieldWrapper attached to this env")
        self._pending_wheels = u

    def attach_shield(self, shield) -> None:
        """Make ``shield`` the only way to step this env (one shield per env)."""
        if self._shield is not None:
            raise ValueError(f"this StationEnv already has a shield ({self._shield!r}); put one ShieldWrapper "
                             "directly on the environment")
        self._shield = shield

    def _advance(self, u: np.ndarray):
        """One step of ``dt`` with wheel speeds ``u`` (3,) rad/s; ``last_wheels`` records them."""
        if self._trail is None:
            raise RuntimeError("StationEnv.step() was called before reset(); call reset(seed=...) first")
        if self._ended is not None:  # stepping on would move the robot and charge reward past the end
            raise RuntimeError(f"StationEnv.step() was called after the episode {self._ended} at t = {self.time:g} s; "
                               "call reset(seed=...) to start a new episode")
        self.last_wheels = u
        current = self.mission.current
        self.state = step_batch(self.robot, self.state[None], u[None], self.dt)[0]  # u is checked already
        self.step_index += 1
        t, p = self.time, self.state[:2]
        self._trail.append(p.copy())
        user = None
        if self.world.user is not None:
            self.world.user.step(p[None], np.array([t]))
            self._user_trail.append(self.world.user.position[0].copy())
            user = self._user_info()

        v = self.robot.twist(0.0, u)  # planar speed does not depend on the heading
        speed = math.hypot(v[0], v[1])
        limit_end = self.world.speed_limit(p, t)
        limit = min(self._limit_here, limit_end)  # the zones at both ends of the step
        self._limit_here = limit_end
        speed_violation = speed > limit + SPEED_TOL
        clearance = self._clearance(p, t)
        collision = clearance < 0.0 or not self._inside_walls(p) or (user is not None and user["collision"])
        self.mission.update(t, p)
        n_satisfied = self._count_satisfied()
        satisfied, self._n_satisfied = n_satisfied - self._n_satisfied, n_satisfied

        distance = self._goal_distance()
        progress = self._distance - distance if current is not None and current is self.mission.current and current.active else 0.0
        self._distance = distance
        cost = float(collision or speed_violation)
        reward = progress + TASK_REWARD * satisfied - FAILURE_PENALTY * self.mission.failed \
            - COLLISION_PENALTY * collision - cost
        terminated = self.mission.decided or collision
        truncated = not terminated and self.step_index >= self.n_steps
        self._ended = "terminated" if terminated else "truncated" if truncated else None
        info = {
            "time": t, "cost": cost, "collision": collision, "speed_violation": speed_violation,
            "speed": speed, "v_max_here": limit, "clearance": clearance,
            "mission_satisfied": self.mission.satisfied, "robustness": self.mission.robustness,
            "mission_failed": self.mission.failed,
        }
        if user is not None:
            info["user"] = user
        if terminated or truncated:
            info["tasks"] = self.mission.table()
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(reward), bool(terminated), bool(truncated), info

    # --------------------------------------------------------------- internals
    def _count_satisfied(self) -> int:
        """Temporal tasks met so far (an ``U`` once, by its right side; a ``G`` at its window's end)."""
        tasks = self.mission.tasks
        return sum(tasks[entry.main].satisfied_at is not None for entry in self.mission.entries)

    def _goal_distance(self) -> float:
        """Distance (m) to the current task's farthest reach goal (0 if none)."""
        task = self.mission.current
        if task is None:
            return 0.0
        return float(self.mission.batch.remaining_distance(self.state[None, :2])[0, task.index])

    def _clearance(self, p: np.ndarray, t: float) -> float:
        """Smallest distance between the robot's disc and an obstacle's disc, m (inf if none)."""
        if not self.world.n_obstacles:
            return np.inf
        pos, _, radii = self.world.obstacles(t)
        return float(np.min(disc_gaps(p, pos, radii, self.robot.body_radius)))

    def _inside_walls(self, p: np.ndarray) -> bool:
        return bool(inside_walls(p, self._bounds, self.robot.body_radius))

    def _observation(self) -> np.ndarray:
        p, th, t = self.state[:2], self.state[2], self.time
        x, y = float(p[0]), float(p[1])
        head = [0.0] * HEAD
        head[POSITION] = x, y
        head[HEADING] = math.cos(th), math.sin(th)
        head[TIME] = t
        task = self.mission.current
        if task is not None:
            goals = task.literals.q[task.literals.reach]
            if len(goals):
                head[GOAL_OFFSET] = goals[0, 0] - x, goals[0, 1] - y
            head[TIME_TO_END] = task.b - t
            head[TIME_TO_START] = max(task.a - t, 0.0)
            head[TASK_ACTIVE] = float(task.active)
        # the limit the shield will use for the next step (same look-ahead, same cache key)
        head[SPEED_LIMIT] = self.world.speed_limit(p, t, reach=self._reach, obstacle_reach=self._obstacle_reach)
        obs = self._obs_buffer
        obs[:HEAD] = head
        if self.k_nearest and self.world.n_obstacles:
            pos, vel, radii = self.world.obstacles(t)
            rel = pos - p
            order = np.argsort(np.hypot(rel[:, 0], rel[:, 1]), kind="stable")[: self.k_nearest]
            block = self._obs_block
            block[: len(order), SLOT_OFFSET] = rel[order]
            block[: len(order), SLOT_VELOCITY] = vel[order]
            block[: len(order), SLOT_RADIUS] = radii[order]
            block[: len(order), SLOT_PRESENT] = 1.0
            obs[HEAD:HEAD + SLOT * self.k_nearest] = block.ravel()
        if self.world.user is not None:
            q, qdot = self.world.user_state()
            obs[USER_OFFSET] = q - p
            obs[USER_VELOCITY] = qdot
        return obs.copy()

    def _user_info(self) -> dict:
        """``info["user"]``: the user's position and velocity (2,) (world, m, m/s), distance
        (m), bearing (rad from the heading), in_view, in_band, collision, hesitating
        (:func:`~stlcbf_gym.core.user.user_report`)."""
        q, qdot = self.world.user_state()
        report = user_report(self.scenario.user, self.state[None, :2], self.state[None, 2], q[None], qdot[None],
                             self.robot.body_radius)
        info = {key: value[0] for key, value in report.items()}
        for key in ("distance", "bearing"):
            info[key] = float(info[key])
        for key in ("in_view", "in_band", "collision"):
            info[key] = bool(info[key])
        info["hesitating"] = bool(self.world.user.hesitating(np.array([self.time]))[0])
        return info

    def render(self):
        """The present frame (:class:`~stlcbf_gym.plotting.StationRenderer`): an (H, W, 3) uint8
        image for ``rgb_array``; ``human`` draws in a window and waits ``dt``."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from ..plotting import StationRenderer

        if self._renderer is None:
            self._renderer = StationRenderer(self.scenario, human=self.render_mode == "human")
        return self._renderer.draw(self.world, self.time, self.state, np.array(self._trail), self.mission)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
