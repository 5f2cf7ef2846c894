"""Mission bookkeeping: which temporal task is active, satisfied or failed (METHOD.md §3, §9).

The mission is the top-level conjunction of the formula's temporal tasks:

* ``F[a,b] psi`` and ``psi1 U[a,b] psi2`` tasks are *sequenced*: activated one after
  another in order of deadline ``b``. The first is activated at ``t = 0``; each next one
  at the later of (the time the previous one was satisfied, its own ``a``). Until then
  the robot holds at the previous goal (the paper's pauses).
* A sequenced task is satisfied at the first sample time ``t`` in ``[a, b]`` at which its
  inner formula's robustness is ``> 0``, and switched off then. Reaching the goal before
  ``a`` does not count: the robot holds there until ``a``. It fails if ``b`` passes first.
  The left side of an ``U`` must have robustness ``> 0`` at every sample from ``t = 0``
  up to and including the one at which the right side is satisfied.
* ``G[a,b] psi`` tasks are active from ``t = 0`` until ``b``; they fail at a sample in
  ``[a, b]`` with robustness ``<= 0``, and count as satisfied at ``b``.

Events use the exact robustness of the inner formula (the monitor's, with its strict
``> 0``); the barrier uses the smooth lower bound ``h_psi`` of :class:`Literals`.

Alongside, every sample is folded into the robustness of each temporal task at time 0
(F: max, G: min, U: max-min over its window, as the monitor defines them), so
:attr:`Mission.robustness` is what :func:`stlcbf_gym.stl.monitor.robustness` gives on
the trajectory so far, and :attr:`Mission.satisfied` is that robustness ``> 0``: the one
definition of satisfaction.

The *phase duration* of an ``F`` or ``U`` task is its satisfaction time minus its
activation time; the mission's *total time* is the sum of those (what Table I reports).
:meth:`Mission.table` reports every temporal task once, by name, in written order.

This class is shared by the safety filter (switching ``o_l``) and the environment
(reward, termination, reports), so both agree on every event.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .stl import Always, And, Eventually, Formula, Not, Predicate, TrueFormula, Until, tasks
from .stl.formula import literal, literal_slope, literal_sup, literal_value
from .stl.monitor import TIME_TOL  # s, for comparing sample times k * dt with window bounds


class Literals:
    """A conjunction of distance literals ``h_i(p) = s_i (c_i - ||p - q_i||)``
    (:func:`stlcbf_gym.stl.formula.literal_value`, the predicates' own definition).

    ``dist(q) <= c`` has ``s = +1`` (a *reach* literal), ``dist(q) >= c`` or a negated
    reach literal has ``s = -1``. ``h_psi`` of the conjunction is the smooth minimum of
    the literals with sharpness ``eta`` (exact for one literal), a lower bound of their
    minimum. Arrays: places ``q`` (n, 2) m, signs (n,), thresholds (n,) m.
    """

    def __init__(self, psi: Formula, places: dict[str, np.ndarray], eta: float):
        rows = []
        for lit in _conjuncts(psi):
            pred, sign = literal(lit)
            rows.append((*places[pred.place], sign, pred.threshold))
        arr = np.array(rows, dtype=float).reshape(-1, 4)
        self.q, self.sign, self.c = arr[:, 0:2], arr[:, 2], arr[:, 3]
        self.eta = eta
        self.n = len(rows)
        if self.n == 1:
            self._q0 = (float(self.q[0, 0]), float(self.q[0, 1]))
            self._s0, self._c0 = float(self.sign[0]), float(self.c[0])
        self.reach = self.sign > 0
        #: sup of h_psi over the plane, m (min of the literals' sups: an upper bound).
        self.h_opt = float(min((literal_sup(s, c) for s, c in zip(self.sign, self.c)), default=math.inf))

    def value_and_grad(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """h_psi(p) (m) and dh_psi/dp (2,) at position p (2,). h = +inf for ``true``."""
        if self.n == 0:
            return np.inf, np.zeros(2)
        if self.n == 1:  # the common case, in plain floats (no numpy call overhead)
            dx, dy = p[0] - self._q0[0], p[1] - self._q0[1]
            d = math.hypot(dx, dy)
            k = literal_slope(self._s0, d)
            return literal_value(self._s0, self._c0, d), np.array([k * dx, k * dy])
        diff = p - self.q
        d = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        h = literal_value(self.sign, self.c, d)
        grads = literal_slope(self.sign, d)[:, None] * diff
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
        first-order estimate that holds while ``eta * step`` is small against 1; near the
        ridge between two literals it falls short once the weights change within the step.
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
        h = literal_value(self.sign, self.c, d)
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
        index: position in :attr:`Mission.tasks`. name: ``phi_<i>`` (``i`` = the temporal
            task's position in the formula as written), ``phi_<i>_hold`` for the left side
            of an until. text: the STL text of the temporal task it comes from.
        kind: ``"F"`` (eventually, or the right side of an until), ``"G"`` (always, or
            the left side of an until, which then has ``until_of`` set).
        a, b: window, s. literals: its inner formula.
        entry: index in :attr:`Mission.entries` of the temporal task it belongs to.
        activated_at, satisfied_at, failed_at: event times, s, or None.
    """

    index: int
    name: str
    text: str
    kind: str
    a: float
    b: float
    literals: Literals
    entry: int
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


@dataclass(frozen=True)
class Entry:
    """One temporal task of the formula as written, as it is reported.

    Attributes:
        name: ``phi_<i>``, ``i`` its 1-based position in the formula.
        kind: ``"F"``, ``"G"`` or ``"U"``. formula: the task itself (a, b in s).
        main: index in :attr:`Mission.tasks` of its barrier task (the right side for ``U``).
        hold: index of the left side's task for ``U``, else None.
    """

    name: str
    kind: str
    formula: Eventually | Always | Until
    main: int
    hold: int | None = None


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class Mission:
    """Task activation, satisfaction and failure over one episode, and its robustness.

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment).
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float):
        self.tasks: list[Task] = []
        self.entries: list[Entry] = []
        for i, task in enumerate(tasks(formula)):
            name, main = f"phi_{i + 1}", len(self.tasks)
            if isinstance(task, Until):
                self.tasks.append(Task(main, name, str(task), "F", task.a, task.b,
                                       Literals(task.right, places, eta), i))
                self.tasks.append(Task(main + 1, name + "_hold", str(task), "G", 0.0, task.b,
                                       Literals(task.left, places, eta), i, until_of=main))
                self.entries.append(Entry(name, "U", task, main, main + 1))
            elif isinstance(task, (Eventually, Always)):
                kind = "F" if isinstance(task, Eventually) else "G"
                self.tasks.append(Task(main, name, str(task), kind, task.a, task.b,
                                       Literals(task.child, places, eta), i))
                self.entries.append(Entry(name, kind, task, main))
            else:  # pragma: no cover - the parser's fragment check excludes this
                raise ValueError(f"{task} is not a temporal task")
        self.sequence = sorted((t for t in self.tasks if t.sequenced), key=lambda t: (t.b, t.index))
        # per task, its literals as plain floats (qx, qy, sign, c); per entry, how a sample folds in
        self._lits = [[(float(q[0]), float(q[1]), float(sign), float(c))
                       for q, sign, c in zip(t.literals.q, t.literals.sign, t.literals.c)] for t in self.tasks]
        self._folds = [(e.kind, e.main, e.hold, e.formula.a - TIME_TOL, e.formula.b + TIME_TOL)
                       for e in self.entries]
        self._build_monitor()
        self.reset()

    def _build_monitor(self) -> None:
        """The same literals and entries stacked as arrays, for engines that batch robots
        (:class:`stlcbf_gym.core.mission.BatchMission`).

        Literal rows of all tasks: places ``_q`` (n, 2) m, ``_sign`` (n,), thresholds ``_c``
        (n,) m; ``_members`` (n_tasks, width) indexes each task's literals, padded with the
        index n of a +inf sentinel (``true`` and shorter conjunctions). Per entry: ``_main``,
        ``_left`` (the left side of a ``U``, else the index n_tasks of a +inf pseudo-task),
        ``_always`` (G), windows ``_a``, ``_b`` (s) widened by ``TIME_TOL``.
        """
        lits = [task.literals for task in self.tasks]
        self._q = np.vstack([lit.q for lit in lits])
        self._sign = np.concatenate([lit.sign for lit in lits])
        self._c = np.concatenate([lit.c for lit in lits])
        sentinel, width = len(self._c), max(1, max(lit.n for lit in lits))
        self._members = np.full((len(self.tasks), width), sentinel)
        start = 0
        for i, lit in enumerate(lits):
            self._members[i, :lit.n] = np.arange(start, start + lit.n)
            start += lit.n
        no_left = len(self.tasks)  # index of a +inf pseudo-task
        self._main = np.array([e.main for e in self.entries])
        self._left = np.array([no_left if e.hold is None else e.hold for e in self.entries])
        self._always = np.array([e.kind == "G" for e in self.entries])
        self._a = np.array([e.formula.a for e in self.entries]) - TIME_TOL
        self._b = np.array([e.formula.b for e in self.entries]) + TIME_TOL

    def reset(self) -> None:
        for t in self.tasks:
            t.activated_at = t.satisfied_at = t.failed_at = None
        self._next = 0  # index into self.sequence of the next task to activate
        n = len(self.entries)
        self._rho = [math.inf if kind == "G" else -math.inf for kind, *_ in self._folds]  # on the samples so far
        self._prefix = [math.inf] * n  # a U's left side: its min over the samples up to b
        self._held_at_met = [math.inf] * n  # ... frozen at the sample its right side was met

    def inner_robustness(self, p: np.ndarray) -> list[float]:
        """Exact robustness (m) of every task's inner formula at p (2,), one float per task.

        The standard semantics (min over the conjunction's literals, +inf for ``true``),
        computed as :func:`stlcbf_gym.stl.monitor.robustness_signal` does, float for float
        (``sqrt(dx*dx + dy*dy)`` is what ``np.linalg.norm`` computes). Plain floats: a
        mission has a handful of literals, fewer than numpy's per-call overhead is worth.
        """
        x, y = float(p[0]), float(p[1])
        values = []
        for lits in self._lits:
            value = math.inf
            for qx, qy, sign, c in lits:
                dx, dy = x - qx, y - qy
                value = min(value, literal_value(sign, c, math.sqrt(dx * dx + dy * dy)))
            values.append(value)
        return values

    def update(self, t: float, p: np.ndarray) -> list[Task]:
        """Advance to the sample at time t (s) with the robot at p (2,).

        Call it at every sample, from t = 0. Events (activation, satisfaction, failure)
        use the exact robustness of the inner formulas with the strict ``> 0`` of the
        monitor; the barrier keeps its own smooth lower bound. A failure does not freeze
        the other tasks: each event follows its own rule at every sample (the env ends the
        episode on a failure, so only a failure at ``t = 0`` is followed by a sample).
        Returns the tasks activated by this call (their barriers must be built now).
        """
        values = self.inner_robustness(p)
        self._observe(t, values)
        activated: list[Task] = []
        for task in self.tasks:
            if task.kind == "G" and task.activated_at is None and task.failed_at is None:
                task.activated_at = 0.0
                activated.append(task)
        while True:
            for task in self.sequence:
                if task.active:
                    self._check_sequenced(task, t, values[task.index])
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
                self._check_always(task, t, values[task.index])
        return activated

    def _observe(self, t: float, values: list[float]) -> None:
        """Fold one sample into each entry's robustness at time 0 (the monitor's recursion:
        F max, G min, U max of min(right, left's prefix min) over the window's samples)."""
        for j, (kind, main, hold, a, b) in enumerate(self._folds):
            if t > b:
                continue
            value = values[main]
            if kind == "U":
                self._prefix[j] = min(self._prefix[j], values[hold])
                value = min(value, self._prefix[j])
            if t >= a:
                self._rho[j] = min(self._rho[j], value) if kind == "G" else max(self._rho[j], value)

    def _check_sequenced(self, task: Task, t: float, rho: float) -> None:
        if task.a - TIME_TOL <= t <= task.b + TIME_TOL and rho > 0.0:
            task.satisfied_at = t
            self._held_at_met[task.entry] = self._prefix[task.entry]
        elif t > task.b + TIME_TOL:
            task.failed_at = t

    def _check_always(self, task: Task, t: float, rho: float) -> None:
        """A ``G`` task fails at a sample in its window with rho <= 0; the left side of a
        ``U`` is checked up to and including the sample at which its right side is met."""
        if task.a - TIME_TOL <= t <= task.b + TIME_TOL and rho <= 0.0:
            task.failed_at = t
        elif task.until_of is not None:
            right = self.tasks[task.until_of]
            if right.satisfied_at is not None:
                task.satisfied_at = right.satisfied_at
            elif right.failed_at is not None:
                task.failed_at = right.failed_at
        elif t >= task.b - TIME_TOL:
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
        """The plan broke: a sequenced task missed its window or a ``G`` side was violated."""
        return any(t.failed_at is not None for t in self.tasks)

    @property
    def completed(self) -> bool:
        """Every task's events happened: each ``F``/``U`` met in its window, each ``G`` window over."""
        return all(t.satisfied_at is not None for t in self.tasks)

    @property
    def decided(self) -> bool:
        return self.failed or self.completed

    @property
    def robustness(self) -> float:
        """rho(formula, 0) (m) on the samples so far: what the monitor gives for that trajectory."""
        return min(self._rho)

    @property
    def satisfied(self) -> bool:
        """The one definition of satisfaction: robustness > 0 on the samples so far."""
        return self.robustness > 0.0

    def table(self) -> list[dict]:
        """One row per temporal task, in the formula's written order (see :func:`task_row`)."""
        rows = []
        for j, entry in enumerate(self.entries):
            main = self.tasks[entry.main]
            held = self._prefix[j] if main.satisfied_at is None else self._held_at_met[j]
            rows.append(task_row(entry, self._rho[j], main.activated_at, main.satisfied_at, held > 0.0))
        return rows


def task_row(entry: Entry, rho: float, activated_at: float | None, met_at: float | None,
             left_held: bool) -> dict:
    """The report of one temporal task (times s, robustness m; infinite values as None).

    Every row: ``name``, ``kind``, ``formula``, ``window`` [a, b], ``satisfied`` (its
    robustness > 0). ``F``: ``activated_at``, ``satisfied_at`` (first sample in the window,
    from activation on, with the inner formula's robustness > 0), ``duration`` (the phase,
    ``satisfied_at - activated_at``), ``robustness``. ``G``: ``held`` (over the window's
    samples) and ``min_robustness`` there. ``U``: ``activated_at``, ``right_met_at`` (as an
    ``F``'s ``satisfied_at``, for the right side), ``left_held`` (the left side's robustness
    > 0 at every sample from 0 until then, or until ``b`` if never met), ``duration`` (as an
    ``F``'s, None unless the left side held) and ``robustness``. ``met_at`` is the
    satisfaction time of the F or the right side; ``left_held`` is ignored except for U.
    """
    task = entry.formula
    row = {"name": entry.name, "kind": entry.kind, "formula": str(task), "window": [task.a, task.b],
           "satisfied": bool(rho > 0.0)}
    if entry.kind == "G":
        row.update(held=bool(rho > 0.0), min_robustness=_finite_or_none(rho))
        return row
    done = met_at is not None and activated_at is not None and (entry.kind == "F" or left_held)
    row["activated_at"] = activated_at
    if entry.kind == "F":
        row["satisfied_at"] = met_at
    else:
        row.update(right_met_at=met_at, left_held=bool(left_held))
    row.update(duration=met_at - activated_at if done else None, robustness=_finite_or_none(rho))
    return row


def total_time(rows: list[dict]) -> float | None:
    """The mission's total time (s): the sum of the ``F`` and ``U`` phase durations (Table I),
    None unless every one of them was met. ``G`` tasks take no time of their own."""
    durations = [row["duration"] for row in rows if row["kind"] in ("F", "U")]
    return None if any(d is None for d in durations) else float(sum(durations))
