"""Time-varying STL barrier ``b(x, t)``: Lindemann's construction, smooth minimum,
switching, and the paper's adaptive deadline (METHOD.md §3-4).

Per task ``l``: ``b_l(x, t) = h_l(p) - gamma_l(t)`` with ``gamma_l`` linear from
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
  ``P_c`` is kept per task and starts at 0 when the task is activated (METHOD.md is
  silent; a failure on one leg should not slow every later leg). ``G`` tasks
  keep the fixed construction in both modes (the paper adapts the eventually operator).
* Composite: ``b = -(1/eta) ln sum_l exp(-eta b_l)`` over the active tasks (``o_l = 1``);
  it is a lower bound of ``min_l b_l``.

Gradients are analytic: ``db/dp = sum_l w_l dh_l/dp`` with ``w = softmax(-eta b_l)``,
``db/dtheta = 0`` and ``db/dt = -sum_l w_l gamma_l'(t)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core.tasks import Task

#: The barrier's modes: ``"adaptive"`` (the paper's deadline ``t*`` rebuilt as the robot
#: goes) and ``"fixed"`` (Lindemann 2018: ``t* = b``, never rebuilt). The first is the default.
MODES = ("adaptive", "fixed")


@dataclass
class TaskBarrier:
    """The ``gamma`` of one task since its last build (times s, values m)."""

    t_k: float
    t_star: float
    gamma_0: float
    gamma_inf: float
    at_risk: bool = False
    P_c: int = 0

    @property
    def slope(self) -> float:
        """gamma'(t) for t < t*, m/s."""
        span = self.t_star - self.t_k
        return (self.gamma_inf - self.gamma_0) / span if span > 0.0 else 0.0

    def gamma(self, t: float) -> tuple[float, float]:
        """gamma(t) (m) and gamma'(t) (m/s)."""
        if t < self.t_star:
            slope = self.slope
            return self.gamma_0 + slope * (t - self.t_k), slope
        return self.gamma_inf, 0.0


class STLBarrier:
    """Builds and evaluates ``b(x, t)`` over the active tasks of a :class:`~stlcbf_gym.mission.Mission`.

    Args:
        mode: ``"adaptive"`` or ``"fixed"``.
        eta: smooth-minimum sharpness, 1/m. b0: build margin, m.
        P_i, P_r, P_c_floor: the adaptive deadline's percentages.
    """

    def __init__(self, mode: str, eta: float, b0: float, P_i: float, P_r: float, P_c_floor: float):
        if mode not in MODES:
            raise ValueError(f"mode must be {' or '.join(map(repr, MODES))}, got {mode!r}")
        self.mode, self.eta, self.b0 = mode, eta, b0
        self.P_i, self.P_r = P_i, P_r
        self.P_c_max = int(np.floor((P_i - P_c_floor) / P_r + 1e-9))
        self.reset()

    def reset(self) -> None:
        self.barriers: dict[int, TaskBarrier] = {}

    def increment_counter(self, tasks: list[Task]) -> None:
        """P_c += 1 for every active ``F`` task, unless that would cross the floor."""
        for task in tasks:
            barrier = self.barriers[task.index]
            if task.kind == "F" and barrier.P_c < self.P_c_max:
                barrier.P_c += 1

    def build(self, task: Task, t: float, p: np.ndarray, v_max: float) -> None:
        """(Re)build task's gamma at time t (s) from position p (2,) with limit v_max (m/s).

        A rebuild keeps the task's ``P_c``; a first build (activation) starts it at 0.
        """
        previous = self.barriers.get(task.index)
        P_c = previous.P_c if previous is not None else 0
        lits = task.literals
        h, _ = lits.value_and_grad(p)
        gamma_inf = 0.5 * lits.h_opt if np.isfinite(lits.h_opt) else 0.2 * self.b0
        gamma_0 = min(h - self.b0, gamma_inf)
        at_risk = False
        if task.kind == "G":
            t_star = max(task.a, t)
        elif self.mode == "fixed":
            t_star = task.b
        else:
            t_star = t + lits.remaining_distance(p) / ((self.P_i - self.P_r * P_c) * v_max)
            if t_star > task.b:
                t_star, at_risk = task.b, True
        self.barriers[task.index] = TaskBarrier(t, t_star, gamma_0, gamma_inf, at_risk, P_c)

    def rebuild_adaptive(self, tasks: list[Task], t: float, p: np.ndarray, v_max: float) -> None:
        """Rebuild every active ``F`` task (adaptive mode only; no-op in fixed mode)."""
        if self.mode != "adaptive":
            return
        for task in tasks:
            if task.kind == "F":
                self.build(task, t, p, v_max)

    def linearisation_loss(self, tasks: list[Task], t: float, p: np.ndarray, step: float) -> float:
        """How far ``b`` can fall below its linear prediction over one step that moves the
        robot at most ``step`` m (m): the weighted losses of the tasks' predicates plus the
        smooth minimum's own bend (``gamma`` is concave in t, which only helps). With one
        task and one literal this is a bound; the smooth minimum's part is a first-order
        estimate (weights of the current point, spatial gradients only), accurate while
        ``eta * step`` is small; see :meth:`Literals.linearisation_loss`."""
        n = len(tasks)
        if n == 0:
            return 0.0
        if n == 1:
            return tasks[0].literals.linearisation_loss(p, step)
        losses = np.array([task.literals.linearisation_loss(p, step) for task in tasks])
        b_l = np.empty(n)
        grads = np.empty((n, 2))
        for i, task in enumerate(tasks):
            h, grads[i] = task.literals.value_and_grad(p)
            b_l[i] = h - self.barriers[task.index].gamma(t)[0]
        w = np.exp(-self.eta * (b_l - b_l.min()))
        w /= w.sum()
        g = w @ grads
        spread = float(w @ np.einsum("ij,ij->i", grads, grads) - g @ g)  # sum_l w_l |g_l - g|^2
        return float(w @ losses) + self.eta * step * step * max(spread, 0.0) / 2.0

    def evaluate(self, tasks: list[Task], t: float, p: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """Composite barrier over ``tasks`` at (p (2,), t s).

        Returns:
            b (m; +inf with no active task), db/dp (2,), db/dt (m/s), and the per-task
            ``b_l`` (n_tasks,), in the order of ``tasks``.
        """
        n = len(tasks)
        if n == 0:
            return np.inf, np.zeros(2), 0.0, np.zeros(0)
        b_l = np.empty(n)
        grads = np.empty((n, 2))
        dgam = np.empty(n)
        for i, task in enumerate(tasks):
            h, dh = task.literals.value_and_grad(p)
            gam, slope = self.barriers[task.index].gamma(t)
            b_l[i], grads[i], dgam[i] = h - gam, dh, slope
        if n == 1:
            return float(b_l[0]), grads[0], float(-dgam[0]), b_l
        m = b_l.min()
        w = np.exp(-self.eta * (b_l - m))
        total = w.sum()
        w /= total
        return float(m - np.log(total) / self.eta), w @ grads, float(-(w @ dgam)), b_l
