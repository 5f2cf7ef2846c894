"""An independent oracle for the barrier and the literals' smooth minimum (stlcbf_gym.core.barrier,
stlcbf_gym.core.mission's ``_smooth_tasks``): METHOD.md §3-4's construction for one robot,
task by task, in plain Python and numpy (the per-task code the package had before its
barrier became a batch of one). tests/core_replay.py drives it beside the batch."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlcbf_gym.core.tasks import Literals, Task
from stlcbf_gym.stl.formula import literal_slope, literal_value


# ------------------------------------------------------------ a task's literals
def value_and_grad(lits: Literals, p: np.ndarray) -> tuple[float, np.ndarray]:
    """h_psi(p) (m) and dh_psi/dp (2,) at p (2,): the smooth minimum of the literals with
    sharpness ``lits.eta`` (exact for one literal), +inf for ``true``."""
    if lits.n == 0:
        return np.inf, np.zeros(2)
    diff = p - lits.q
    d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    h = literal_value(lits.sign, lits.c, d)
    grads = literal_slope(lits.sign, d)[:, None] * diff
    if lits.n == 1:
        return float(h[0]), grads[0]
    m = h.min()
    w = np.exp(-lits.eta * (h - m))
    total = w.sum()
    return float(m - np.log(total) / lits.eta), (w / total) @ grads


def linearisation_loss(lits: Literals, p: np.ndarray, step: float) -> float:
    """How far h(p + D) can fall below h(p) + dh/dp . D for |D| <= step (m): a reach
    literal at distance d bends by |D|^2 / (2 (d - |D|)), at most 2 |D|; ``dist >= c`` ones
    are convex; the smooth minimum of several adds eta |D|^2 (1 - |grad h|^2) / 2."""
    if lits.n == 0:
        return 0.0
    d = np.hypot(p[0] - lits.q[:, 0], p[1] - lits.q[:, 1])
    room = d - step
    bend = np.where(room > 0.0, step * step / (2.0 * np.maximum(room, 1e-12)), 2.0 * step)
    loss = float(np.max(np.where(lits.reach, np.minimum(bend, 2.0 * step), 0.0)))
    if lits.n == 1:
        return loss
    _, grad = value_and_grad(lits, p)
    return loss + lits.eta * step * step * max(0.0, 1.0 - float(grad @ grad)) / 2.0


def remaining_distance(lits: Literals, p: np.ndarray) -> float:
    """Delta s (m): distance to the farthest reach goal's centre, plus how far any avoid
    literal is violated."""
    if lits.n == 0:
        return 0.0
    d = np.hypot(p[0] - lits.q[:, 0], p[1] - lits.q[:, 1])
    h = literal_value(lits.sign, lits.c, d)
    far = float(np.max(np.where(lits.reach, d, 0.0)))
    return far + float(np.max(np.where(lits.reach, 0.0, np.maximum(-h, 0.0))))


# ------------------------------------------------------------ the barrier
@dataclass
class TaskBarrier:
    """The gamma of one task since its last build (times s, values m)."""

    t_k: float
    t_star: float
    gamma_0: float
    gamma_inf: float
    at_risk: bool = False
    P_c: int = 0

    @property
    def slope(self) -> float:
        span = self.t_star - self.t_k
        return (self.gamma_inf - self.gamma_0) / span if span > 0.0 else 0.0

    def gamma(self, t: float) -> tuple[float, float]:
        """gamma(t) (m) and gamma'(t) (m/s)."""
        if t < self.t_star:
            return self.gamma_0 + self.slope * (t - self.t_k), self.slope
        return self.gamma_inf, 0.0


