"""The CBF-STL safety filter for N robots at once, with the exact active-set solver.

:class:`BatchShield` does for every robot of a batch what
:class:`~stlcbf_gym.shield.SafetyFilter` does for one with ``solver="exact"``: the same
rows, the same QPs (it takes their definitions from a template ``SafetyFilter``), the same
acceptance checks and the same ladder, which each robot climbs on its own:

0. the plain QP (or ``u_ref`` itself where it satisfies the tightened rows), warm-started
   from the active set of the robot's last plain solve (below);
1. adaptive mode, robots with an active ``F`` task: ``P_c += 1``, rebuild, plain QP again;
2. robots with an active task: the STL row relaxed by a slack (dropped for the robots
   escaping a stall, :mod:`~stlcbf_gym.core.stall`);
3. the emergency QP (speed, obstacle and wall rows relaxed, STL row off); should even
   that fail, the robot brakes (``u = 0``).

Each rung is one batched solve over the robots still on the ladder, so a robot that
falls back costs the others nothing but that smaller solve; the few robots past rung 0
take rung 1 (their barrier rebuilt and STL row re-formed in one pass, the plain QP again)
and rungs 2 and 3 (one pass, :func:`_slack_ladder`) with little per-call glue between
them, which would otherwise be most of their time.

The plain rungs start from each robot's active set of its previous plain solve
(``solve_batch3``'s ``start``; none after a reset, a failed solve or ``u_ref`` taken):
from one step to the next the active set seldom changes, so most QPs are solved by the
check of that start alone (zero iterations), where the cold start adds each active row
in turn. The answer is the same (the QP's unique minimiser, to the solver's tolerance:
``solve_batch3``), only the iterations differ; a start that is not dual feasible there,
or whose normals are nearly dependent, is dropped for the cold start. The slack rungs
start likewise from the robot's active set of its last solve of that rung's QP
(``solve_batch``'s per-problem ``start``), and where there is none, or it breaks the
promise, from the slacks' bounds ``s >= 0`` (its ``fallback``), then cold: a robot on
rung 2 or 3 tends to stay there for a stretch of steps (the paper's station: deadlines
that press, a robot that must squeeze past a person). The single filter's exact solver
starts cold at every step (its slack QPs from the slacks' bounds), so
``solver_iterations`` is not compared between the two paths.
"""
from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ..interrupts import interruptible
from ..scenario import Scenario
from ..shield import SafetyFilter, active_set, active_set3
from ..shield.active_set import MAX_ITER, SOLVED
from ..shield.active_set3_numba import kernel, start_of
from ..shield.active_set_numba import kernel as general_kernel
from ..shield.backend import SlackQP
from ..shield.constraints import NO_BOUND
from .barrier import BatchBarrier, _barrier, _retry, tasks_of
from .mission import BatchMission
from .robot import wheel_speeds_batch
from .rows import BatchRows, _fill_stl_rows, robot_satisfies, robot_violation
from .stall import StallMonitor, reach_goals
from .world import BatchWorld

#: ``report["solver_status"]`` codes beyond :mod:`~stlcbf_gym.shield.active_set`'s:
#: ``u_ref`` accepted without a solve, and the brake after a failed emergency rung.
REFERENCE_FEASIBLE, BRAKE = -1, -2
STATUS_NAMES = {REFERENCE_FEASIBLE: "reference_feasible", BRAKE: "brake",
                **dict(enumerate(active_set.STATUS_NAMES))}
#: Robots a compiled rung forms and solves at a time: their rows (about 1 kB a robot,
#: 5 kB with the emergency rung's slacks) stay in cache between the forming, the solve
#: and the check.
BLOCK = 64
#: Robots per call of a plain rung on a torch device: bounds its temporaries (its rows
#: in z, the solver's outputs: about 3 kB per robot), formed per chunk rather than kept
#: for all N.
CHUNK = 16_384


