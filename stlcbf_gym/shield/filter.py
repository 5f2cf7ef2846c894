"""The adaptive CBF-STL safety filter (the paper's QP, eq. 14, made precise in METHOD.md §5).

Given the state, the time and a reference input ``u_ref`` (wheel speeds, rad/s), the
filter returns

    u_safe = argmin_u (u - u_ref)' Q (u - u_ref)
             s.t.  db/dx g(x) u + db/dt >= -k_alpha b     (STL barrier)
                   |(v_x, v_y)| <= v_max(x, t)             (inscribed polygon)
                   dh_o/dx g u + dh_o/dt >= -k_o h_o       (every obstacle)
                   walls, and |u_i| <= u_max,

with ``Q = I`` by default. ``u_ref = 0`` is the paper's minimum-norm nominal controller
(:meth:`SafetyFilter.nominal`); a policy's action as ``u_ref`` makes the filter minimally
invasive. No Gymnasium import: the filter stands alone.

Acceptance. A solution counts only if the solver reports solved *and* every hard
constraint holds to ``feasibility_tol`` (1e-6 in its own units: m/s, rad/s) with the
bounds untightened; the QP itself is solved with every bound tightened by ``tightening``,
so accepted solutions keep that room. A reference that already satisfies the tightened
constraints is its own minimiser and passes unchanged without a solve.

Solvers (``params.solver``). ``"osqp"``: OSQP first; whenever it does not deliver an
accepted solution (iteration limit, "solved inaccurate", a rejected point), the exact dual
active-set solver (:mod:`~stlcbf_gym.shield.active_set`) re-solves the same QP, and its
minimiser or its certificate of infeasibility decides. ``"exact"``: the active-set solver
alone, in the compiled passes of the batched shield with N = 1
(:class:`~stlcbf_gym.core.rungs.CompiledRungs`: the same forming, warm starts, solver and
acceptance check), so that a batch of robots and as many single filters take the same
numbers at every step, bit for bit. Either way a rung is left only when its QP is
infeasible (METHOD.md §10).

The ladder, when a rung fails (each reported in ``info["ladder"]``):

0. the QP as above;
1. adaptive mode only: ``P_c += 1`` (kept above the floor), rebuild the active tasks'
   barriers at the current state, solve again;
2. relax only the STL constraint with a slack ``s >= 0`` weighted ``slack_weight`` (linear
   and quadratic); speed, obstacle, wall and wheel constraints stay hard. While the
   robot escapes a stall (``params.stall_escape``, below) the STL row is dropped here
   instead, so that its pull into the obstacle cannot hold the robot;
3. emergency: minimise the violation of speed, obstacle and wall constraints (slacks
   weighted 100x ``slack_weight``) with the wheel bounds hard. A guided user's
   personal-space row is a collision row like the obstacles' (100x); the user's view and
   band rows, comfort rather than safety, weigh ``slack_weight`` (1x), so that the
   emergency gives up the view before it backs into the user (METHOD.md is silent on the
   ranking; this is the package's choice). Should even that solve fail (a solver
   fault), the filter brakes (``u = 0``) and says so in ``solver_status``.

The filter never returns NaN and never passes an unchecked input through.

Local minima. Like every CBF shield, the filter can deadlock: with an obstacle on the
straight line to the goal, the STL gradient points into the obstacle, the obstacle row
forbids that direction, and the minimum-norm input goes to zero. The robot stops in
front of the obstacle on rung 2, the STL slack grows as ``gamma_l(t)`` rises, and the
task fails at its deadline. ``info["stalled"]`` reports it: the robot has been below
``params.stall_speed`` short of an active goal, with the slack positive and not falling,
for at least ``params.stall_time`` (default 1 s). ``params.stall_escape`` (off by default,
so the paper's filter is unchanged) then adds ``params.escape_speed`` along the blocking
obstacle's tangent to the reference, which takes the robot around it
(``info["escaping"]``; the rules in :mod:`stlcbf_gym.core.stall`).

Discrete time. The CBF conditions hold in continuous time, but the input is held for
``dt``. ``h`` of a reach predicate is concave and a held twist with ``omega != 0`` bends
the path, so ``b`` can fall below its linear prediction by up to ``loss`` (m) over a step
(:meth:`~stlcbf_gym.core.barrier.BatchBarrier.linearisation_loss` for ``|D| <= v_max dt``, plus
``v_max |omega_ref| dt^2 / 2``: without a guided user's view rows, and with ``Q`` a
multiple of the identity, the QP never raises ``|omega|`` above the reference's, its
cost being separable in ``(v, omega)`` and no other row holding ``omega``). The STL row
asks for ``mu = loss / dt`` more, so that ``b_{k+1} >= (1 - k_alpha dt) b_k`` holds at
the samples, not only in the limit ``dt -> 0``. The obstacle barriers are convex in
``p`` and need no such term. Where the view rows turn the robot (or a ``Q`` couples the
wheels unevenly) the arc term can fall short: the review measured ``|omega|`` up to
0.46 rad/s at ``omega_ref = 0`` in a guided scenario, and one step where ``b`` fell
9.5e-5 m below ``(1 - k_alpha dt) b``; a known limitation, O(dt^2) per step.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..barrier import MODES, STLBarrier
from ..checks import finite_float, finite_vector
from ..core.robot import body_twist_batch
from ..core.rungs import STATUS_NAMES, CompiledRungs, _intervention_and_slack
from ..core.stall import StallMonitor, reach_goals
from ..interrupts import interruptible, raise_if_interrupted
from ..mission import Mission
from ..robot import OmniRobot
from ..scenario import (FilterSpec, Scenario, check_places_in_map, check_reach_tolerances, check_step,
                        check_tightening)
from ..stl import Formula, parse
from ..world import World
from ..core.user import ROWS as USER_ROWS, UserRows
from .active_set import MAX_ITER, SOLVED
from .backend import EXACT_STATUS, QPResult, SlackQP
from .constraints import NO_BOUND, ConstraintSet

#: A reference may ask for at most this many times the wheel bound (``ValueError``
#: beyond: OSQP's data would lose precision, and no policy means it). The env's actions
#: stay within about 1.1 u_max. Far outside the wheel box ADMM converges slowly: with
#: random directions at 10 u_max the plain QP missed its iteration limit on 13 of 40
#: draws (rung 2 then answered, safely), at 100 u_max on all of them.
U_REF_LIMIT = 1e3
HARD_SLACK_FACTOR = 100.0


_ONE = np.zeros(1, dtype=np.int64)  # the one robot's index in the compiled passes


@dataclass
class _Attempt:
    u: np.ndarray | None
    result: QPResult


class SafetyFilter:
    """CBF-STL shield over any reference input.

    Args:
        robot: kinematics and wheel bound.
        formula: the mission, as text or a parsed :class:`~stlcbf_gym.stl.Formula`.
        places: name -> (x, y), m.
        world: obstacles and speed zones (its state at time t is read every call).
        map_bounds: ``(x_low, x_high, y_low, y_high)`` of the walls, m.
        dt: control step, s (the zone look-ahead; the input is held for it). Checked as a
            scenario's ``dt`` is (``scenario.check_step``: ``k dt <= 1`` for each gain, one
            step's drift within ``params.obstacle_margin``): a larger step can carry the
            robot through a wall or an obstacle between the filter's calls.
        params: filter parameters (defaults as in the paper); ``tightening`` and ``k_wall``
            checked as a scenario's (``scenario.check_tightening``: rows that can hold).
        mode: ``"adaptive"`` (the paper) or ``"fixed"`` (Lindemann 2018: t* = b, no rebuilds).
        Q: cost weight, (3, 3) symmetric positive definite; identity by default.
        timing: report wall-clock times in ``info`` (``solve_time_s``,
            ``osqp_solve_time_s``); off by default (0.0), so that the info is bit-for-bit
            reproducible (Gymnasium's determinism check compares it).
        turn_rate: the references' largest turn rate, rad/s, for the ``dt`` check (the
            arc a turning robot bends off its straight prediction): a scenario's
            ``robot.twist_scale[2]``, 1 rad/s by default as there.
    """

    def __init__(self, robot: OmniRobot, formula: Formula | str, places: dict, world: World,
                 map_bounds: tuple[float, float, float, float], dt: float, params: FilterSpec | None = None,
                 mode: str = "adaptive", Q: np.ndarray | None = None, timing: bool = False, turn_rate: float = 1.0):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        dt = finite_float(dt, "dt", "> 0 s", positive=True)
        params = FilterSpec() if params is None else params
        for name, value, cls in (("robot", robot, OmniRobot), ("world", world, World), ("params", params, FilterSpec)):
            if not isinstance(value, cls):
                raise TypeError(f"{name} must be a {cls.__name__}, got {type(value).__name__} {value!r:.80}")
        if not isinstance(formula, (str, Formula)):
            raise TypeError(f"formula must be STL text or a parsed Formula, got {type(formula).__name__} {formula!r:.80}")
        if not isinstance(places, dict):
            raise TypeError(f"places must be a dict name -> (x, y) in m, got {type(places).__name__} {places!r:.80}")
        self.robot, self.world, self.dt, self.mode, self.timing = robot, world, dt, mode, timing
        self.params = params
        formula = parse(formula) if isinstance(formula, str) else formula
        missing = sorted(formula.places() - set(places))
        if missing:
            raise ValueError(f"places must define every place the formula uses: missing {missing} "
                             f"(given {sorted(places)})")
        self.places = {k: finite_vector(v, f"places[{k!r}]", 2, "x, y in m") for k, v in places.items()}
        bounds = np.asarray(map_bounds, dtype=float) if np.ndim(map_bounds) == 1 else np.zeros(0)
        if bounds.shape != (4,) or not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
            raise ValueError(f"map_bounds must be (x_low, x_high, y_low, y_high) in m with low < high, "
                             f"got {map_bounds!r}")
        check_places_in_map(self.places, tuple(bounds), robot.body_radius, params.obstacle_margin, prefix="params.")
        check_reach_tolerances(formula, float(np.max(np.abs(bounds))), world.highest_limit, dt)
        turn_rate = finite_float(turn_rate, "turn_rate", "> 0 rad/s", positive=True)
        check_step(dt, params, world.zones, world.obstacle_spec, robot.body_radius, turn_rate, tuple(bounds),
                   prefix="params.")
        check_tightening(params, world.zones, robot.u_max, robot.body_radius, tuple(bounds), prefix="params.")
        self.mission = Mission(formula, self.places, params.eta)
        self.barrier = STLBarrier(self.mission, mode, params.eta, params.b0, params.P_i, params.P_r,
                                  params.P_c_floor)
        n_obs = world.n_obstacles
        user = None if world.user is None else UserRows(world.user.spec, robot.body_radius, params.k_obstacle,
                                                        params.obstacle_margin, robot.g(0.0), NO_BOUND, dt)
        self.cons = ConstraintSet(robot, params.polygon_sides, n_obs, tuple(bounds), params.k_alpha,
                                  params.k_obstacle, params.k_wall, params.obstacle_margin, user)
        self._setup_qps(np.eye(3) if Q is None else self._matrix(Q))
        self.stall = StallMonitor(1, reach_goals(self.mission.tasks), params.stall_time, params.stall_speed,
                                  params.stall_escape, params.escape_speed, robot.body_radius + params.obstacle_margin)
        self._active = np.zeros((1, len(self.mission.tasks)), dtype=bool)  # the active tasks, as a mask
        self._active_indices: list[int] = []
        self.reset()

    @classmethod
    def from_scenario(cls, scenario: Scenario, mode: str = "adaptive", world: World | None = None,
                      timing: bool = False) -> "SafetyFilter":
        """Build the filter of a scenario; ``world`` defaults to its fixed placement."""
        r = scenario.robot
        m = scenario.map
        return cls(OmniRobot(r.wheel_radius, r.body_radius, r.u_max), scenario.stl, scenario.places,
                   world if world is not None else World.from_scenario(scenario),
                   (m.x.low, m.x.high, m.y.low, m.y.high), scenario.dt, scenario.filter, mode, timing=timing,
                   turn_rate=r.twist_scale[2])

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _matrix(Q) -> np.ndarray:
        try:
            return np.asarray(Q, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"Q must be a symmetric positive definite (3, 3) matrix, got {Q!r:.80}") from None

    def _setup_qps(self, Q: np.ndarray) -> None:
        """Three QPs, each set up once: plain, STL-relaxed, emergency (``params.solver``)."""
        if Q.shape != (3, 3) or not np.isfinite(Q).all() or not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) <= 0:
            raise ValueError(f"Q must be a symmetric positive definite (3, 3) matrix, got {Q.tolist()}")
        Qz = Q / np.max(np.abs(Q))  # cost in z = u / u_max: same minimiser, O(1) entries
        c, w = self.cons, self.params.slack_weight
        # The QP's rows: planar rows scaled to z, wheel rows as |z_i| <= 1 (well scaled).
        self._row_scale = np.ones(c.m)
        self._row_scale[c.wheel] = 1.0 / self.robot.u_max
        self._Az = np.zeros((c.m, 3))
        self._Az[c.wheel] = np.eye(3)
        self._l_qp, self._u_qp = np.zeros(c.m), np.zeros(c.m)
        hard = [(np.arange(c.speed.start, c.speed.stop), -1.0, HARD_SLACK_FACTOR * w)]
        hard += [(np.array([i]), 1.0, HARD_SLACK_FACTOR * w) for i in range(c.obstacle.start, c.obstacle.stop)]
        hard += [(np.arange(c.wall.start, c.wall.stop), 1.0, HARD_SLACK_FACTOR * w)]
        hard += [(np.array([c.user.start + i]), 1.0, (HARD_SLACK_FACTOR if name == "personal_space" else 1.0) * w)
                 for i, name in enumerate(USER_ROWS) if c.user.start + i < c.user.stop]  # comfort rows give way first
        stl = (np.array([c.stl]), 1.0, w)
        solver = self.params.solver
        self.qp = SlackQP(Qz, c.m, solver=solver)
        self.qp_stl_relaxed = SlackQP(Qz, c.m, [stl], solver=solver)
        self.qp_emergency = SlackQP(Qz, c.m, hard, solver=solver)  # solved with the STL row switched off
        self._rungs = CompiledRungs(self, c.batch) if solver == "exact" else None

    def reset(self, world: World | None = None) -> None:
        """Start a new episode (optionally with the env's freshly drawn world)."""
        if world is not None:
            if world.n_obstacles != self.world.n_obstacles:
                raise ValueError(f"the new world has {world.n_obstacles} obstacles, the filter was set up for "
                                 f"{self.world.n_obstacles}")
            self.world = world
        self.mission.reset()
        self.barrier.reset()
        for qp in (self.qp, self.qp_stl_relaxed, self.qp_emergency):
            qp.reset()
        if self._rungs is not None:
            self._rungs.reset(slice(None))
        self._last_t = -np.inf
        self._last_v_max = None
        self.stall.reset(0)

    # ------------------------------------------------------------------ per step
    def nominal(self, state, t: float) -> tuple[np.ndarray, dict]:
        """The paper's minimum-norm controller: the filter applied to ``u_ref = 0``."""
        return self(state, t, np.zeros(3))

    @interruptible
    def __call__(self, state, t: float, u_ref) -> tuple[np.ndarray, dict]:
        """Filter ``u_ref``.

        Args:
            state: ``[p_x, p_y, theta]``, shape (3,), m, m, rad.
            t: time, s (non-decreasing over an episode).
            u_ref: reference wheel speeds, shape (3,), rad/s, within +-``U_REF_LIMIT`` u_max.
        Returns:
            ``u_safe`` (3,) rad/s, and the info dict (keys in the README's info contract).
        """
        tic = time.perf_counter()
        state, t, u_ref = self._check_inputs(state, t, u_ref)
        self._last_t = t
        p, theta = state[:2], float(state[2])
        world = self.world
        v_max = world.speed_limit(p, t, reach=world.highest_limit * self.dt,
                                  obstacle_reach=world.max_obstacle_speed() * self.dt)
        activated = self.mission.update(t, p)
        if activated:
            self.barrier.build(activated, t, p, v_max)
        active = self.mission.active_tasks
        if self._last_v_max is not None and v_max != self._last_v_max:
            self.barrier.rebuild_adaptive(active, t, p, v_max)
        self._last_v_max = v_max
        indices = [task.index for task in active]
        if indices != self._active_indices:
            self._active_indices = indices
            self._active[:] = False
            self._active[0, indices] = True
        u_target = u_ref
        if self.stall.escaping[0]:  # the escape's bias joins the reference (its omega is 0)
            pos, _, radii = world.obstacles(t)
            bias = self.stall.bias(p[None], self._active, pos[None], radii[None])[0]
            u_target = u_ref + self.robot.wheel_speeds(theta, (bias[0], bias[1], 0.0))
        escaping = bool(self.stall.escaping[0])

        self._omega_ref = abs(float(body_twist_batch(self.robot, u_ref[None])[0, 2]))  # as the batch's
        b, _ = self._assemble(p, theta, t, v_max, active)
        ladder, attempt = self._ladder(u_target, p, theta, t, v_max, active, b)
        b, b_tasks = self._last_b
        u = attempt.u
        # the intervention, the STL row's shortfall (m/s) and the planar speed (the body
        # frame's: the same) by the batch's passes, N = 1
        norm, slack = np.empty(1), np.empty(1)
        c = self.cons
        _intervention_and_slack(u[None], u_ref[None], c.batch.A, c.batch.lower, c.stl, norm, slack)
        body = body_twist_batch(self.robot, u[None])
        speed = float(np.hypot(body[:, 0], body[:, 1])[0])
        pos, _, radii = world.obstacles(t)
        stalled = bool(self.stall.update(np.array([t]), np.array([speed]), slack, self._active,
                                         p[None], pos[None], radii[None])[0])
        solve_time = time.perf_counter() - tic
        norm = float(norm[0])
        t_star, P_c, at_risk = self.barrier.t_star.tolist(), self.barrier.P_c.tolist(), self.barrier.at_risk.tolist()
        info = {
            "u_ref": u_ref, "u_safe": u, "intervened": norm > 1e-9 * (1.0 + self.robot.u_max),
            "intervention_norm": norm,
            "b": b, "b_tasks": {task.name: float(bl) for task, bl in zip(active, b_tasks)},
            "h_obstacles": self.cons.h_obstacles.copy(), "v_max": v_max, "speed": speed,
            "mode": self.mode,
            "t_star": {task.name: t_star[task.index] for task in active},
            "P_c": max((P_c[task.index] for task in active), default=0),
            "at_risk": any(at_risk[task.index] for task in active),
            "solver_status": attempt.result.status, "solver_iterations": attempt.result.iterations,
            "solve_time_s": solve_time if self.timing else 0.0,
            "osqp_solve_time_s": attempt.result.solve_time if self.timing else 0.0,
            "ladder": ladder, "stl_slack": float(slack[0]), "stalled": stalled, "escaping": escaping,
        }
        if self.cons.user_rows is not None:
            info["h_user"] = dict(zip(USER_ROWS, self.cons.h_user.tolist()))
            info["user_rows_violation"] = self.cons.violation(u, self.cons.user)
        return u, info

    def _check_inputs(self, state, t, u_ref) -> tuple[np.ndarray, float, np.ndarray]:
        state = finite_vector(state, "state", 3, "[p_x m, p_y m, theta rad]")
        u_ref = finite_vector(u_ref, "u_ref", 3, "wheel speeds, rad/s")
        if max(map(abs, u_ref.tolist())) > U_REF_LIMIT * self.robot.u_max:
            raise ValueError(f"u_ref must lie within +-{U_REF_LIMIT:g} u_max = +-{U_REF_LIMIT * self.robot.u_max:g} "
                             f"rad/s (the QP's numbers stay well scaled), got {u_ref.tolist()}")
        t = finite_float(t, "t", "a finite time in s")
        if t < self._last_t:
            raise ValueError(f"time runs backwards: t = {t} s after t = {self._last_t} s; call reset() for a new episode")
        return state, t, u_ref

    def _assemble(self, p, theta, t, v_max, active) -> tuple[float, np.ndarray]:
        """Barrier and constraint rows at this state; for OSQP also the QP's tightened,
        z-scaled rows and bounds (``_Az``, ``_l_qp``, ``_u_qp``; the compiled rungs form
        their own)."""
        c, dt = self.cons, self.dt
        step = v_max * dt
        b, db_dp, db_dt, b_tasks, loss = self.barrier.evaluate_with_loss(active, t, p, step)
        margin = 0.0
        if b < np.inf:  # discrete-time margin of the STL row (class docstring), m/s
            margin = (loss + step * self._omega_ref * dt / 2.0) / dt
        c.update(p, theta, b, db_dp, db_dt, v_max, *self.world.obstacles(t), margin, *self.world.user_state())
        if self._rungs is None:
            np.multiply(c.A[: c.wheel.start], self.robot.u_max, out=self._Az[: c.wheel.start])
            tight = self.params.tightening
            np.multiply(c.lower + tight, self._row_scale, out=self._l_qp)
            np.multiply(c.upper - tight, self._row_scale, out=self._u_qp)
        self._last_b = (b, b_tasks)
        return b, b_tasks

    def _ladder(self, u_ref, p, theta, t, v_max, active, b) -> tuple[int, _Attempt]:
        c = self.cons
        hard = slice(c.speed.start, c.m)
        attempt = self._solve_plain(u_ref)
        if attempt.u is not None:
            return 0, attempt
        if self.mode == "adaptive" and any(task.kind == "F" for task in active):
            self.barrier.increment_counter(active)
            self.barrier.rebuild_adaptive(active, t, p, v_max)
            b, _ = self._assemble(p, theta, t, v_max, active)
            attempt = self._solve_plain(u_ref)
            if attempt.u is not None:
                return 1, attempt
        if np.isfinite(b):
            if self.stall.escaping[0]:
                attempt = self._solve_escape(u_ref, hard)
            else:
                attempt = self._solve(self.qp_stl_relaxed, u_ref, hard)
            if attempt.u is not None:
                return 2, attempt
        attempt = self._solve(self.qp_emergency, u_ref, c.wheel, stl_off=True)
        if attempt.u is not None:
            return 3, attempt
        status = f"{attempt.result.status}; braking (u = 0)"
        return 3, _Attempt(np.zeros(3), QPResult(None, status, attempt.result.iterations, attempt.result.solve_time))

    def _solve_plain(self, u_ref: np.ndarray) -> _Attempt:
        """The QP without slacks; a reference inside the tightened set is its own minimiser."""
        if self._rungs is not None:
            return self._solve_compiled(None, u_ref, 0, stl_off=False)
        if self._strictly_feasible(u_ref):
            return _Attempt(u_ref.copy(), QPResult(u_ref, "reference_feasible", 0, 0.0))
        return self._solve(self.qp, u_ref, slice(0, self.cons.m))

    def _solve_escape(self, u_ref: np.ndarray, hard: slice) -> _Attempt:
        """Rung 2 while escaping a stall: the plain QP with the STL row off (the hard rows
        kept); a reference inside the tightened hard rows is its own minimiser."""
        if self._rungs is not None:
            return self._solve_compiled(None, u_ref, hard.start, stl_off=True)
        if self._strictly_feasible(u_ref, hard):
            return _Attempt(u_ref.copy(), QPResult(u_ref, "reference_feasible", 0, 0.0))
        return self._solve(self.qp, u_ref, hard, stl_off=True)

    def _strictly_feasible(self, u: np.ndarray, rows: slice = slice(None)) -> bool:
        Au = self.cons.A[rows] @ u
        tight = self.params.tightening
        return bool(np.all(Au >= self.cons.lower[rows] + tight) and np.all(Au <= self.cons.upper[rows] - tight))

    def _solve(self, qp: SlackQP, u_ref: np.ndarray, checked: slice, stl_off: bool = False) -> _Attempt:
        """Solve one rung. ``stl_off`` drops the STL row (the emergency rung, rung 2 while
        escaping a stall). Should OSQP
        not deliver an accepted solution, the exact solver decides (:meth:`SlackQP.certify`):
        a rung is left only when its QP is infeasible, never for an iteration limit."""
        if self._rungs is not None:
            return self._solve_compiled(qp, u_ref, checked.start, stl_off)
        lower, upper = self._l_qp, self._u_qp
        if stl_off:
            lower = lower.copy()
            lower[self.cons.stl] = -NO_BOUND
        data = (u_ref / self.robot.u_max, self._Az, lower, upper)
        try:
            attempt = self._accept(qp, qp.solve(*data), checked, lower, upper)
            if attempt.u is not None or qp.backend is qp.certifier:
                return attempt
            exact = self._accept(qp, qp.certify(*data), checked, lower, upper)
        except Exception as err:  # a solver fault must not crash the control loop
            raise_if_interrupted(err)
            return _Attempt(None, QPResult(None, f"solver error: {type(err).__name__}: {err}", 0, 0.0))
        exact.result.status = f"exact {exact.result.status} (osqp: {attempt.result.status})"
        exact.result.solve_time += attempt.result.solve_time
        return exact

    def _accept(self, qp: SlackQP, result: QPResult, checked: slice, lower: np.ndarray, upper: np.ndarray) -> _Attempt:
        """Accept a solution only if the solver solved it, the ``checked`` rows hold with
        the bounds untightened, and (slack rungs) every row of the rung's own QP holds with
        the slacks returned."""
        c, scale = self.cons, self._row_scale
        x = result.x
        if x is None or x.shape != (3 + qp.n_s,) or not math.isfinite(x @ x):
            if x is not None:
                result.status = f"{result.status}; rejected: non-finite or malformed solution"
            return _Attempt(None, result)
        u = x[:3] * self.robot.u_max
        violation = c.violation(u, checked)
        if qp.n_s:  # its own rows, in physical units, against the untightened bounds
            tight = self.params.tightening
            own = qp.row_violation(x, self._Az, lower - tight * scale, upper + tight * scale) / scale
            violation = max(violation, float(own.max()))
        if violation > self.params.feasibility_tol:
            result.status = f"{result.status}; rejected: constraint violated by {violation:.2e}"
            return _Attempt(None, result)
        return _Attempt(u, result)

    def _solve_compiled(self, qp: SlackQP | None, u_ref: np.ndarray, checked_from: int, stl_off: bool) -> _Attempt:
        """One rung by the batched shield's compiled pass (``solver="exact"``), from this
        filter's warm starts: the plain QP (``qp`` None; ``u_ref`` taken where it satisfies
        the tightened rows from ``checked_from`` on) or a slack QP; ``stl_off`` drops the
        STL row. A rung whose solve is rejected by the acceptance check says so."""
        u, status, iterations = np.zeros((1, 3)), np.full(1, MAX_ITER, dtype=np.int8), np.zeros(1, dtype=np.int64)
        reference = np.ascontiguousarray(u_ref[None], dtype=float)
        rungs, params = self._rungs, self.params
        tic = time.perf_counter()
        try:
            if qp is None:
                failed = rungs.plain(_ONE, reference, params, u, status, iterations, checked_from, stl_off)
            else:
                failed = rungs.slack(qp, _ONE, reference, params, u, status, iterations, checked_from, stl_off)
        except Exception as err:  # a solver fault must not crash the control loop
            raise_if_interrupted(err)
            return _Attempt(None, QPResult(None, f"solver error: {type(err).__name__}: {err}", 0, 0.0))
        elapsed = time.perf_counter() - tic
        code = int(status[0])
        name = EXACT_STATUS.get(code, STATUS_NAMES[code])
        if failed.size:
            rejected = f"{name}; rejected: a checked row violated by more than feasibility_tol" if code == SOLVED else name
            return _Attempt(None, QPResult(None, rejected, int(iterations[0]), elapsed))
        return _Attempt(u[0], QPResult(u[0] / self.robot.u_max, name, int(iterations[0]), elapsed))
