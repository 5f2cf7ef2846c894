"""Time-varying STL barrier ``b(x, t)`` of N robots: Lindemann's construction, smooth
minimum, switching, and the paper's adaptive deadline (METHOD.md §3-4), over arrays, one
``gamma`` per robot and task. The single robot's :class:`~stlcbf_gym.barrier.STLBarrier`
is this with N = 1.

Per robot ``i`` and task ``l``: ``b_il(t) = h_l(p_i) - gamma_il(t)``, ``gamma_il`` linear from
``gamma_0`` at the (re)build time ``t_k`` to ``gamma_inf`` at ``t*``, constant after.

* ``gamma_0 = min(h_l(p(t_k)) - b0, gamma_inf)``: ``b_l = b0 > 0`` right after a build
  (the clamp keeps ``gamma`` non-decreasing when the robot is already deep inside).
* ``gamma_inf = 0.5 h_opt`` (inside ``(max(r, gamma_0), h_opt)`` with ``r = 0.25 h_opt``);
  for a task whose ``h_opt`` is unbounded (only ``dist >= c`` literals) we choose
  ``gamma_inf = 0.2 b0`` (0.1 m by default): a small robustness margin.
* ``t*``: in ``fixed`` mode (Lindemann 2018) ``t* = b`` for ``F``, ``t* = a`` for ``G``,
  built once at activation. In ``adaptive`` mode (the paper's Step 2) an ``F`` task gets
  ``t*_new = t_k + Delta s / ((P_i - P_r P_c) v_max(t_k))``, capped at ``b`` (then the
  task is marked *at risk*), and is rebuilt when activated, when ``v_max`` changes and
  after an infeasible QP (``P_c += 1`` first, keeping ``P_i - P_r P_c >= P_c_floor``).
  ``P_c`` is kept per task: it is 0 when the task is activated (it counts only while
  the task is active, and :meth:`BatchBarrier.reset` clears it; METHOD.md is silent; a
  failure on one leg should not slow every later leg). ``G`` tasks keep the
  fixed construction in both modes (the paper adapts the eventually operator).
* Composite: ``b = -(1/eta) ln sum_l exp(-eta b_l)`` over the robot's active tasks
  (``o_l = 1``; +inf with none); it is a lower bound of ``min_l b_l``. Inactive tasks
  carry ``b_il = +inf`` in ``b_tasks``: their term of the smooth minimum is 0.

Gradients are analytic: ``db/dp = sum_l w_l dh_l/dp`` with ``w = softmax(-eta b_l)``,
``db/dtheta = 0`` and ``db/dt = -sum_l w_l gamma_l'(t)``.

The state is stored task-major (T, N), like :class:`~stlcbf_gym.core.mission.BatchMission`'s;
the attributes are (N, T) views. Every method takes the tasks it works on as a mask, or
the mission's active ones.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .mission import BatchMission, _remaining_tasks, _smooth_tasks, robot_mask, select

#: The barrier's modes: ``"adaptive"`` (the paper's deadline ``t*`` rebuilt as the robot
#: goes) and ``"fixed"`` (Lindemann 2018: ``t* = b``, never rebuilt). The first is the default.
MODES = ("adaptive", "fixed")


class BatchBarrier:
    """Builds and evaluates ``b(x, t)`` of N robots over the active tasks of a :class:`BatchMission`.

    Args:
        mission: the robots' missions (its ``active`` decides ``o_l``).
        mode: ``"adaptive"`` or ``"fixed"``. eta: smooth-minimum sharpness, 1/m. b0: build
            margin, m. P_i, P_r, P_c_floor: the adaptive deadline's percentages.

    Attributes (N, T), per robot and task, as the last build left them (times s, values m):
        t_k, t_star, gamma_0, gamma_inf, slope (``gamma'`` before ``t*``, m/s), at_risk,
        P_c (int; 0 after reset, kept by rebuilds).
    """

    #: the float fields, in the order of ``_gamma``'s leading axis
    _GAMMA = ("t_k", "t_star", "gamma_0", "gamma_inf", "slope")

    def __init__(self, mission: BatchMission, mode: str, eta: float, b0: float, P_i: float, P_r: float,
                 P_c_floor: float):
        if mode not in MODES:
            raise ValueError(f"mode must be {' or '.join(map(repr, MODES))}, got {mode!r}")
        self.P_c_max = int(np.floor((P_i - P_c_floor) / P_r + 1e-9))  # P_i - P_r P_c >= P_c_floor
        self.mission, self.mode, self.eta, self.b0 = mission, mode, float(eta), float(b0)
        self.P_i, self.P_r = P_i, P_r
        tasks = mission.tasks
        h_opt = np.array([task.literals.h_opt for task in tasks])
        self._gamma_inf = np.where(np.isfinite(h_opt), 0.5 * h_opt, 0.2 * self.b0)  # (T,)
        self._is_F = np.array([task.kind == "F" for task in tasks])[:, None]  # (T, 1)
        self._a = np.array([task.a for task in tasks], dtype=float)
        self._b = np.array([task.b for task in tasks], dtype=float)
        T, N = mission.T, mission.n
        self._gamma = np.zeros((len(self._GAMMA), T, N))  # the state, task-major
        self._at_risk = np.zeros((T, N), dtype=bool)
        self._P_c = np.zeros((T, N), dtype=np.int64)
        self._all = np.arange(N)

    t_k = property(lambda self: self._gamma[0].T)
    t_star = property(lambda self: self._gamma[1].T)
    gamma_0 = property(lambda self: self._gamma[2].T)
    gamma_inf = property(lambda self: self._gamma[3].T)
    slope = property(lambda self: self._gamma[4].T)
    at_risk = property(lambda self: self._at_risk.T)
    P_c = property(lambda self: self._P_c.T)

    def reset(self, index) -> None:
        """Forget the barriers of robots ``index`` (int array (k,), bool mask (N,) or slice)."""
        self._gamma[:, :, index] = 0.0
        self._at_risk[:, index] = False
        self._P_c[:, index] = 0

    def build(self, tasks: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """(Re)build the ``gamma`` of the tasks of the mask (N, T) at times t (N,) s from
        positions p (N, 2) m with speed limits v_max (N,) m/s (the module docstring's rules;
        a rebuild keeps the task's ``P_c``)."""
        mission = self.mission
        tasks = np.asarray(tasks)
        if tasks.shape != (mission.n, mission.T) or tasks.dtype != bool:
            raise ValueError(f"tasks must be a bool mask of shape (N, T) = {(mission.n, mission.T)}, got {tasks.dtype} "
                             f"array of shape {tasks.shape}")
        if not tasks.any():  # most steps activate nothing (a flat test; any over axis 1 is slower)
            return
        rows = np.flatnonzero(tasks.any(axis=1))
        _, t, p, v_max = select(mission.n, None, t=t, p=p, v_max=v_max)
        self._build(rows, tasks[rows].T, t[rows], p[rows], v_max[rows])

    def _build(self, rows: np.ndarray, sel: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """:meth:`build` of tasks ``sel`` (T, k) of robots ``rows`` (k,) int, unchecked: t (k,)
        s, p (k, 2) m, v_max (k,) m/s."""
        _rebuild(rows, np.ascontiguousarray(sel), np.ascontiguousarray(t, dtype=float),
                 np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(v_max, dtype=float), *self._constants())

    def _constants(self) -> tuple:
        """:func:`_rebuild`'s arguments after v_max: the mission's literals and this barrier's rules and state."""
        mission = self.mission
        return (mission._lit, mission._members, mission._multi, mission.eta, self.mode == "adaptive", self._is_F[:, 0],
                self._a, self._b, self._gamma_inf, self.b0, self.P_i, self.P_r, self._gamma, self._at_risk, self._P_c)

    def rebuild_adaptive(self, robots: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """Rebuild every active ``F`` task of the robots of the bool mask (N,) (adaptive mode
        only; no-op in fixed mode). t (N,) s, p (N, 2) m, v_max (N,) m/s."""
        if self.mode == "adaptive":
            self.build(self.adaptive_tasks(self.mission._active & robot_mask(self.mission.n, robots)).T, t, p, v_max)

    def adaptive_tasks(self, tasks: np.ndarray) -> np.ndarray:
        """The tasks of the mask (T, k) that :meth:`rebuild_adaptive` rebuilds: its ``F``
        tasks in adaptive mode, none in fixed mode."""
        return tasks & self._is_F if self.mode == "adaptive" else np.zeros_like(tasks)

    def increment_counter(self, robots: np.ndarray) -> None:
        """P_c += 1 for every active ``F`` task of the robots of the bool mask (N,), unless
        that would cross the floor."""
        rows = np.flatnonzero(robot_mask(self.mission.n, robots))
        self._increment(rows, self.mission._active[:, rows])

    def _increment(self, rows: np.ndarray, tasks: np.ndarray) -> None:
        """:meth:`increment_counter` of the ``F`` tasks of the mask (T, k) of robots ``rows``
        (k,) int."""
        _increment(rows, np.ascontiguousarray(tasks), self._is_F[:, 0], self.P_c_max, self._P_c)

    def evaluate(self, t: np.ndarray, p: np.ndarray, robots: np.ndarray | None = None):
        """Composite barrier at (p (N, 2) m, t (N,) s) of all robots, or of those of the bool
        mask (N,) (k of them, in index order).

        Returns:
            b (k,) m (+inf with no active task), db/dp (k, 2), db/dt (k,) m/s and the
            per-task b_l (k, T) m (+inf for inactive tasks).
        """
        rows, t, p = select(self.mission.n, robots, t=t, p=p)
        return self._evaluate(rows, t, p, None)[:4]

    def linearisation_loss(self, t: np.ndarray, p: np.ndarray, step: np.ndarray,
                           robots: np.ndarray | None = None) -> np.ndarray:
        """How far ``b`` can fall below its linear prediction over one step that moves each
        robot at most step (N,) m, at (p (N, 2) m, t (N,) s): (k,) m for all robots or those
        of the bool mask (N,): the weighted losses of the tasks' predicates plus the smooth
        minimum's own bend (``gamma`` is concave in t, which only helps). With one task and
        one literal this is a bound; the smooth minimum's part is a first-order estimate
        (weights of the current point, spatial gradients only), accurate while
        ``eta * step`` is small (:func:`~stlcbf_gym.core.mission._smooth_tasks` gives the
        tasks' losses)."""
        return self.evaluate_with_loss(t, p, step, robots)[4]

    def evaluate_with_loss(self, t: np.ndarray, p: np.ndarray, step: np.ndarray,
                           robots: np.ndarray | None = None):
        """:meth:`evaluate` and :meth:`linearisation_loss` at once (the literals evaluated
        once): b, db/dp, db/dt, b_tasks, loss."""
        rows, t, p, step = select(self.mission.n, robots, t=t, p=p, step=step)
        return self._evaluate(rows, t, p, step)

    def _evaluate(self, rows, t, p, step, tasks=None):
        """Smooth minimum over the active tasks (or the mask ``tasks`` (T, k)) of robots
        ``rows`` (a slice of all, or k indices), at t (k,) s and p (k, 2) m, unchecked; the
        linearisation loss too if ``step`` (k,) m is given (else None). One compiled pass
        (:func:`_barrier`)."""
        mission = self.mission
        index = self._all if isinstance(rows, slice) else rows
        k = len(index)
        active = mission._active[:, rows] if tasks is None else tasks
        b, db_dp, db_dt, b_l, loss = np.empty(k), np.empty((k, 2)), np.empty(k), np.empty((k, mission.T)), np.empty(k)
        _barrier(mission._lit, mission._members, mission._multi, self.eta, np.ascontiguousarray(p),
                 np.zeros(k) if step is None else np.ascontiguousarray(step), step is not None, active,
                 np.ascontiguousarray(t), index, self._gamma, b, db_dp, db_dt, b_l, loss)
        return b, db_dp, db_dt, b_l, None if step is None else loss


@numba.njit(cache=True, nogil=True)
def _increment(rows, tasks, is_F, P_c_max, P_c):
    """``P_c += 1`` (P_c (T, N) int) for the ``F`` tasks (is_F (T,)) of the mask ``tasks``
    (T, k) of robots ``rows`` (k,) below ``P_c_max``: the one ``P_c`` rule."""
    for i in range(rows.shape[0]):
        for l in range(tasks.shape[0]):
            if tasks[l, i] and is_F[l] and P_c[l, rows[i]] < P_c_max:
                P_c[l, rows[i]] += 1


@numba.njit(cache=True, nogil=True)
def _rebuild(rows, sel, t, p, v_max, lit, members, multi, eta, adaptive, is_F, a, b, gamma_inf, b0, P_i, P_r, gamma,
             at_risk, P_c):
    """:meth:`BatchBarrier.build` of the tasks ``sel`` (T, k) of robots ``rows`` (k,) at t
    (k,) s, p (k, 2) m, v_max (k,) m/s: their smooth h (and, adaptive, remaining distance:
    the mission's literals ``lit``, ``members``, ``multi``, ``eta``) into :func:`_build`."""
    k = rows.shape[0]
    smooth = np.empty((4, sel.shape[0], k))
    _smooth_tasks(lit, members, multi, eta, p, np.zeros(k), False, sel, True, smooth)
    remaining = np.empty((sel.shape[0], k))
    if adaptive:
        _remaining_tasks(lit, members, p, remaining)
    _build(rows, sel, t, smooth[0], remaining, v_max, is_F, a, b, gamma_inf, b0, P_i, P_r, adaptive, gamma, at_risk,
           P_c)


@numba.njit(cache=True, nogil=True)
def tasks_of(active, rows):
    """``active[:, rows]``: the mask (T, k) of the tasks (T, N) of robots ``rows`` (k,)."""
    tasks = np.empty((active.shape[0], rows.shape[0]), dtype=np.bool_)
    for i in range(rows.shape[0]):
        for l in range(active.shape[0]):
            tasks[l, i] = active[l, rows[i]]
    return tasks


@numba.njit(cache=True, nogil=True)
def _retry(rows, t, p, v_max, active, P_c_max, lit, members, multi, eta, adaptive, is_F, a, b, gamma_inf, b0, P_i,
           P_r, gamma, at_risk, P_c):
    """The ladder's rung 1 for robots ``rows`` (k,) at t (k,) s, p (k, 2) m, v_max (k,) m/s:
    their active tasks (``active`` (T, N)) get :func:`_increment`, then (adaptive mode)
    their ``F`` tasks :func:`_rebuild` (:meth:`BatchBarrier.increment_counter` then
    :meth:`BatchBarrier.rebuild_adaptive`); the arguments after P_c_max are
    :meth:`BatchBarrier._constants`."""
    tasks = tasks_of(active, rows)
    _increment(rows, tasks, is_F, P_c_max, P_c)
    if adaptive:
        for i in range(rows.shape[0]):
            for l in range(active.shape[0]):
                tasks[l, i] = tasks[l, i] and is_F[l]
        _rebuild(rows, tasks, t, p, v_max, lit, members, multi, eta, adaptive, is_F, a, b, gamma_inf, b0, P_i, P_r,
                 gamma, at_risk, P_c)


@numba.njit(cache=True, nogil=True)
def _build(rows, sel, t, h, remaining, v_max, is_F, a, b, gamma_inf, b0, P_i, P_r, adaptive, gamma, at_risk, P_c):
    """(Re)build task l of robot ``rows[i]`` where ``sel[l, i]`` (T, k), from its time
    t[i] s, smooth ``h`` (T, k) m, remaining distance (T, k) m (adaptive mode) and speed
    limit v_max[i] m/s, into the state ``gamma`` (5, T, N) (t_k, t*, gamma_0, gamma_inf,
    slope), at_risk and P_c (T, N) (the module docstring): ``gamma_0 = min(h - b0,
    gamma_inf)``; ``t*`` of an F task ``b`` (fixed) or ``t + remaining / ((P_i - P_r P_c)
    v_max)``, capped at ``b`` (then ``at_risk``), of a G task ``max(a, t)``; ``slope =
    (gamma_inf - gamma_0) / (t* - t)`` (0 unless t* > t). is_F, a, b, gamma_inf (T,)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        for l in range(sel.shape[0]):
            if not sel[l, i]:
                continue
            low = h[l, i] - b0
            g0 = low if (low < gamma_inf[l] or low != low) else gamma_inf[l]  # np.minimum
            risk = False
            if not is_F[l]:
                ts = a[l] if a[l] >= t[i] else t[i]
            elif adaptive:
                ts = t[i] + remaining[l, i] / ((P_i - P_r * P_c[l, r]) * v_max[i])
                risk = ts > b[l]
                if risk:
                    ts = b[l]
            else:
                ts = b[l]
            span = ts - t[i]
            gamma[0, l, r], gamma[1, l, r], gamma[2, l, r], gamma[3, l, r] = t[i], ts, g0, gamma_inf[l]
            gamma[4, l, r] = (gamma_inf[l] - g0) / span if span > 0.0 else 0.0
            at_risk[l, r] = risk


@numba.njit(cache=True, nogil=True)
def _barrier(lit, members, multi, eta, p, step, with_loss, active, t, rows, gamma, b, db_dp, db_dt, b_l, loss):
    """The composite barrier of robots ``rows`` (k,) (into N) at p (k, 2) m, t (k,) s: each
    task's smooth ``h`` (:func:`~stlcbf_gym.core.mission._smooth_tasks` of the tasks of
    ``active`` (T, k), the mission's literals ``lit``, ``members``, ``multi``), then
    :func:`_composite` with the robots' state ``gamma`` (5, T, N)."""
    smooth = np.empty((4, members.shape[1], p.shape[0]))
    _smooth_tasks(lit, members, multi, eta, p, step, with_loss, active, True, smooth)
    _composite(smooth, active, t, rows, gamma, eta, step, b, db_dp, db_dt, b_l, loss)


@numba.njit(cache=True, nogil=True)
def _composite(smooth, active, t, rows, gamma, eta, step, b, db_dp, db_dt, b_l, loss):
    """Robot r's composite barrier over its active tasks, from the tasks' smooth h, dh/dx,
    dh/dy and losses ``smooth`` (4, T, k) and the gamma state of robot ``rows[r]`` in
    ``gamma`` (5, T, N), at its time t[r] s: ``b_l = h_l - gamma_l(t)`` (+inf inactive)
    into b_l (k, T); the smooth minimum (sharpness eta, 1/m) into b (k,) m (+inf with no
    active task), its gradient db_dp (k, 2), db_dt (k,) m/s; and the linearisation loss
    (k,) m for moves of at most step (k,) m: the weighted task losses plus, with two or
    more active tasks, ``eta step^2 spread / 2`` (``spread`` the weighted variance of the
    gradients)."""
    h, gx, gy, losses = smooth[0], smooth[1], smooth[2], smooth[3]
    T, k = h.shape
    w = np.empty(T)
    for r in range(k):
        n = rows[r]
        low, several = np.inf, 0
        for l in range(T):
            if active[l, r]:
                before = t[r] < gamma[1, l, n]
                g = gamma[2, l, n] + gamma[4, l, n] * (t[r] - gamma[0, l, n]) if before else gamma[3, l, n]
                b_l[r, l] = h[l, r] - g
                several += 1
            else:
                b_l[r, l] = np.inf
            low = b_l[r, l] if b_l[r, l] < low else low
        some = math.isfinite(low)
        total = 0.0
        for l in range(T):  # an inactive task's weight exp(-inf) is 0
            w[l] = math.exp(-eta * (b_l[r, l] - (low if some else 0.0))) if b_l[r, l] < np.inf else 0.0
            total += w[l]
        if not some:
            total = 1.0
        g0 = g1 = dt = spread = lost = 0.0
        for l in range(T):
            weight = w[l] / total
            g0 += weight * gx[l, r]
            g1 += weight * gy[l, r]
            dt += weight * (gamma[4, l, n] if t[r] < gamma[1, l, n] else 0.0)
            spread += weight * (gx[l, r] * gx[l, r] + gy[l, r] * gy[l, r])
            lost += weight * losses[l, r]
        b[r] = low - math.log(total) / eta if some else np.inf
        db_dp[r, 0], db_dp[r, 1], db_dt[r] = g0, g1, -dt
        spread -= g0 * g0 + g1 * g1
        bend = eta * step[r] * step[r] * max(spread, 0.0) / 2.0 if several >= 2 else 0.0
        loss[r] = lost + bend
