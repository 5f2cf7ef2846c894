"""Mission bookkeeping: which temporal task is active, satisfied or failed (METHOD.md §3).

The mission is the top-level conjunction of the formula's temporal tasks:

* ``F[a,b] psi`` and ``psi1 U[a,b] psi2`` tasks are *sequenced*: activated one after
  another in order of deadline ``b``. The first is activated at ``t = 0``; each next one
  at the later of (the time the previous one was satisfied, its own ``a``). Until then
  the robot holds at the previous goal (the paper's pauses).
* A sequenced task is satisfied at the first sample time ``t`` in ``[a, b]`` at which its
  inner formula holds (``h_psi(p) >= 0``), and switched off then. Reaching the goal before
  ``a`` does not count: the robot holds there until ``a``. It fails if ``b`` passes first.
  The left side of an ``U`` must hold from ``t = 0`` until the right side is satisfied.
* ``G[a,b] psi`` tasks are active from ``t = 0`` until ``b``; they fail if ``h_psi < 0``
  at a sample in ``[a, b]``, and count as satisfied at ``b``.

The *phase duration* of a task is its satisfaction time minus its activation time; the
mission's *total time* is the sum over sequenced tasks (what Table I reports).

This class is shared by the safety filter (switching ``o_l``) and the environment
(reward, termination), so both agree on every event.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .stl import Always, And, Eventually, Formula, Not, Predicate, TrueFormula, Until, tasks
from .stl.monitor import TIME_TOL  # s, for comparing sample times k * dt with window bounds


class Literals:
    """A conjunction of distance literals ``h_i(p) = s_i (c_i - ||p - q_i||)``.

    ``dist(q) <= c`` has ``s = +1`` (a *reach* literal), ``dist(q) >= c`` or a negated
    reach literal has ``s = -1``. ``h_psi`` of the conjunction is the smooth minimum of
    the literals with sharpness ``eta`` (exact for one literal), a lower bound of their
    minimum. Arrays: places ``q`` (n, 2) m, signs (n,), thresholds (n,) m.
    """

    def __init__(self, psi: Formula, places: dict[str, np.ndarray], eta: float):
        rows = []
        for lit in _conjuncts(psi):
            negated = isinstance(lit, Not)
            pred = lit.child if negated else lit
            sign = 1.0 if pred.op in ("<=", "<") else -1.0
            rows.append((*places[pred.place], -sign if negated else sign, pred.threshold))
        arr = np.array(rows, dtype=float).reshape(-1, 4)
        self.q, self.sign, self.c = arr[:, 0:2], arr[:, 2], arr[:, 3]
        self.eta = eta
        self.n = len(rows)
        if self.n == 1:
            self._q0 = (float(self.q[0, 0]), float(self.q[0, 1]))
            self._s0, self._c0 = float(self.sign[0]), float(self.c[0])
        self.reach = self.sign > 0
        #: sup of h_psi over the plane, m (min of the literals' sups: an upper bound).
        self.h_opt = float(np.min(np.where(self.reach, self.c, np.inf))) if self.n else np.inf

    def value_and_grad(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """h_psi(p) (m) and dh_psi/dp (2,) at position p (2,). h = +inf for ``true``."""
        if self.n == 0:
            return np.inf, np.zeros(2)
        if self.n == 1:  # the common case, in plain floats (no numpy call overhead)
            dx, dy = p[0] - self._q0[0], p[1] - self._q0[1]
            d = math.hypot(dx, dy)
            k = -self._s0 / d if d > 1e-12 else 0.0
            return self._s0 * (self._c0 - d), np.array([k * dx, k * dy])
        diff = p - self.q
        d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        h = self.sign * (self.c - d)
        unit = diff / np.maximum(d, 1e-12)[:, None]
        grads = -self.sign[:, None] * unit
        m = h.min()
        w = np.exp(-self.eta * (h - m))
        total = w.sum()
        return float(m - np.log(total) / self.eta), (w / total) @ grads

    def linearisation_loss(self, p: np.ndarray, step: float) -> float:
        """How far ``h(p + D)`` can fall below ``h(p) + dh/dp . D`` for ``|D| <= step`` (m).

        ``h`` is concave where it matters: a reach literal ``c - |p - q|`` bends by
        ``|D|^2 / (2 (d - |D|))`` at distance ``d`` (and never by more than ``2 |D|``, its
        Lipschitz bound, e.g. at the cone's tip); ``dist >= c`` literals are convex (no
        loss). For one literal this is a bound. The smooth minimum of several literals
        adds ``eta |D|^2 (1 - |grad h|^2) / 2`` with the weights of the current point: a
        first-order estimate that holds while ``eta * step`` is small. Sampled near the
        ridge between two literals it held up to ``eta * step = 0.2`` and fell short by
        8e-5 m at 0.4 and by 3e-2 m at 2 (the weights change within the step).
        """
        if self.n == 0:
            return 0.0
        if self.n == 1:  # the common case, in plain floats
            if self._s0 < 0:
                return 0.0
            room = math.hypot(p[0] - self._q0[0], p[1] - self._q0[1]) - step
            return min(step * step / (2.0 * room), 2.0 * step) if room > 0.0 else 2.0 * step
        d = np.hypot(p[0] - self.q[:, 0], p[1] - self.q[:, 1])
        room = d - step
        bend = np.where(room > 0.0, step * step / (2.0 * np.maximum(room, 1e-12)), 2.0 * step)
        loss = float(np.max(np.where(self.reach, np.minimum(bend, 2.0 * step), 0.0)))
        _, grad = self.value_and_grad(p)  # n >= 2: the smooth minimum's own bend
        return loss + self.eta * step * step * max(0.0, 1.0 - float(grad @ grad)) / 2.0

    def remaining_distance(self, p: np.ndarray) -> float:
        """Delta s (m): straight-line distance to the farthest reach goal's centre, plus
        how far any avoid literal is violated."""
        if self.n == 0:
            return 0.0
        if self.n == 1:
            d = math.hypot(p[0] - self._q0[0], p[1] - self._q0[1])
            return d if self._s0 > 0 else max(0.0, self._c0 - d)
        d = np.hypot(p[0] - self.q[:, 0], p[1] - self.q[:, 1])
        h = self.sign * (self.c - d)
        far = float(np.max(np.where(self.reach, d, 0.0)))
        return far + float(np.max(np.where(self.reach, 0.0, np.maximum(-h, 0.0))))


def _conjuncts(psi: Formula) -> list[Formula]:
    if isinstance(psi, TrueFormula):
        return []
    if isinstance(psi, And):
        return [lit for child in psi.children for lit in _conjuncts(child)]
    if isinstance(psi, (Predicate, Not)):
        return [psi]
    raise ValueError(f"{psi} is outside the fragment's non-temporal class psi")


@dataclass
class Task:
    """One barrier-carrying task.

    Attributes:
        index: position in the mission. name: ``phi_<i>``. text: the STL text.
        kind: ``"F"`` (eventually, or the right side of an until), ``"G"`` (always, or
            the left side of an until, which then has ``until_of`` set).
        a, b: window, s. literals: its inner formula.
        activated_at, satisfied_at, failed_at: event times, s, or None.
    """

    index: int
    name: str
    text: str
    kind: str
    a: float
    b: float
    literals: Literals
    until_of: int | None = None
    activated_at: float | None = None
    satisfied_at: float | None = None
    failed_at: float | None = None

    @property
    def active(self) -> bool:
        return self.activated_at is not None and self.satisfied_at is None and self.failed_at is None

    @property
    def sequenced(self) -> bool:
        return self.kind == "F"


class Mission:
    """Task activation, satisfaction and failure over one episode.

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment).
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float):
        self.tasks: list[Task] = []
        for i, task in enumerate(tasks(formula)):
            name = f"phi_{i + 1}"
            if isinstance(task, Eventually):
                self.tasks.append(Task(len(self.tasks), name, str(task), "F", task.a, task.b,
                                       Literals(task.child, places, eta)))
            elif isinstance(task, Always):
                self.tasks.append(Task(len(self.tasks), name, str(task), "G", task.a, task.b,
                                       Literals(task.child, places, eta)))
            elif isinstance(task, Until):
                right = Task(len(self.tasks), name, str(task), "F", task.a, task.b,
                             Literals(task.right, places, eta))
                self.tasks.append(right)
                self.tasks.append(Task(len(self.tasks), name + "_hold", str(task), "G", 0.0, task.b,
                                       Literals(task.left, places, eta), until_of=right.index))
            else:  # pragma: no cover - the parser's fragment check excludes this
                raise ValueError(f"{task} is not a temporal task")
        self.sequence = sorted((t for t in self.tasks if t.sequenced), key=lambda t: (t.b, t.index))
        self.reset()

    def reset(self) -> None:
        for t in self.tasks:
            t.activated_at = t.satisfied_at = t.failed_at = None
        self._next = 0  # index into self.sequence of the next task to activate

    def update(self, t: float, p: np.ndarray) -> list[Task]:
        """Advance the bookkeeping to time t (s) with the robot at p (2,).

        Returns the tasks activated by this call (their barriers must be built now).
        """
        activated: list[Task] = []
        if self.failed:
            return activated
        for task in self.tasks:
            if task.kind == "G" and task.activated_at is None and task.failed_at is None:
                task.activated_at = 0.0
                activated.append(task)
        while True:
            for task in self.sequence:
                if task.active:
                    self._check_sequenced(task, t, p)
            if self._next < len(self.sequence) and (self._next == 0 or self.sequence[self._next - 1].satisfied_at is not None):
                nxt = self.sequence[self._next]
                if self._next == 0 or t >= nxt.a - TIME_TOL:
                    nxt.activated_at = t
                    self._next += 1
                    activated.append(nxt)
                    continue  # it may be satisfied at once
            break
        for task in self.tasks:
            if task.kind == "G" and task.active:
                self._check_always(task, t, p)
        return activated

    def _check_sequenced(self, task: Task, t: float, p: np.ndarray) -> None:
        h, _ = task.literals.value_and_grad(p)
        if task.a - TIME_TOL <= t <= task.b + TIME_TOL and h >= 0.0:
            task.satisfied_at = t
        elif t > task.b + TIME_TOL:
            task.failed_at = t

    def _check_always(self, task: Task, t: float, p: np.ndarray) -> None:
        if task.until_of is not None:
            right = self.tasks[task.until_of]
            if right.satisfied_at is not None:
                task.satisfied_at = right.satisfied_at
                return
            if right.failed_at is not None:
                task.failed_at = right.failed_at
                return
        h, _ = task.literals.value_and_grad(p)
        in_window = task.a - TIME_TOL <= t <= task.b + TIME_TOL
        if in_window and h < 0.0:
            task.failed_at = t
        elif task.until_of is None and t >= task.b - TIME_TOL:
            task.satisfied_at = t

    @property
    def active_tasks(self) -> list[Task]:
        return [t for t in self.tasks if t.active]

    @property
    def current(self) -> Task | None:
        """The sequenced task that is active, or else the next one to activate."""
        for task in self.sequence:
            if task.satisfied_at is None:
                return task
        return None

    @property
    def failed(self) -> bool:
        return any(t.failed_at is not None for t in self.tasks)

    @property
    def satisfied(self) -> bool:
        return all(t.satisfied_at is not None for t in self.tasks)

    @property
    def decided(self) -> bool:
        return self.failed or self.satisfied

    def table(self) -> list[dict]:
        """Per sequenced task: name, text, window, activated_at, satisfied_at, duration (s)."""
        rows = []
        for task in self.sequence:
            duration = None
            if task.satisfied_at is not None and task.activated_at is not None:
                duration = task.satisfied_at - task.activated_at
            rows.append({"name": task.name, "formula": task.text, "window": [task.a, task.b],
                         "activated_at": task.activated_at, "satisfied_at": task.satisfied_at,
                         "duration": duration})
        return rows
