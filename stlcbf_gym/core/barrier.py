"""Time-varying STL barrier of N robots: :class:`~stlcbf_gym.barrier.STLBarrier`'s construction
(METHOD.md §3-4) over arrays (N, T), one ``gamma`` per robot and task.

Per robot ``i`` and task ``l``: ``b_il(t) = h_l(p_i) - gamma_il(t)``, ``gamma_il`` linear from
``gamma_0`` at the (re)build time ``t_k`` to ``gamma_inf`` at ``t*``, constant after; the
composite ``b_i`` is the smooth minimum over the robot's active tasks (+inf with none).
Inactive tasks carry ``b_il = +inf`` in ``b_tasks``: their term of the smooth minimum is 0.
"""
from __future__ import annotations

import numpy as np

from ..barrier import STLBarrier
from .mission import BatchMission, _rows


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

    def __init__(self, mission: BatchMission, mode: str, eta: float, b0: float, P_i: float, P_r: float,
                 P_c_floor: float):
        self.P_c_max = STLBarrier(mode, eta, b0, P_i, P_r, P_c_floor).P_c_max  # also checks the mode
        self.mission, self.mode, self.eta, self.b0 = mission, mode, float(eta), float(b0)
        self.P_i, self.P_r = P_i, P_r
        h_opt = np.array([task.literals.h_opt for task in mission.tasks])
        self._gamma_inf = np.where(np.isfinite(h_opt), 0.5 * h_opt, 0.2 * self.b0)  # (T,)
        self._is_F = np.array([task.kind == "F" for task in mission.tasks])
        self._a = np.array([task.a for task in mission.tasks])
        self._b = np.array([task.b for task in mission.tasks])
        shape = (mission.n, mission.T)
        self.t_k, self.t_star, self.gamma_0, self.gamma_inf, self.slope = (np.zeros(shape) for _ in range(5))
        self.at_risk = np.zeros(shape, dtype=bool)
        self.P_c = np.zeros(shape, dtype=np.int64)

    def reset(self, index) -> None:
        """Forget the barriers of robots ``index`` (int array (k,), bool mask (N,) or slice)."""
        for field in (self.t_k, self.t_star, self.gamma_0, self.gamma_inf, self.slope, self.at_risk, self.P_c):
            field[index] = 0

    def build(self, tasks: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """(Re)build the ``gamma`` of the tasks of the mask (N, T) at times t (N,) s from
        positions p (N, 2) m with speed limits v_max (N,) m/s (:meth:`STLBarrier.build`)."""
        rows = np.flatnonzero(tasks.any(axis=1))
        if rows.size == 0:
            return
        sel = tasks[rows]
        t, p = np.asarray(t, dtype=float)[rows, None], np.asarray(p, dtype=float)[rows]
        h, _ = self.mission.literal_values(p)
        gamma_0 = np.minimum(h - self.b0, self._gamma_inf)
        at_risk = np.zeros(sel.shape, dtype=bool)
        if self.mode == "fixed":
            t_star_F = np.broadcast_to(self._b, sel.shape)
        else:
            rate = (self.P_i - self.P_r * self.P_c[rows]) * np.asarray(v_max, dtype=float)[rows, None]
            t_star_F = t + self.mission.remaining_distance(p) / rate
            at_risk = self._is_F & (t_star_F > self._b)
            t_star_F = np.where(at_risk, self._b, t_star_F)
        t_star = np.where(self._is_F, t_star_F, np.maximum(self._a, t))
        span = t_star - t
        slope = np.where(span > 0.0, (self._gamma_inf - gamma_0) / np.where(span > 0.0, span, 1.0), 0.0)
        for field, value in ((self.t_k, t), (self.t_star, t_star), (self.gamma_0, gamma_0),
                             (self.gamma_inf, self._gamma_inf), (self.slope, slope), (self.at_risk, at_risk)):
            field[rows] = np.where(sel, value, field[rows])

    def rebuild_adaptive(self, robots: np.ndarray, t: np.ndarray, p: np.ndarray, v_max: np.ndarray) -> None:
        """Rebuild every active ``F`` task of the robots of the bool mask (N,) (adaptive mode
        only; no-op in fixed mode). t (N,) s, p (N, 2) m, v_max (N,) m/s."""
        if self.mode == "adaptive":
            self.build(self.mission.active & self._is_F & robots[:, None], t, p, v_max)

    def increment_counter(self, robots: np.ndarray) -> None:
        """P_c += 1 for every active ``F`` task of the robots of the bool mask (N,), unless
        that would cross the floor."""
        self.P_c += self.mission.active & self._is_F & robots[:, None] & (self.P_c < self.P_c_max)

    def _terms(self, t: np.ndarray, p: np.ndarray, rows):
        """Per-task terms at (p (N, 2) m, t (N,) s) of the robots ``rows`` (k of them): b_l
        (k, T) m (+inf if inactive), dh/dp (k, T, 2), gamma' (k, T) m/s, normalised
        smooth-minimum weights w (k, T), their min m (k,), sum (k,), and has_finite (k,)."""
        t = np.asarray(t, dtype=float)[rows, None]
        p = np.asarray(p, dtype=float)[rows]
        h, grad = self.mission.literal_values(p)
        before = t < self.t_star[rows]
        slope = self.slope[rows]
        gamma = np.where(before, self.gamma_0[rows] + slope * (t - self.t_k[rows]), self.gamma_inf[rows])
        b_l = np.where(self.mission.active[rows], h - gamma, np.inf)
        m = b_l.min(axis=1)
        has_finite = np.isfinite(m)
        w = np.exp(-self.eta * (b_l - np.where(has_finite, m, 0.0)[:, None]))
        total = np.where(has_finite, w.sum(axis=1), 1.0)
        w /= total[:, None]
        return b_l, p, grad, np.where(before, slope, 0.0), w, m, total, has_finite

    def evaluate(self, t: np.ndarray, p: np.ndarray, robots: np.ndarray | None = None):
        """Composite barrier at (p (N, 2) m, t (N,) s) of all robots, or of those of the bool
        mask (N,) (k of them, in index order).

        Returns:
            b (k,) m (+inf with no active task), db/dp (k, 2), db/dt (k,) m/s and the
            per-task b_l (k, T) m (+inf for inactive tasks).
        """
        b_l, _, grad, dgamma, w, m, total, has_finite = self._terms(t, p, _rows(robots))
        b = np.where(has_finite, m - np.log(total) / self.eta, np.inf)
        return b, np.einsum("kt,ktj->kj", w, grad), -np.einsum("kt,kt->k", w, dgamma), b_l

    def linearisation_loss(self, t: np.ndarray, p: np.ndarray, step: np.ndarray,
                           robots: np.ndarray | None = None) -> np.ndarray:
        """How far ``b`` can fall below its linear prediction over one step that moves each
        robot at most step (N,) m, at (p (N, 2) m, t (N,) s): (k,) m for all robots or those
        of the bool mask (N,) (:meth:`STLBarrier.linearisation_loss`)."""
        rows = _rows(robots)
        step = np.asarray(step, dtype=float)[rows]
        _, p, grad, _, w, _, _, _ = self._terms(t, p, rows)
        losses = self.mission.linearisation_loss(p, step, grad)
        g = np.einsum("kt,ktj->kj", w, grad)
        spread = np.einsum("kt,kt->k", w, np.einsum("ktj,ktj->kt", grad, grad)) - np.einsum("kj,kj->k", g, g)
        several = self.mission.active[rows].sum(axis=1) >= 2
        bend = np.where(several, self.eta * step * step * np.maximum(spread, 0.0) / 2.0, 0.0)
        return np.einsum("kt,kt->k", w, losses) + bend
