"""Time-varying STL barrier of N robots: :class:`~stlcbf_gym.barrier.STLBarrier`'s construction
(METHOD.md §3-4) over arrays, one ``gamma`` per robot and task.

Per robot ``i`` and task ``l``: ``b_il(t) = h_l(p_i) - gamma_il(t)``, ``gamma_il`` linear from
``gamma_0`` at the (re)build time ``t_k`` to ``gamma_inf`` at ``t*``, constant after; the
composite ``b_i`` is the smooth minimum over the robot's active tasks (+inf with none).
Inactive tasks carry ``b_il = +inf`` in ``b_tasks``: their term of the smooth minimum is 0.
The state is stored task-major (T, N), like :class:`~stlcbf_gym.core.mission.BatchMission`'s;
the attributes are (N, T) views.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..barrier import STLBarrier
from .mission import BatchMission, robot_mask, select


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

    _FIELDS = ("t_k", "t_star", "gamma_0", "gamma_inf", "slope", "at_risk", "P_c")

    def __init__(self, mission: BatchMission, mode: str, eta: float, b0: float, P_i: float, P_r: float,
                 P_c_floor: float):
        self.P_c_max = STLBarrier(mode, eta, b0, P_i, P_r, P_c_floor).P_c_max  # also checks the mode
        self.mission, self.mode, self.eta, self.b0 = mission, mode, float(eta), float(b0)
        self.P_i, self.P_r = P_i, P_r
        tasks = mission.tasks
        h_opt = np.array([task.literals.h_opt for task in tasks])
        self._gamma_inf = np.where(np.isfinite(h_opt), 0.5 * h_opt, 0.2 * self.b0)[:, None]  # (T, 1)
        self._is_F = np.array([task.kind == "F" for task in tasks])[:, None]
        self._a = np.array([task.a for task in tasks])[:, None]
        self._b = np.array([task.b for task in tasks])[:, None]
        shape = (mission.T, mission.n)
        self._state = {name: np.zeros(shape, dtype=bool if name == "at_risk" else np.int64 if name == "P_c" else float)
                       for name in self._FIELDS}

    t_k = property(lambda self: self._state["t_k"].T)
    t_star = property(lambda self: self._state["t_star"].T)
    gamma_0 = property(lambda self: self._state["gamma_0"].T)
    gamma_inf = property(lambda self: self._state["gamma_inf"].T)
    slope = property(lambda self: self._state["slope"].T)
    at_risk = property(lambda self: self._state["at_risk"].T)
    P_c = property(lambda self: self._state["P_c"].T)

    def reset(self, index) -> None:
        """Forget the barriers of robots ``index`` (int array (k,), bool mask (N,) or slice)."""
        for field in self._state.values():
            field[:, index] = 0

    def build(self, tasks: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """(Re)build the ``gamma`` of the tasks of the mask (N, T) at times t (N,) s from
        positions p (N, 2) m with speed limits v_max (N,) m/s (:meth:`STLBarrier.build`)."""
        mission, state = self.mission, self._state
        tasks = np.asarray(tasks)
        if tasks.shape != (mission.n, mission.T) or tasks.dtype != bool:
            raise ValueError(f"tasks must be a bool mask of shape (N, T) = {(mission.n, mission.T)}, got {tasks.dtype} "
                             f"array of shape {tasks.shape}")
        rows = np.flatnonzero(tasks.any(axis=1))
        if rows.size == 0:
            return
        _, t, p, v_max = select(mission.n, None, t=t, p=p, v_max=v_max)
        t, p, v_max = t[rows], p[rows], v_max[rows]
        sel = tasks[rows].T  # (T, k)
        h = mission._smooth(p, tasks=sel)[0]
        adaptive = self.mode == "adaptive"
        remaining = mission._remaining(mission._geometry(p)) if adaptive else h  # (unread in fixed mode)
        _build(rows, sel, t, h, remaining, v_max, self._is_F[:, 0], self._a[:, 0], self._b[:, 0],
               self._gamma_inf[:, 0], self.b0, self.P_i, self.P_r, adaptive, state["t_k"], state["t_star"],
               state["gamma_0"], state["gamma_inf"], state["slope"], state["at_risk"], state["P_c"])

    def rebuild_adaptive(self, robots: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """Rebuild every active ``F`` task of the robots of the bool mask (N,) (adaptive mode
        only; no-op in fixed mode). t (N,) s, p (N, 2) m, v_max (N,) m/s."""
        if self.mode == "adaptive":
            self.build((self.mission._active & self._is_F & robot_mask(self.mission.n, robots)).T, t, p, v_max)

    def increment_counter(self, robots: np.ndarray) -> None:
        """P_c += 1 for every active ``F`` task of the robots of the bool mask (N,), unless
        that would cross the floor."""
        P_c = self._state["P_c"]
        P_c += self.mission._active & self._is_F & robot_mask(self.mission.n, robots) & (P_c < self.P_c_max)

    def evaluate(self, t: np.ndarray, p: np.ndarray, robots: np.ndarray | None = None):
        """Composite barrier at (p (N, 2) m, t (N,) s) of all robots, or of those of the bool
        mask (N,) (k of them, in index order).

        Returns:
            b (k,) m (+inf with no active task), db/dp (k, 2), db/dt (k,) m/s and the
            per-task b_l (k, T) m (+inf for inactive tasks).
        """
        return self._evaluate(t, p, robots, None)[:4]

    def linearisation_loss(self, t: np.ndarray, p: np.ndarray, step: np.ndarray,
                           robots: np.ndarray | None = None) -> np.ndarray:
        """How far ``b`` can fall below its linear prediction over one step that moves each
        robot at most step (N,) m, at (p (N, 2) m, t (N,) s): (k,) m for all robots or those
        of the bool mask (N,) (:meth:`STLBarrier.linearisation_loss`)."""
        return self._evaluate(t, p, robots, step)[4]

    def evaluate_with_loss(self, t: np.ndarray, p: np.ndarray, step: np.ndarray,
                           robots: np.ndarray | None = None):
        """:meth:`evaluate` and :meth:`linearisation_loss` at once (the literals evaluated
        once): b, db/dp, db/dt, b_tasks, loss."""
        return self._evaluate(t, p, robots, step)

    def _evaluate(self, t, p, robots, step):
        """Smooth minimum over the active tasks of the robots of the mask (k of them); the
        linearisation loss too if ``step`` (N,) m is given (else None)."""
        mission, state = self.mission, self._state
        if step is None:
            rows, t, p = select(mission.n, robots, t=t, p=p)
        else:
            rows, t, p, step = select(mission.n, robots, t=t, p=p, step=step)
        k = len(t)
        active = mission._active[:, rows]
        h, gx, gy, losses = mission._smooth(p, step, active)  # the inactive tasks' weights are 0
        b, db_dp, db_dt, b_l, loss = np.empty(k), np.empty((k, 2)), np.empty(k), np.empty((k, mission.T)), np.empty(k)
        _composite(h, gx, gy, np.zeros((mission.T, k)) if step is None else losses, active,
                   t, state["t_k"][:, rows], state["t_star"][:, rows], state["gamma_0"][:, rows],
                   state["gamma_inf"][:, rows], state["slope"][:, rows], self.eta,
                   np.zeros(k) if step is None else step, b, db_dp, db_dt, b_l, loss)
        return b, db_dp, db_dt, b_l, None if step is None else loss


@numba.njit(cache=True, nogil=True)
def _build(rows, sel, t, h, remaining, v_max, is_F, a, b, gamma_inf, b0, P_i, P_r, adaptive, t_k, t_star, gamma_0,
           gamma_inf_out, slope, at_risk, P_c):
    """(Re)build task l of robot ``rows[i]`` where ``sel[l, i]`` (T, k), from its time
    t[i] s, smooth ``h`` (T, k) m, remaining distance (T, k) m (adaptive mode) and speed
    limit v_max[i] m/s, into the state (T, N) (:meth:`STLBarrier.build`): ``gamma_0 =
    min(h - b0, gamma_inf)``; ``t*`` of an F task ``b`` (fixed) or ``t + remaining /
    ((P_i - P_r P_c) v_max)``, capped at ``b`` (then ``at_risk``), of a G task ``max(a, t)``;
    ``slope = (gamma_inf - gamma_0) / (t* - t)`` (0 unless t* > t). is_F, a, b, gamma_inf (T,)."""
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
            t_k[l, r], t_star[l, r], gamma_0[l, r], gamma_inf_out[l, r] = t[i], ts, g0, gamma_inf[l]
            slope[l, r] = (gamma_inf[l] - g0) / span if span > 0.0 else 0.0
            at_risk[l, r] = risk


@numba.njit(cache=True, nogil=True)
def _composite(h, gx, gy, losses, active, t, t_k, t_star, gamma_0, gamma_inf, slope, eta, step,
               b, db_dp, db_dt, b_l, loss):
    """Robot r's composite barrier over its active tasks, from the tasks' smooth h, gx, gy
    and losses (T, k) and their gamma state (T, k), at its time t[r] s: ``b_l = h_l -
    gamma_l(t)`` (+inf inactive) into b_l (k, T); the smooth minimum (sharpness eta, 1/m)
    into b (k,) m (+inf with no active task), its gradient db_dp (k, 2), db_dt (k,) m/s;
    and the linearisation loss (k,) m for moves of at most step (k,) m: the weighted task
    losses plus, with two or more active tasks, ``eta step^2 spread / 2`` (``spread`` the
    weighted variance of the gradients)."""
    T, k = h.shape
    w = np.empty(T)
    for r in range(k):
        low, several = np.inf, 0
        for l in range(T):
            if active[l, r]:
                before = t[r] < t_star[l, r]
                gamma = gamma_0[l, r] + slope[l, r] * (t[r] - t_k[l, r]) if before else gamma_inf[l, r]
                b_l[r, l] = h[l, r] - gamma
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
            dt += weight * (slope[l, r] if t[r] < t_star[l, r] else 0.0)
            spread += weight * (gx[l, r] * gx[l, r] + gy[l, r] * gy[l, r])
            lost += weight * losses[l, r]
        b[r] = low - math.log(total) / eta if some else np.inf
        db_dp[r, 0], db_dp[r, 1], db_dt[r] = g0, g1, -dt
        spread -= g0 * g0 + g1 * g1
        bend = eta * step[r] * step[r] * max(spread, 0.0) / 2.0 if several >= 2 else 0.0
        loss[r] = lost + bend
