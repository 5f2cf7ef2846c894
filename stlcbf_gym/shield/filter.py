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

Acceptance. A solution counts only if OSQP reports solved *and* every hard constraint
holds to ``feasibility_tol`` (1e-6 in its own units: m/s, rad/s) with the bounds
untightened; the QP itself is solved with every bound tightened by ``tightening`` and
polished, so accepted solutions keep that room. A reference that already satisfies the
tightened constraints is its own minimiser and passes unchanged without a solve.

The ladder, when a rung fails (each reported in ``info["ladder"]``):

0. the QP as above;
1. adaptive mode only: ``P_c += 1`` (kept above the floor), rebuild the active tasks'
   barriers at the current state, solve again;
2. relax only the STL constraint with a slack ``s >= 0`` weighted ``slack_weight`` (linear
   and quadratic); speed, obstacle, wall and wheel constraints stay hard;
3. emergency: minimise the violation of speed, obstacle and wall constraints (slacks
   weighted 100x ``slack_weight``) with the wheel bounds hard. Should even that solve
   fail (a solver fault), the filter brakes (``u = 0``) and says so in ``solver_status``.

The filter never returns NaN and never passes an unchecked input through.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..barrier import STLBarrier
from ..mission import Mission
from ..robot import OmniRobot
from ..scenario import FilterSpec, Scenario
from ..stl import Formula, parse
from ..world import World
from .backend import QPBackend, QPResult, dense_pattern_csc
from .constraints import ConstraintSet

MODES = ("adaptive", "fixed")
HARD_SLACK_FACTOR = 100.0


@dataclass
class _Attempt:
    u: np.ndarray | None
    result: QPResult
    slack: float = 0.0