class BatchShield:
    """The safety filter of N robots of one scenario.

    Args:
        scenario: the scenario (formula, places, robot, filter parameters).
        world: the robots' obstacles and zones. mission: their shared mission bookkeeping
            (the caller updates it at every sample and passes what it activated).
        mode: ``"adaptive"`` (the paper) or ``"fixed"`` (Lindemann 2018).
        device: where the plain QPs of rungs 0 and 1 are solved: None (numpy, the
            default) or a torch device (``"cpu"``, ``"cuda"``): the same solver on torch
            tensors (:func:`~stlcbf_gym.shield.active_set3.solve_batch3` is written once for
            both). The rest of the step, and the rare rungs 2 and 3 (the escape's plain QP
            among them), stay on the CPU.
    """

    def __init__(self, scenario: Scenario, world: BatchWorld, mission: BatchMission, mode: str = "adaptive",
                 device: str | None = None):
        exact = scenario.with_solver("exact")
        self.template = tpl = SafetyFilter.from_scenario(exact, mode=mode, world=world.world(0), timing=False)
        self.n, self.mode, self.dt = world.n, mode, scenario.dt
        self.device = None
        if device is not None:
            self.device, self._torch = torch_device(device)
        self.robot, self.params, self.world, self.mission = tpl.robot, tpl.params, world, mission
        p = self.params
        self.barrier = BatchBarrier(mission, mode, p.eta, p.b0, p.P_i, p.P_r, p.P_c_floor)
        c = tpl.cons
        m = scenario.map
        self.rows = BatchRows(self.n, self.robot, p.polygon_sides, c.n_obstacles, (m.x.low, m.x.high, m.y.low, m.y.high),
                              p.k_alpha, p.k_obstacle, p.k_wall, p.obstacle_margin, c.user_rows)
        self._row_scale = tpl._row_scale
        self._Az_wheels = tpl._Az[self.rows.wheel.start:]  # the fixed wheel rows in z = u / u_max
        H, L_inv, diagonal = active_set3.factor3(tpl.qp.certifier._H)  # the plain rungs' metric, factored once
        self._plain_factor = (np.ascontiguousarray(L_inv), diagonal, np.ascontiguousarray(H.reshape(-1, 3, 3)))
        self._has_F = np.array([task.kind == "F" for task in mission.tasks])
        # the slack rungs' metrics, checked and factored once (their QPs are built here, every step)
        self._slack_factors = {qp: active_set.factor(qp.certifier._H) for qp in (tpl.qp_stl_relaxed, tpl.qp_emergency)}
        # the slack rungs' warm starts: each robot's active set of its last solve of that QP
        # (N, 3 + n_s), one-sided constraints of its 2 (m + n_s): int16 where they fit (a robot's bytes count)
        self._slack_start = {qp: np.full((self.n, 3 + qp.n_s), -1,
                                         dtype=np.result_type(np.int16, np.min_scalar_type(2 * (qp.m + qp.n_s))))
                             for qp in self._slack_factors}
        self._last_v_max = np.full(self.n, np.nan)  # the previous step's limit (NaN: none yet)
        # the plain rungs' warm start: each robot's active set of its last plain solve (N, 3)
        self._start = np.full((self.n, 3), -1, dtype=np.int64)
        self.stall = StallMonitor(self.n, reach_goals(mission.tasks), p.stall_time, p.stall_speed, p.stall_escape,
                                  p.escape_speed, self.robot.body_radius + p.obstacle_margin)
        self.reset(np.arange(self.n))

    def reset(self, index: np.ndarray) -> None:
        """Start new episodes for robots ``index`` (k,) (their layouts already drawn)."""
        self.barrier.reset(index)
        self._last_v_max[index] = np.nan
        self._start[index] = -1
        for start in self._slack_start.values():
            start[index] = -1
        self.stall.reset(index)
        radii = self.world.obstacles(np.zeros(self.n))[2]
        self._keep_out2 = (self.robot.body_radius + radii + self.params.obstacle_margin) ** 2

    # ------------------------------------------------------------------ per step
    @interruptible
    def __call__(self, state: np.ndarray, t: np.ndarray, u_ref: np.ndarray,
                 activated: np.ndarray) -> tuple[np.ndarray, dict]:
        """Filter ``u_ref`` for every robot.

        Args:
            state: (N, 3) poses, m, m, rad. t: (N,) times, s. u_ref: (N, 3) wheel speeds, rad/s.
            activated: (N, T) bool, the tasks the mission activated at this sample.
        Returns:
            ``u_safe`` (N, 3) rad/s and the report, arrays with a leading N: ``ladder``,
            ``solver_status`` (codes of :data:`STATUS_NAMES`), ``solver_iterations``, ``b``
            (m), ``v_max`` (m/s), ``P_c``, ``stl_slack`` (m/s), ``intervention_norm``
            (rad/s), ``intervened``, ``u_ref``, ``u_safe``, ``stalled`` and ``escaping``
            (:mod:`~stlcbf_gym.core.stall`, as the single filter).
        """
        # float64 throughout (the compiled passes read them as given: float32 poses would
        # form rows in single precision)
        state, t = np.asarray(state, dtype=float), np.asarray(t, dtype=float)
        n, p, theta = self.n, state[:, :2], state[:, 2]
        world = self.world
        v_max = world.speed_limit(p, t, reach=world.highest_limit * self.dt,
                                  obstacle_reach=world.max_obstacle_speed * self.dt)
        self.barrier.build(activated, t, p, v_max)
        changed = ~np.isnan(self._last_v_max) & (v_max != self._last_v_max)
        if changed.any():
            self.barrier.rebuild_adaptive(changed, t, p, v_max)
        self._last_v_max = v_max.copy()  # reset() writes into it; the report keeps v_max
        omega_ref = np.abs(u_ref @ self.robot.g0[2])
        pos, vel, radii = world.obstacles(t)
        u_target = u_ref
        if self.stall.escaping.any():  # the escape's bias joins the reference (its omega is 0)
            bias = self.stall.bias(p, self.mission.active, pos, radii)
            u_target = u_ref + wheel_speeds_batch(self.robot, theta, np.column_stack([bias, np.zeros(n)]))
        escaping = self.stall.escaping.copy()
        b = self._assemble(state, t, v_max, omega_ref, pos, vel)

        u = np.zeros((n, 3))
        ladder = np.zeros(n, dtype=np.int8)
        status = np.full(n, MAX_ITER, dtype=np.int8)
        iterations = np.zeros(n, dtype=np.int64)
        left = self._plain(np.arange(n), u_target, u, status, iterations)
        if self.mode == "adaptive" and left.size:
            retry = _with_task(left, self.mission._active, self._has_F)
            if retry.size:
                barrier = self.barrier
                _retry_rows(retry, t, p, theta, v_max, omega_ref, self.dt, self.mission._active, barrier.P_c_max,
                            barrier._constants(), self.rows._G0, self.rows.k_alpha, self.rows.A, self.rows.lower, b)
                ladder[retry] = 1
                left = _still_left(n, left, retry, self._plain(retry, u_target, u, status, iterations))
        if left.size:
            tpl, rows = self.template, self.rows
            _slack_ladder(left, b, escaping, self._rows_args(), np.ascontiguousarray(u_target, dtype=float),
                          self._slack_args(tpl.qp_stl_relaxed), self._plain_args(), self._slack_args(tpl.qp_emergency),
                          rows.speed.start, rows.wheel.start, self.params.feasibility_tol, u, status, iterations, ladder)

        rows = self.rows
        norm, stl = np.empty(n), np.empty(n)
        _intervention_and_slack(u, u_ref, rows.A, rows.lower, rows.stl, norm, stl)
        P_c = (self.barrier._P_c * self.mission._active).max(axis=0, initial=0)  # over active tasks (T, N)
        body = u @ self.robot.g0[:2].T  # the planar twist in the body frame: the same speed
        stalled = self.stall.update(t, np.hypot(body[:, 0], body[:, 1]), stl, self.mission.active, p, pos, radii)
        report = {"u_ref": u_ref, "u_safe": u, "ladder": ladder, "solver_status": status, "solver_iterations": iterations,
                  "b": b, "v_max": v_max, "P_c": P_c, "stl_slack": stl, "intervention_norm": norm,
                  "intervened": norm > 1e-9 * (1.0 + self.robot.u_max), "stalled": stalled, "escaping": escaping}
        if rows.user_rows is not None:  # as the single filter's info: m/s, 0 where the user rows hold
            report["user_rows_violation"] = rows.violation(np.arange(n), u, rows.user)
        return u, report

    def _assemble(self, state, t, v_max, omega_ref, pos, vel) -> np.ndarray:
        """Barriers and rows of every robot (the rows in place): b (N,) m, db/dp, db/dt and
        the STL row's margin (the linearisation loss and the held input's arc over the
        step, per second: :func:`_stl_margin`). Returns b."""
        step = v_max * self.dt
        b, db_dp, db_dt, _, loss = self.barrier._evaluate(slice(None), t, state[:, :2], step)
        margin = np.empty(len(b))
        _stl_margin(b, loss, step, omega_ref, self.dt, margin)
        user = self.world.user
        self.rows.update(slice(None), state[:, :2], state[:, 2], b, db_dp, db_dt, v_max, pos, vel, self._keep_out2,
                         margin, *((None, None) if user is None else (user.position, user.velocity)))
        return b

    def _qp_rows(self, sub: np.ndarray, u_ref: np.ndarray, two_Q: np.ndarray, checked_from: int):
        """The tightened rows in z = u / u_max of the robots ``sub`` (k,) whose reference
        does not satisfy them from ``checked_from`` on, formed as the single filter forms
        them: A (k', m, 3), lo, hi (k', m), the linear term of their objective in z,
        f = -2 Q z_ref (k', 3) (z_ref = u_ref / u_max; u_ref (N, 3) rad/s, two_Q (3, 3)),
        and ``inside`` (k,) bool, the robots whose reference does (not formed)."""
        rows, k = self.rows, len(sub)
        Az, lo, hi, f = np.empty((k, rows.m, 3)), np.empty((k, rows.m)), np.empty((k, rows.m)), np.empty((k, 3))
        inside = np.zeros(k, dtype=bool)
        formed = _gather_qp_rows(rows.A, rows.lower, rows.upper, sub, rows.wheel.start, self.robot.u_max,
                                 self._Az_wheels, self.params.tightening, self._row_scale, True, u_ref, two_Q,
                                 checked_from, Az, lo, hi, f, inside)
        return Az[:formed], lo[:formed], hi[:formed], f[:formed], inside

    def _plain(self, sub: np.ndarray, u_ref, u, status, iterations) -> np.ndarray:
        """The plain QP (rungs 0 and 1) for robots ``sub`` (k,); write accepted inputs into
        ``u`` (and ``status``, ``iterations``). Returns the robots of ``sub`` that failed.

        On the CPU one compiled pass forms, solves and checks them in blocks of
        :data:`BLOCK` robots that stay in cache (:func:`_plain_rung`); on a torch device
        :data:`CHUNK` robots at a time."""
        sub = np.asarray(sub, dtype=np.int64)
        u_ref = np.ascontiguousarray(u_ref, dtype=float)
        if self.device is not None:
            return np.concatenate([self._plain_on_device(sub[i:i + CHUNK], u_ref, u, status, iterations)
                                   for i in range(0, len(sub), CHUNK)] or [sub])
        failed = np.empty(len(sub), dtype=bool)
        _plain_rung(self._rows_args(), sub, u_ref, 0, False, self._plain_args(), self.params.feasibility_tol, u, status,
                    iterations, failed)
        return sub[failed]

    def _rows_args(self) -> tuple:
        """The compiled rungs' rows: ``(A, lower, upper, scaled, u_max, A_fixed, tight,
        row_scale, stl)``: the rows in physical units (N, m, 3), (N, m), (N, m), the first
        fixed row (the wheels', ``A_fixed`` (m - scaled, 3) in z), u_max rad/s, the
        tightening, the rows' scales in z (m,) and the STL row's index."""
        rows = self.rows
        return (rows.A, rows.lower, rows.upper, rows.wheel.start, self.robot.u_max, self._Az_wheels,
                self.params.tightening, self._row_scale, rows.stl)

    def _plain_args(self) -> tuple:
        """The plain QP's for :func:`_plain_rung`: ``(two_Q, L_inv, diagonal, H, tol,
        max_iter, start)``: its metric factored once, the closed-form kernel's tolerance and
        iterations, and the robots' warm starts (N, 3)."""
        return (self.template.qp._two_Q, *self._plain_factor, active_set3.TOL, active_set3.max_iterations(self.rows.m),
                self._start)

    def _slack_args(self, qp: SlackQP) -> tuple:
        """A slack QP's for :func:`_slack_rung`: ``(two_Q, q_slack, S_rows, L_inv, H, tol,
        max_iter, start, slack_bounds)``: the slacks' costs (n_s,) and entries (m, n_s), the
        metric factored once (1, n_x, n_x), the general kernel's tolerance and iterations,
        the robots' warm starts (N, n_x) and the fallback start, the slacks' bounds."""
        H, L_inv = self._slack_factors[qp]
        return (qp._two_Q, qp._q[3:], qp._S_rows, L_inv[None], H[None], active_set.TOL,
                4 * (3 + qp.n_s + self.rows.m + qp.n_s), self._slack_start[qp], qp.slack_bounds)

    def _plain_on_device(self, sub: np.ndarray, u_ref, u, status, iterations) -> np.ndarray:
        """The plain QP for at most :data:`CHUNK` robots on the torch device (:meth:`_plain`)."""
        rows = self.rows
        Az, lo, hi, f, inside = self._qp_rows(sub, u_ref, self.template.qp._two_Q, 0)
        u[sub[inside]] = u_ref[sub[inside]]
        status[sub[inside]] = REFERENCE_FEASIBLE
        self._start[sub[inside]] = -1
        sub = sub[~inside]
        if not sub.size:
            return sub
        result = self._solve_on_device(self.template.qp.certifier._H, f, Az, lo, hi, self._start[sub])
        self._start[sub] = next_start(result)
        failed = np.empty(len(sub), dtype=bool)
        _accept(result.x, result.solved, result.status, result.iterations, sub, self.robot.u_max, rows.A, rows.lower,
                rows.upper, 0, np.zeros(len(sub)), self.params.feasibility_tol, u, status, iterations, failed)
        return sub[failed]

    def _solve_on_device(self, H, f, A, lo, hi, start) -> active_set.ActiveSetResult:
        """solve_batch3 on torch tensors on ``self.device`` (from ``start`` (k, 3)); the result back in numpy."""
        torch = self._torch
        H, f, A, lo, hi, start = (torch.as_tensor(np.ascontiguousarray(v), device=self.device)
                                  for v in (H, f, A, lo, hi, start))
        result = active_set3.solve_batch3(H, f, A, lo, hi, start=start)
        return active_set.ActiveSetResult(*(getattr(result, field.name).cpu().numpy()
                                            for field in dataclasses.fields(result)))


