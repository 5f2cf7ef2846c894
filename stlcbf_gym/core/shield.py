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
and rungs 2 and 3 (one pass, :meth:`~stlcbf_gym.core.rungs.CompiledRungs.fallback`) with
little per-call glue between them, which would otherwise be most of their time.

The rungs' QPs, their compiled passes and warm starts are
:class:`~stlcbf_gym.core.rungs.CompiledRungs`, which the single filter's exact solver
climbs too (N = 1). The plain rungs start from each robot's active set of its previous
plain solve: from one step to the next the active set seldom changes, so most QPs are
solved by the check of that start alone (zero iterations), where the cold start adds
each active row in turn; a start that is not dual feasible there, or whose normals are
nearly dependent, is dropped for the cold start. The slack rungs start likewise from the
robot's last set of that rung's QP: a robot on rung 2 or 3 tends to stay there for a
stretch of steps (the paper's station: deadlines that press, a robot that must squeeze
past a person).
"""
from __future__ import annotations

import dataclasses

import numba
import numpy as np

from ..interrupts import interruptible
from ..scenario import Scenario
from ..shield import SafetyFilter, active_set, active_set3
from ..shield.active_set import MAX_ITER, SOLVED
from .barrier import BatchBarrier, _barrier, _retry, tasks_of
from .mission import BatchMission
from .robot import body_twist_batch, wheel_speeds_batch
from .rows import BatchRows, _fill_stl_rows
from .rungs import REFERENCE_FEASIBLE, CompiledRungs, _accept, _gather_qp_rows, _intervention_and_slack, _still_left
from .stall import StallMonitor, reach_goals
from .world import BatchWorld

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
        self.rungs = CompiledRungs(tpl, self.rows)
        self._has_F = np.array([task.kind == "F" for task in mission.tasks])
        self._last_v_max = np.full(self.n, np.nan)  # the previous step's limit (NaN: none yet)
        self.stall = StallMonitor(self.n, reach_goals(mission.tasks), p.stall_time, p.stall_speed, p.stall_escape,
                                  p.escape_speed, self.robot.body_radius + p.obstacle_margin)
        self.reset(np.arange(self.n))

    def reset(self, index: np.ndarray) -> None:
        """Start new episodes for robots ``index`` (k,) (their layouts already drawn)."""
        self.barrier.reset(index)
        self._last_v_max[index] = np.nan
        self.rungs.reset(index)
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
            ``solver_status`` (codes of :data:`~stlcbf_gym.core.rungs.STATUS_NAMES`), ``solver_iterations``, ``b``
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
        omega_ref = np.abs(body_twist_batch(self.robot, u_ref)[:, 2])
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
            self.rungs.fallback(left, b, escaping, np.ascontiguousarray(u_target, dtype=float), self.params, u, status,
                                iterations, ladder)

        rows = self.rows
        norm, stl = np.empty(n), np.empty(n)
        _intervention_and_slack(u, u_ref, rows.A, rows.lower, rows.stl, norm, stl)
        P_c = (self.barrier._P_c * self.mission._active).max(axis=0, initial=0)  # over active tasks (T, N)
        body = body_twist_batch(self.robot, u)  # the planar twist in the body frame: the same speed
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
                                 self.rungs.Az_wheels, self.params.tightening, self.rungs.row_scale, True, u_ref, two_Q,
                                 checked_from, Az, lo, hi, f, inside)
        return Az[:formed], lo[:formed], hi[:formed], f[:formed], inside

    def _plain(self, sub: np.ndarray, u_ref, u, status, iterations) -> np.ndarray:
        """The plain QP (rungs 0 and 1) for robots ``sub`` (k,); write accepted inputs into
        ``u`` (and ``status``, ``iterations``). Returns the robots of ``sub`` that failed.

        On the CPU one compiled pass forms, solves and checks them in blocks of robots
        that stay in cache (:meth:`CompiledRungs.plain`); on a torch device :data:`CHUNK`
        robots at a time."""
        sub = np.asarray(sub, dtype=np.int64)
        u_ref = np.ascontiguousarray(u_ref, dtype=float)
        if self.device is not None:
            return np.concatenate([self._plain_on_device(sub[i:i + CHUNK], u_ref, u, status, iterations)
                                   for i in range(0, len(sub), CHUNK)] or [sub])
        return self.rungs.plain(sub, u_ref, self.params, u, status, iterations)

    def _plain_on_device(self, sub: np.ndarray, u_ref, u, status, iterations) -> np.ndarray:
        """The plain QP for at most :data:`CHUNK` robots on the torch device (:meth:`_plain`)."""
        rows = self.rows
        Az, lo, hi, f, inside = self._qp_rows(sub, u_ref, self.template.qp._two_Q, 0)
        u[sub[inside]] = u_ref[sub[inside]]
        status[sub[inside]], iterations[sub[inside]] = REFERENCE_FEASIBLE, 0
        self.rungs.start[sub[inside]] = -1
        sub = sub[~inside]
        if not sub.size:
            return sub
        result = self._solve_on_device(self.template.qp.certifier._H, f, Az, lo, hi, self.rungs.start[sub])
        self.rungs.start[sub] = next_start(result)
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