class SafetyFilter:
    """CBF-STL shield over any reference input.

    Args:
        robot: kinematics and wheel bound.
        formula: the mission, as text or a parsed :class:`~stlcbf_gym.stl.Formula`.
        places: name -> (x, y), m.
        world: obstacles and speed zones (its state at time t is read every call).
        map_bounds: ``(x_low, x_high, y_low, y_high)`` of the walls, m.
        dt: control step, s (for the zone look-ahead).
        params: filter parameters (defaults as in the paper).
        mode: ``"adaptive"`` (the paper) or ``"fixed"`` (Lindemann 2018: t* = b, no rebuilds).
        Q: cost weight, (3, 3) symmetric positive definite; identity by default.
    """

    def __init__(self, robot: OmniRobot, formula: Formula | str, places: dict, world: World,
                 map_bounds: tuple[float, float, float, float], dt: float, params: FilterSpec | None = None,
                 mode: str = "adaptive", Q: np.ndarray | None = None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.robot, self.world, self.dt, self.mode = robot, world, float(dt), mode
        self.params = params = params or FilterSpec()
        formula = parse(formula) if isinstance(formula, str) else formula
        self.places = {k: np.asarray(v, dtype=float) for k, v in places.items()}
        self.mission = Mission(formula, self.places, params.eta)
        self.barrier = STLBarrier(mode, params.eta, params.b0, params.P_i, params.P_r, params.P_c_floor)
        n_obs = world.n_obstacles
        self.cons = ConstraintSet(robot, params.polygon_sides, n_obs, map_bounds, params.k_alpha,
                                  params.k_obstacle, params.k_wall, params.obstacle_margin)
        self._setup_qps(np.eye(3) if Q is None else np.asarray(Q, dtype=float))
        self.reset()

    @classmethod
    def from_scenario(cls, scenario: Scenario, mode: str = "adaptive", world: World | None = None) -> "SafetyFilter":
        """Build the filter of a scenario; ``world`` defaults to its fixed placement."""
        r = scenario.robot
        m = scenario.map
        return cls(OmniRobot(r.wheel_radius, r.body_radius, r.u_max), scenario.stl, scenario.places,
                   world if world is not None else World.from_scenario(scenario),
                   (m.x.low, m.x.high, m.y.low, m.y.high), scenario.dt, scenario.filter, mode)

    # ------------------------------------------------------------------ set-up
    def _setup_qps(self, Q: np.ndarray) -> None:
        if Q.shape != (3, 3) or not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) <= 0:
            raise ValueError("Q must be a symmetric positive definite (3, 3) matrix")
        self._Qz = Q / np.max(np.abs(Q))  # cost in z = u / u_max (same minimiser), O(1) entries
        m = self.cons.m
        self.cons.update(np.zeros(2), 0.0, np.inf, np.zeros(2), 0.0, 1.0, *self._dummy_obstacles())
        # Normal QP: variables z (3,).
        A = dense_pattern_csc(m, 3)
        A.data[:] = self._Az().ravel(order="F")
        self.qp = QPBackend(sp.csc_matrix(self._Qz), A, self._tight_lower(), self._tight_upper())
        # Relaxed QP: z (3,), then slacks [stl, speed, obstacles (M), wall].
        c = self.cons
        n_obs = c.n_obstacles
        n_s = 3 + n_obs
        self._n_slack = n_s
        rows, cols, vals = [c.stl], [0], [1.0]
        rows += list(range(c.speed.start, c.speed.stop)); cols += [1] * c.n_sides; vals += [-1.0] * c.n_sides
        rows += list(range(c.obstacle.start, c.obstacle.stop)); cols += list(range(2, 2 + n_obs)); vals += [1.0] * n_obs
        rows += list(range(c.wall.start, c.wall.stop)); cols += [2 + n_obs] * 4; vals += [1.0] * 4
        rows += list(range(m, m + n_s)); cols += list(range(n_s)); vals += [1.0] * n_s
        S = sp.csc_matrix((vals, (rows, cols)), shape=(m + n_s, n_s))
        S.sort_indices()
        Z = sp.vstack([A, sp.csc_matrix((n_s, 3))], format="csc")
        A_rel = sp.hstack([Z, S], format="csc")
        self._Ax_rel = A_rel.data.copy()
        P_rel = sp.block_diag([sp.csc_matrix(self._Qz), sp.diags(np.full(n_s, 1.0))], format="csc")
        self._slack_lin = np.zeros(n_s)
        self._l_rel = np.zeros(m + n_s)
        self._u_rel = np.zeros(m + n_s)
        self._l_rel[:m], self._u_rel[:m] = self._tight_lower(), self._tight_upper()
        self.qp_relaxed = QPBackend(P_rel, A_rel, self._l_rel, self._u_rel)

    def _dummy_obstacles(self):
        n = self.world.n_obstacles
        return np.full((n, 2), 1e3), np.zeros((n, 2)), np.ones(n)

    def _Az(self) -> np.ndarray:
        return self.cons.A * self.robot.u_max

    def _tight_lower(self) -> np.ndarray:
        return self.cons.lower + self.params.tightening

    def _tight_upper(self) -> np.ndarray:
        return self.cons.upper - self.params.tightening

    def reset(self, world: World | None = None) -> None:
        """Start a new episode (optionally with the env's freshly drawn world)."""
        if world is not None:
            if world.n_obstacles != self.world.n_obstacles:
                raise ValueError(f"the new world has {world.n_obstacles} obstacles, the filter was set up for "
                                 f"{self.world.n_obstacles}")
            self.world = world
        self.mission.reset()
        self.barrier.reset()
        self._last_t = -np.inf
        self._last_v_max = None

    # ------------------------------------------------------------------ per step
    def nominal(self, state, t: float) -> tuple[np.ndarray, dict]:
        """The paper's minimum-norm controller: the filter applied to ``u_ref = 0``."""
        return self(state, t, np.zeros(3))

    def __call__(self, state, t: float, u_ref) -> tuple[np.ndarray, dict]:
        """Filter ``u_ref``.

        Args:
            state: ``[p_x, p_y, theta]``, shape (3,), m, m, rad.
            t: time, s (non-decreasing over an episode).
            u_ref: reference wheel speeds, shape (3,), rad/s.
        Returns:
            ``u_safe`` (3,) rad/s, and the info dict (keys in the README's info contract).
        """
        tic = time.perf_counter()
        state, u_ref = self._check_inputs(state, t, u_ref)
        t = float(t)
        self._last_t = t
        p, theta = state[:2], float(state[2])
        world = self.world
        v_max = world.speed_limit(p, t, reach=world.highest_limit * self.dt,
                                  obstacle_reach=world.max_obstacle_speed() * self.dt)
        for task in self.mission.update(t, p):
            self.barrier.build(task, t, p, v_max)
        active = self.mission.active_tasks
        if self._last_v_max is not None and v_max != self._last_v_max:
            self.barrier.rebuild_adaptive(active, t, p, v_max)
        self._last_v_max = v_max

        b, _ = self._assemble(p, theta, t, v_max, active)
        ladder, attempt = self._ladder(u_ref, p, theta, t, v_max, active, b)
        b, b_tasks = self._last_b
        u = attempt.u
        solve_time = time.perf_counter() - tic
        v = self.cons.G @ u
        diff = u - u_ref
        norm = float(np.sqrt(diff @ diff))
        barriers = self.barrier.barriers
        return u, {
            "u_ref": u_ref, "u_safe": u, "intervened": norm > 1e-9 * (1.0 + self.robot.u_max),
            "intervention_norm": norm,
            "b": b, "b_tasks": {task.name: float(bl) for task, bl in zip(active, b_tasks)},
            "h_obstacles": self.cons.h_obstacles.copy(), "v_max": v_max, "speed": float(np.hypot(v[0], v[1])),
            "mode": self.mode,
            "t_star": {task.name: barriers[task.index].t_star for task in active},
            "P_c": self.barrier.P_c,
            "at_risk": any(barriers[task.index].at_risk for task in active),
            "solver_status": attempt.result.status, "solver_iterations": attempt.result.iterations,
            "solve_time_s": solve_time, "osqp_solve_time_s": attempt.result.solve_time,
            "ladder": ladder, "stl_slack": attempt.slack,
        }

    def _check_inputs(self, state, t, u_ref) -> tuple[np.ndarray, np.ndarray]:
        state = np.asarray(state, dtype=float)
        u_ref = np.asarray(u_ref, dtype=float)
        if state.shape != (3,) or not np.all(np.isfinite(state)):
            raise ValueError(f"state must be a finite array of shape (3,) = [p_x m, p_y m, theta rad], got {state!r}")
        if u_ref.shape != (3,) or not np.all(np.isfinite(u_ref)):
            raise ValueError(f"u_ref must be a finite array of shape (3,) (wheel speeds, rad/s), got {u_ref!r}")
        if not np.isfinite(t):
            raise ValueError(f"t must be a finite time in s, got {t!r}")
        if t < self._last_t:
            raise ValueError(f"time runs backwards: t = {t} s after t = {self._last_t} s; call reset() for a new episode")
        return state, u_ref

    def _assemble(self, p, theta, t, v_max, active) -> tuple[float, np.ndarray]:
        b, db_dp, db_dt, b_tasks = self.barrier.evaluate(active, t, p)
        self.cons.update(p, theta, b, db_dp, db_dt, v_max, *self.world.obstacles(t))
        self._last_b = (b, b_tasks)
        return b, b_tasks

    def _ladder(self, u_ref, p, theta, t, v_max, active, b) -> tuple[int, _Attempt]:
        attempt = self._solve_normal(u_ref)
        if attempt.u is not None:
            return 0, attempt
        if self.mode == "adaptive" and any(task.kind == "F" for task in active):
            self.barrier.increment_counter()
            self.barrier.rebuild_adaptive(active, t, p, v_max)
            b, _ = self._assemble(p, theta, t, v_max, active)
            attempt = self._solve_normal(u_ref)
            if attempt.u is not None:
                return 1, attempt
        if np.isfinite(b):
            attempt = self._solve_relaxed(u_ref, relax_hard=False)
            if attempt.u is not None:
                return 2, attempt
        attempt = self._solve_relaxed(u_ref, relax_hard=True)
        if attempt.u is not None:
            return 3, attempt
        return 3, _Attempt(np.zeros(3), QPResult(None, f"{attempt.result.status}; braking (u = 0)", attempt.result.iterations, attempt.result.solve_time))

    def _solve_normal(self, u_ref: np.ndarray) -> _Attempt:
        c, tol = self.cons, self.params.feasibility_tol
        if self._strictly_feasible(u_ref):
            return _Attempt(u_ref.copy(), QPResult(u_ref, "reference_feasible", 0, 0.0))
        z_ref = u_ref / self.robot.u_max
        result = self._call(self.qp, -self._Qz @ z_ref, self._tight_lower(), self._tight_upper(),
                            self._Az().ravel(order="F"))
        u = self._accept(result, slice(0, c.m), tol)
        return _Attempt(u, result)

    def _strictly_feasible(self, u: np.ndarray) -> bool:
        Au = self.cons.A @ u
        tight = self.params.tightening
        return bool(np.all(Au >= self.cons.lower + tight) and np.all(Au <= self.cons.upper - tight))

    def _solve_relaxed(self, u_ref: np.ndarray, relax_hard: bool) -> _Attempt:
        c, m, w = self.cons, self.cons.m, self.params.slack_weight
        self._slack_lin[:] = w * HARD_SLACK_FACTOR
        self._slack_lin[0] = w
        self._l_rel[:m], self._u_rel[:m] = self._tight_lower(), self._tight_upper()
        self._l_rel[m:] = 0.0
        self._u_rel[m:] = np.inf if relax_hard else 0.0
        self._u_rel[m] = np.inf
        z_ref = u_ref / self.robot.u_max
        q = np.concatenate([-self._Qz @ z_ref, self._slack_lin])
        self._Ax_rel[: 3 * m] = self._Az().ravel(order="F")
        # Slacks cost s^2 (in P) plus a linear weight far above any multiplier of the
        # z-problem: an exact penalty, so slacks are nonzero only where they must be.
        result = self._call(self.qp_relaxed, q, self._l_rel, self._u_rel, self._Ax_rel)
        hard = slice(c.speed.start, m)
        u = None
        if result.x is not None and np.all(np.isfinite(result.x)):
            z = result.x[:3]
            u_try = z * self.robot.u_max
            wheel_ok = c.violation(u_try, c.wheel) <= self.params.feasibility_tol
            if relax_hard and wheel_ok:
                u = u_try
            elif wheel_ok and c.violation(u_try, hard) <= self.params.feasibility_tol:
                u = u_try
        slack = float(max(result.x[3], 0.0)) if u is not None else 0.0
        return _Attempt(u, result, slack)

    def _call(self, backend: QPBackend, q, l, u, Ax) -> QPResult:
        try:
            return backend.solve(q, l, u, Ax)
        except Exception as err:  # a solver fault must not crash the control loop
            return QPResult(None, f"solver error: {type(err).__name__}: {err}", 0, 0.0)

    def _accept(self, result: QPResult, rows: slice, tol: float) -> np.ndarray | None:
        if result.x is None or not np.all(np.isfinite(result.x)):
            return None
        u = result.x[:3] * self.robot.u_max
        if self.cons.violation(u, rows) > tol:
            result.status = f"{result.status}; rejected: constraint violated by {self.cons.violation(u, rows):.2e}"
            return None
        return u