def torch_device(device):
    """``(torch.device, torch)`` for a device name (``"cpu"``, ``"cuda"``, ``"cuda:1"``) or a
    ``torch.device``; ``ValueError`` naming ``device`` for anything else, or for a CUDA
    device this machine does not have (found here, not at the first step)."""
    import os

    import torch  # only with a torch device

    # NVML's count, not the CUDA runtime's: a CUDA context made here would not survive the
    # fork of a process pool's workers (torch.cuda.is_available's note)
    os.environ.setdefault("PYTORCH_NVML_BASED_CUDA_CHECK", "1")
    if not isinstance(device, (str, torch.device)):
        raise ValueError(f"device must be None (numpy), a torch device name such as 'cpu' or 'cuda', or a "
                         f"torch.device, got {device!r:.80}")
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ValueError(f"device must be None (numpy) or a torch device such as 'cpu' or 'cuda', "
                         f"got {device!r}") from None
    if dev.type == "cuda" and not (torch.cuda.is_available() and (dev.index or 0) < torch.cuda.device_count()):
        raise ValueError(f"device {device!r}: torch sees no such CUDA device here ({torch.cuda.device_count()} "
                         f"available); use None (numpy) or 'cpu'")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be a CPU or CUDA torch device, got {device!r}")
    return dev, torch