class ReferenceBarrier:
    """b(x, t) of one robot over a list of tasks: gamma_0 = min(h - b0, gamma_inf),
    gamma_inf = 0.5 h_opt (0.2 b0 for an unbounded h_opt), t* = b (fixed) or t + Delta s /
    ((P_i - P_r P_c) v_max) capped at b (adaptive F; then at risk), max(a, t) for G; the
    smooth minimum over the tasks. Args as :class:`stlcbf_gym.barrier.STLBarrier`'s, less
    the mission."""

    def __init__(self, mode: str, eta: float, b0: float, P_i: float, P_r: float, P_c_floor: float):
        self.mode, self.eta, self.b0, self.P_i, self.P_r = mode, eta, b0, P_i, P_r
        self.P_c_max = int(np.floor((P_i - P_c_floor) / P_r + 1e-9))
        self.reset()

    def reset(self) -> None:
        self.barriers: dict[int, TaskBarrier] = {}

    def increment_counter(self, tasks: list[Task]) -> None:
        for task in tasks:
            barrier = self.barriers[task.index]
            if task.kind == "F" and barrier.P_c < self.P_c_max:
                barrier.P_c += 1

    def build(self, task: Task, t: float, p: np.ndarray, v_max: float) -> None:
        previous = self.barriers.get(task.index)
        P_c = previous.P_c if previous is not None else 0
        lits = task.literals
        h, _ = value_and_grad(lits, p)
        gamma_inf = 0.5 * lits.h_opt if np.isfinite(lits.h_opt) else 0.2 * self.b0
        gamma_0 = min(h - self.b0, gamma_inf)
        at_risk = False
        if task.kind == "G":
            t_star = max(task.a, t)
        elif self.mode == "fixed":
            t_star = task.b
        else:
            t_star = t + remaining_distance(lits, p) / ((self.P_i - self.P_r * P_c) * v_max)
            if t_star > task.b:
                t_star, at_risk = task.b, True
        self.barriers[task.index] = TaskBarrier(t, t_star, gamma_0, gamma_inf, at_risk, P_c)

    def rebuild_adaptive(self, tasks: list[Task], t: float, p: np.ndarray, v_max: float) -> None:
        if self.mode == "adaptive":
            for task in tasks:
                if task.kind == "F":
                    self.build(task, t, p, v_max)

    def linearisation_loss(self, tasks: list[Task], t: float, p: np.ndarray, step: float) -> float:
        """The weighted task losses plus eta step^2 spread / 2 with two or more tasks."""
        n = len(tasks)
        if n == 0:
            return 0.0
        if n == 1:
            return linearisation_loss(tasks[0].literals, p, step)
        losses = np.array([linearisation_loss(task.literals, p, step) for task in tasks])
        b_l = np.empty(n)
        grads = np.empty((n, 2))
        for i, task in enumerate(tasks):
            h, grads[i] = value_and_grad(task.literals, p)
            b_l[i] = h - self.barriers[task.index].gamma(t)[0]
        if b_l.min() == np.inf:  # every task ``true``: nothing to lose
            return 0.0
        w = np.exp(-self.eta * (b_l - b_l.min()))
        w /= w.sum()
        g = w @ grads
        spread = float(w @ np.einsum("ij,ij->i", grads, grads) - g @ g)
        return float(w @ losses) + self.eta * step * step * max(spread, 0.0) / 2.0

    def evaluate(self, tasks: list[Task], t: float, p: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """b (m; +inf with no task), db/dp (2,), db/dt (m/s), b_l (n_tasks,) in the order of tasks."""
        n = len(tasks)
        if n == 0:
            return np.inf, np.zeros(2), 0.0, np.zeros(0)
        b_l, grads, dgam = np.empty(n), np.empty((n, 2)), np.empty(n)
        for i, task in enumerate(tasks):
            h, dh = value_and_grad(task.literals, p)
            gam, slope = self.barriers[task.index].gamma(t)
            b_l[i], grads[i], dgam[i] = h - gam, dh, slope
        if n == 1:
            return float(b_l[0]), grads[0], float(-dgam[0]), b_l
        m = b_l.min()
        if m == np.inf:  # every task ``true``: no constraint, as with none
            return np.inf, np.zeros(2), 0.0, b_l
        w = np.exp(-self.eta * (b_l - m))
        total = w.sum()
        w /= total
        return float(m - math.log(total) / self.eta), w @ grads, float(-(w @ dgam)), b_l
