"""An independent oracle for the mission's compiled update (stlcbf_gym.core.mission):
the events and the folded robustness of one robot, by METHOD.md §3's rules in plain
Python (tests/core_replay.py drives it beside the batch)."""
from __future__ import annotations

import math

import numpy as np

from stlcbf_gym.core.tasks import Task, TaskLayout, task_row
from stlcbf_gym.mission import Mission
from stlcbf_gym.stl import Formula
from stlcbf_gym.stl.formula import literal_value
from stlcbf_gym.stl.monitor import TIME_TOL


class ReferenceMission:
    """Task activation, satisfaction and failure of one robot over one episode, and its
    robustness: METHOD.md §3's rules written out in plain Python, task by task (the
    per-robot code the package had before its mission became a batch of one).

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment).
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float):
        layout = TaskLayout(formula, places, eta)  # the tasks themselves (what is checked is the events)
        self.tasks, self.entries, self.sequence = layout.tasks, layout.entries, layout.sequence
        # per task, its literals as plain floats (qx, qy, sign, c); per entry, how a sample folds in
        self._lits = [[(float(q[0]), float(q[1]), float(sign), float(c))
                       for q, sign, c in zip(t.literals.q, t.literals.sign, t.literals.c)] for t in self.tasks]
        self._folds = [(e.kind, e.main, e.hold, e.formula.a - TIME_TOL, e.formula.b + TIME_TOL)
                       for e in self.entries]
        self.reset()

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

    # the state derived from the events on the Task objects: the package's own definitions
    # (what the replay checks is the events, and these against the batch's array versions)
    active_tasks, current, failed, completed, decided = (
        Mission.active_tasks, Mission.current, Mission.failed, Mission.completed, Mission.decided)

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