def next_start(result: active_set.ActiveSetResult) -> np.ndarray:
    """The warm starts (k, 3) int64 a plain rung keeps from its solve ``result`` (numpy):
    each problem's active set where it was solved, none (-1) where not."""
    return np.where((result.status == SOLVED)[:, None], active_set3.start_from_active(result.active), -1)


@numba.njit(cache=True, nogil=True)
def _still_left(n: int, left: np.ndarray, tried: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """The robots (sorted indices) of ``left`` less those of ``tried`` (a subset) that did
    not fail (``failed``, a subset of ``tried``): a mask over the N robots, not set operations."""
    keep = np.zeros(n, dtype=np.bool_)
    for r in left:
        keep[r] = True
    for r in tried:
        keep[r] = False
    for r in failed:
        keep[r] = True
    return np.flatnonzero(keep)


@numba.njit(cache=True, nogil=True)
def _stl_margin(b, loss, step, omega_ref, dt, out):
    """The STL row's margin ``out`` (k,) m/s: the barrier's linearisation ``loss`` (k,) m
    and the held input's arc ``step omega_ref dt / 2`` (step (k,) m, omega_ref (k,)
    rad/s, dt s) per second of the step; 0 where b (k,) = +inf (no row)."""
    for i in range(b.shape[0]):
        out[i] = (loss[i] + step[i] * omega_ref[i] * dt / 2.0) / dt if b[i] < np.inf else 0.0


@numba.njit(cache=True, nogil=True)
def _retry_rows(retry, t, p, theta, v_max, omega_ref, dt, active, P_c_max, constants, G0, k_alpha, A, lower, b):
    """Rung 1's barrier and row of robots ``retry`` (k,) in one pass, read from the N
    robots' t (N,) s, p (N, 2) m, theta, v_max, omega_ref (N,): their ``F`` tasks' P_c
    raised and rebuilt (barrier's ``_retry``; ``constants`` its ``_constants()``), their
    barriers evaluated (into b (N,) m) and their STL rows re-formed (the rows'
    ``_fill_stl_rows`` with :func:`_stl_margin`): their other rows depend on the pose, the
    limit and the world, not on the barrier."""
    k = retry.shape[0]
    t_k, p_k, v_k = t[retry], p[retry], v_max[retry]
    _retry(retry, t_k, p_k, v_k, active, P_c_max, *constants)
    lit, members, multi, eta, gamma = constants[0], constants[1], constants[2], constants[3], constants[12]
    tasks = tasks_of(active, retry)  # after _retry: it only rebuilds, the active tasks are the same
    step = v_k * dt
    b_k, db_dp, db_dt, b_l, loss = np.empty(k), np.empty((k, 2)), np.empty(k), np.empty((k, active.shape[0])), np.empty(k)
    _barrier(lit, members, multi, eta, p_k, step, True, tasks, t_k, retry, gamma, b_k, db_dp, db_dt, b_l, loss)
    margin = np.empty(k)
    _stl_margin(b_k, loss, step, omega_ref[retry], dt, margin)
    _fill_stl_rows(retry, theta[retry], b_k, db_dp, db_dt, margin, G0, k_alpha, A, lower)
    b[retry] = b_k


@numba.njit(cache=True, nogil=True)
def _with_task(robots: np.ndarray, active: np.ndarray, tasks: np.ndarray) -> np.ndarray:
    """The robots of ``robots`` (k,) (in order) with one of the tasks of the mask ``tasks``
    (T,) active (``active`` (T, N) bool)."""
    keep = np.zeros(robots.shape[0], dtype=np.bool_)
    for i in range(robots.shape[0]):
        for task in range(tasks.shape[0]):
            if tasks[task] and active[task, robots[i]]:
                keep[i] = True
                break
    return robots[keep]


@numba.njit(cache=True, nogil=True)
def _gather_qp_rows(A, lower, upper, sub, scaled, u_max, A_fixed, tight, row_scale, check, u_ref, two_Q, checked_from,
                    Az, lo, hi, f, inside):
    """Robot ``sub[i]``'s tightened rows in z into ``Az[k], lo[k], hi[k]``, k counting the
    robots formed: rows before ``scaled`` are ``A u_max``, the rest ``A_fixed``; bounds
    ``(lower + tight) row_scale`` and ``(upper - tight) row_scale``; and its objective's
    linear term ``f[k] = -(two_Q z_ref)``, ``z_ref = u_ref[sub[i]] / u_max`` (one pass, no
    fancy-indexed copies). With ``check``, a robot whose ``u_ref[sub[i]]`` satisfies rows
    ``[checked_from, m)`` narrowed by ``tight`` is marked ``inside[i]`` and not formed.
    Returns k."""
    k = 0
    for i in range(sub.shape[0]):
        r = sub[i]
        if check and robot_satisfies(A, lower, upper, r, u_ref[r, 0], u_ref[r, 1], u_ref[r, 2], checked_from,
                                     A.shape[1], tight):
            inside[i] = True
            continue
        for j in range(scaled):
            for c in range(3):
                Az[k, j, c] = A[r, j, c] * u_max
        for j in range(scaled, A.shape[1]):
            for c in range(3):
                Az[k, j, c] = A_fixed[j - scaled, c]
        for j in range(A.shape[1]):
            lo[k, j] = (lower[r, j] + tight) * row_scale[j]
            hi[k, j] = (upper[r, j] - tight) * row_scale[j]
        z0, z1, z2 = u_ref[r, 0] / u_max, u_ref[r, 1] / u_max, u_ref[r, 2] / u_max
        for c in range(3):
            f[k, c] = -(z0 * two_Q[c, 0] + z1 * two_Q[c, 1] + z2 * two_Q[c, 2])
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _plain_rung(rows, sub, u_ref, checked_from, stl_off, qp, feasibility_tol, u, status, iterations, failed):
    """A plain rung for robots ``sub`` (k,) on the CPU: :data:`BLOCK` robots at a time,
    their tightened rows formed (``rows``: :meth:`BatchShield._rows_args`;
    :func:`_gather_qp_rows`, robots whose reference u_ref (N, 3) satisfies them from
    ``checked_from`` on taking it with status ``REFERENCE_FEASIBLE``; with ``stl_off``
    row ``stl`` unbounded), solved by the closed-form kernel (``qp``:
    :meth:`BatchShield._plain_args`: two_Q, H (1, 3, 3), L_inv its inverse Cholesky
    factor, ``diagonal``, tol, max_iter) from ``start[r]`` and checked (:func:`_accept`),
    so that a block's rows are read back from cache rather than from memory. Writes u,
    status, iterations (N, ...), ``failed`` (k,) bool and ``start`` (N, 3) int64: robot
    r's active set where it was solved (its next warm start), none (-1) where not or
    where it took ``u_ref``."""
    A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
    two_Q, L_inv, diagonal, H, tol, max_iter, start = qp
    m = A.shape[1]
    size = min(BLOCK, sub.shape[0])  # scratch for one block: no more than the robots
    Az, lo, hi, f = np.empty((size, m, 3)), np.empty((size, m)), np.empty((size, m)), np.empty((size, 3))
    x, obj, y = np.empty((size, 3)), np.empty(size), np.empty((size, m))
    block_status, block_iterations = np.empty(size, dtype=np.int8), np.empty(size, dtype=np.int64)
    active, inside, fail = np.empty((size, m), dtype=np.int8), np.empty(size, dtype=np.bool_), np.empty(size, dtype=np.bool_)
    formed_robots, own = np.empty(size, dtype=np.int64), np.zeros(size)
    block_start = np.empty((size, 3), dtype=np.int64)
    for first in range(0, sub.shape[0], BLOCK):
        block = sub[first:first + BLOCK]
        inside[:] = False
        k = _gather_qp_rows(A, lower, upper, block, scaled, u_max, A_fixed, tight, row_scale, True, u_ref, two_Q,
                            checked_from, Az, lo, hi, f, inside)
        j = 0
        for i in range(block.shape[0]):
            r = block[i]
            if inside[i]:
                u[r, 0], u[r, 1], u[r, 2] = u_ref[r, 0], u_ref[r, 1], u_ref[r, 2]
                status[r] = REFERENCE_FEASIBLE
                start[r, 0], start[r, 1], start[r, 2] = -1, -1, -1
            else:
                formed_robots[j] = r
                block_start[j] = start[r]
                j += 1
        if k == 0:
            failed[first:first + block.shape[0]] = False
            continue
        if stl_off:
            lo[:k, stl] = -NO_BOUND
        x[:k] = np.nan
        block_status[:k] = MAX_ITER
        block_iterations[:k] = 0
        y[:k] = 0.0
        active[:k] = 0
        kernel(L_inv, diagonal, H, f[:k], Az[:k], lo[:k], hi[:k], tol, max_iter, block_start[:k], x[:k],
               block_status[:k], block_iterations[:k], obj[:k], y[:k], active[:k])
        _accept(x[:k], block_status[:k] == SOLVED, block_status[:k], block_iterations[:k], formed_robots[:k], u_max,
                A, lower, upper, checked_from, own[:k], feasibility_tol, u, status, iterations, fail[:k])
        start_of(active[:k], block_start[:k])
        for j in range(k):
            for c in range(3):
                start[formed_robots[j], c] = block_start[j, c] if block_status[j] == SOLVED else -1
        j = 0
        for i in range(block.shape[0]):
            if inside[i]:
                failed[first + i] = False
            else:
                failed[first + i] = fail[j]
                j += 1


@numba.njit(cache=True, nogil=True)
def _slack_rung(rows, sub, u_ref, checked_from, stl_off, qp, feasibility_tol, u, status, iterations, failed):
    """A slack rung for robots ``sub`` (k,): :data:`BLOCK` robots at a time, their
    tightened rows in z formed (``rows``: :meth:`BatchShield._rows_args`;
    :func:`_gather_qp_rows`; with ``stl_off`` row ``stl`` unbounded), extended by the
    slacks (``qp``: :meth:`BatchShield._slack_args`; :func:`_with_slacks`: S_rows (m,
    n_s), their linear costs ``q_slack`` (n_s,)), solved by the general active-set kernel
    (H, L_inv (1, n_x, n_x): the metric and its inverse Cholesky factor; tol, max_iter;
    from ``start[r]`` (N, n_x) ints, robot r's active set of its last solve of this QP,
    -1 for none, else from the slacks' bounds ``slack_bounds`` (n_s,) active,
    ``SlackQP.slack_bounds``) and checked from ``checked_from`` on against the rows and
    the rung's own slack rows (:func:`_slack_row_violation`, :func:`_accept`). Writes u,
    status, iterations (N, ...), ``failed`` (k,) bool and ``start``: robot r's active set
    where it was solved, none (-1) where not."""
    A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
    two_Q, q_slack, S_rows, L_inv, H, tol, max_iter, start, slack_bounds = qp
    m, n_s = A.shape[1], S_rows.shape[1]
    n_x, m_x = 3 + n_s, m + n_s
    size = min(BLOCK, sub.shape[0])  # scratch for one block: no more than the robots
    Az, lo, hi, f = np.empty((size, m, 3)), np.empty((size, m)), np.empty((size, m)), np.empty((size, 3))
    A_x, lo_x, hi_x, f_x = np.empty((size, m_x, n_x)), np.empty((size, m_x)), np.empty((size, m_x)), np.empty((size, n_x))
    x, obj, y = np.empty((size, n_x)), np.empty(size), np.empty((size, m_x))
    block_status, block_iterations = np.empty(size, dtype=np.int8), np.empty(size, dtype=np.int64)
    active, inside = np.empty((size, m_x), dtype=np.int8), np.zeros(size, dtype=np.bool_)
    x_checked, own = np.empty((size, n_x)), np.empty(size)
    block_start = np.empty((size, n_x), dtype=np.int64)
    for first in range(0, sub.shape[0], BLOCK):
        block = sub[first:first + BLOCK]
        k = _gather_qp_rows(A, lower, upper, block, scaled, u_max, A_fixed, tight, row_scale, False, u_ref, two_Q,
                            checked_from, Az, lo, hi, f, inside)
        if stl_off:
            lo[:k, stl] = -NO_BOUND
        _with_slacks(Az[:k], lo[:k], hi[:k], S_rows, A_x[:k], lo_x[:k], hi_x[:k])
        for i in range(k):
            f_x[i, :3] = f[i]
            f_x[i, 3:] = q_slack
            block_start[i] = start[block[i]]
        x[:k] = np.nan
        block_status[:k] = MAX_ITER
        block_iterations[:k] = 0
        y[:k] = np.nan
        active[:k] = 0
        general_kernel(L_inv, H, f_x[:k], A_x[:k], lo_x[:k], hi_x[:k], tol, max_iter, block_start[:k], slack_bounds,
                       x[:k], block_status[:k], block_iterations[:k], obj[:k], y[:k], active[:k])
        for i in range(k):  # the candidate the slack rows are checked at: 0 unless solved and finite
            usable = block_status[i] == SOLVED
            for c in range(n_x):
                usable = usable and math.isfinite(x[i, c])
            for c in range(n_x):
                x_checked[i, c] = x[i, c] if usable else 0.0
        _slack_row_violation(Az[:k], lo[:k], hi[:k], S_rows, x_checked[:k], tight, row_scale, own[:k])
        _accept(x[:k], block_status[:k] == SOLVED, block_status[:k], block_iterations[:k], block, u_max, A, lower,
                upper, checked_from, own[:k], feasibility_tol, u, status, iterations, failed[first:first + k])
        start_of(active[:k], block_start[:k])  # all -1 where not solved: its active is 0
        for i in range(k):
            start[block[i]] = block_start[i]


@numba.njit(cache=True, nogil=True)
def _slack_ladder(left, b, escaping, rows, u_ref, relaxed, plain, emergency, hard, wheels, feasibility_tol, u, status,
                  iterations, ladder):
    """Rungs 2 and 3 and the brake for the robots ``left`` (k,) that the plain rungs
    failed, in one pass (their few robots a step would otherwise spend most of their time
    between the rungs): rung 2 for those with an STL row (b (N,) finite): the STL-relaxed
    QP (``relaxed``: :meth:`BatchShield._slack_args`), or for those ``escaping`` (N,) a
    stall the plain QP with the STL row off (``plain``), the rows from ``hard`` on kept;
    rung 3 for the rest, the emergency QP (``emergency``; rows from ``wheels`` on, the STL
    row off); the brake (u = 0, status ``BRAKE``) where that fails too. ``rows`` as
    :func:`_plain_rung`'s; writes u, status, iterations and ``ladder`` (N,)."""
    n = u.shape[0]
    relax = left[np.isfinite(b[left])]
    if relax.size:
        ladder[relax] = 2
        out = escaping[relax]  # the escape: the STL row off, the hard rows kept
        relaxed_robots, escaping_robots = relax[~out], relax[out]
        failed_relaxed = np.zeros(relaxed_robots.shape[0], dtype=np.bool_)
        failed_escaping = np.zeros(escaping_robots.shape[0], dtype=np.bool_)
        if relaxed_robots.size:
            _slack_rung(rows, relaxed_robots, u_ref, hard, False, relaxed, feasibility_tol, u, status, iterations,
                        failed_relaxed)
        if escaping_robots.size:
            _plain_rung(rows, escaping_robots, u_ref, hard, True, plain, feasibility_tol, u, status, iterations,
                        failed_escaping)
        left = _still_left(n, left, relax, np.concatenate((relaxed_robots[failed_relaxed],
                                                           escaping_robots[failed_escaping])))
    if left.size:
        ladder[left] = 3
        failed = np.zeros(left.shape[0], dtype=np.bool_)
        _slack_rung(rows, left, u_ref, wheels, True, emergency, feasibility_tol, u, status, iterations, failed)
        for i in range(left.shape[0]):
            if failed[i]:
                u[left[i], 0], u[left[i], 1], u[left[i], 2] = 0.0, 0.0, 0.0
                status[left[i]] = BRAKE


@numba.njit(cache=True, nogil=True)
def _accept(x, solved, result_status, result_iterations, sub, u_max, A, lower, upper, checked_from, own, tol,
            u, status, iterations, failed):
    """A rung's acceptance check for robots ``sub`` (k,): robot ``sub[i]``'s candidate
    ``u = z u_max`` (z = x[i, :3]; 0 unless solved with x[i] (k, n_x) finite) is accepted
    if its largest violation of its rows from ``checked_from`` on (``robot_violation``),
    or ``own[i]`` (the slack rows', m/s; 0 for a plain rung) if larger, is at most
    ``tol``: then written into ``u[sub[i]]``. ``status``, ``iterations`` take the
    solver's; ``failed[i]`` marks the others."""
    m = A.shape[1]
    for i in range(sub.shape[0]):
        r = sub[i]
        ok = solved[i]
        for c in range(x.shape[1]):
            ok = ok and math.isfinite(x[i, c])
        u0 = x[i, 0] * u_max if ok else 0.0
        u1 = x[i, 1] * u_max if ok else 0.0
        u2 = x[i, 2] * u_max if ok else 0.0
        worst = robot_violation(A, lower, upper, r, u0, u1, u2, checked_from, m, 0.0)
        if own[i] > worst or own[i] != own[i]:
            worst = own[i]
        ok = ok and worst <= tol
        if ok:
            u[r, 0], u[r, 1], u[r, 2] = u0, u1, u2
        status[r], iterations[r] = result_status[i], result_iterations[i]
        failed[i] = not ok


@numba.njit(cache=True, nogil=True)
def _with_slacks(Az, lo, hi, S_rows, A, lo_full, hi_full):
    """A slack rung's QP rows in x = [z, s] from the rows in z of k robots, Az (k, m, 3),
    lo, hi (k, m), and the slacks' entries S_rows (m, n_s): ``A = [Az S_rows; 0 I]``
    (k, m + n_s, 3 + n_s), ``lo_full = [lo; 0]``, ``hi_full = [hi; NO_BOUND]`` (s >= 0)."""
    k, m, n_s = Az.shape[0], Az.shape[1], S_rows.shape[1]
    for i in range(k):
        for j in range(m):
            for c in range(3):
                A[i, j, c] = Az[i, j, c]
            for c in range(n_s):
                A[i, j, 3 + c] = S_rows[j, c]
            lo_full[i, j], hi_full[i, j] = lo[i, j], hi[i, j]
        for j in range(n_s):
            for c in range(3 + n_s):
                A[i, m + j, c] = 1.0 if c == 3 + j else 0.0
            lo_full[i, m + j], hi_full[i, m + j] = 0.0, NO_BOUND


@numba.njit(cache=True, nogil=True)
def _slack_row_violation(Az, lo, hi, S_rows, x, tight, row_scale, out):
    """``out[i]``: the largest violation (>= 0, in the rows' physical units) by x[i] = [z, s]
    of robot i's own slack rows ``lo <= Az z + S_rows s <= hi`` widened back by the
    tightening (``tight row_scale`` on each side), and of ``s >= 0`` through the rows the
    slacks enter, each row divided by its ``row_scale``. Az (k, m, 3), lo, hi (k, m),
    S_rows (m, n_s), x (k, 3 + n_s)."""
    k, m, n_s = Az.shape[0], Az.shape[1], S_rows.shape[1]
    for i in range(k):
        worst = 0.0
        for j in range(m):
            row = Az[i, j, 0] * x[i, 0] + Az[i, j, 1] * x[i, 1] + Az[i, j, 2] * x[i, 2]
            negative = 0.0
            for c in range(n_s):
                row += S_rows[j, c] * x[i, 3 + c]
                negative += abs(S_rows[j, c]) * max(-x[i, 3 + c], 0.0)
            widen = tight * row_scale[j]
            own = max(lo[i, j] - widen - row, row - hi[i, j] - widen, negative, 0.0) / row_scale[j]
            if own > worst or own != own:
                worst = own
        out[i] = worst


@numba.njit(cache=True, nogil=True)
def _intervention_and_slack(u, u_ref, A, lower, stl, norm, slack):
    """Per robot: ``norm = |u - u_ref|`` (rad/s) and the STL row's slack ``slack =
    max(0, lower[stl] - A[stl] u)`` (m/s; NaN where it is) of u, u_ref (N, 3) rad/s."""
    for r in range(u.shape[0]):
        d0, d1, d2 = u[r, 0] - u_ref[r, 0], u[r, 1] - u_ref[r, 1], u[r, 2] - u_ref[r, 2]
        norm[r] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        short = lower[r, stl] - (A[r, stl, 0] * u[r, 0] + A[r, stl, 1] * u[r, 1] + A[r, stl, 2] * u[r, 2])
        slack[r] = short if (short > 0.0 or short != short) else 0.0
