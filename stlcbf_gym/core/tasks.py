"""A mission's tasks, as both missions (:class:`~stlcbf_gym.mission.Mission`, one robot, and
:class:`~stlcbf_gym.core.mission.BatchMission`, N) lay them out (METHOD.md §3, §9).

The mission is the top-level conjunction of the formula's temporal tasks. Each ``F`` or
``G`` task is one barrier-carrying :class:`Task`; a ``psi1 U[a,b] psi2`` is two, the right
side as an ``F`` and the left side as a ``G`` over ``[0, b]`` (``until_of`` set).
:class:`Entry` is a temporal task as written, as it is reported (:func:`task_row`);
:class:`Literals` a task's inner formula, a conjunction of distance literals.
:class:`TaskLayout` builds them from a formula and stacks their literals and entries as
arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..stl import Always, And, Eventually, Formula, Not, Predicate, TrueFormula, Until, tasks
from ..stl.formula import literal, literal_sup
from ..stl.monitor import TIME_TOL  # s, for comparing sample times k * dt with window bounds


class Literals:
    """A conjunction of distance literals ``h_i(p) = s_i (c_i - ||p - q_i||)``
    (:func:`stlcbf_gym.stl.formula.literal_value`, the predicates' own definition).

    ``dist(q) <= c`` has ``s = +1`` (a *reach* literal), ``dist(q) >= c`` or a negated
    reach literal has ``s = -1``. ``h_psi`` of the conjunction is the smooth minimum of
    the literals with sharpness ``eta`` (exact for one literal), a lower bound of their
    minimum; :class:`~stlcbf_gym.core.mission.BatchMission` computes it, with its gradient,
    its linearisation loss and the remaining distance, for every task at once. Arrays:
    places ``q`` (n, 2) m, signs (n,), thresholds (n,) m.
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
        self.reach = self.sign > 0
        #: sup of h_psi over the plane, m (min of the literals' sups: an upper bound).
        self.h_opt = float(min((literal_sup(s, c) for s, c in zip(self.sign, self.c)), default=math.inf))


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
        index: position in :attr:`TaskLayout.tasks`. name: ``phi_<i>`` (``i`` = the temporal
            task's position in the formula as written), ``phi_<i>_hold`` for the left side
            of an until. text: the STL text of the temporal task it comes from.
        kind: ``"F"`` (eventually, or the right side of an until), ``"G"`` (always, or
            the left side of an until, which then has ``until_of`` set).
        a, b: window, s. literals: its inner formula.
        entry: index in :attr:`TaskLayout.entries` of the temporal task it belongs to.
        activated_at, satisfied_at, failed_at: event times, s, or None: those of the
            one robot of a :class:`~stlcbf_gym.mission.Mission`, None in a batch's template.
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
        main: index in :attr:`TaskLayout.tasks` of its barrier task (the right side for ``U``).
        hold: index of the left side's task for ``U``, else None.
    """

    name: str
    kind: str
    formula: Eventually | Always | Until
    main: int
    hold: int | None = None


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class TaskLayout:
    """The tasks and entries of a formula, and their literals and entries stacked as arrays.

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment).
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.

    Attributes:
        tasks: the barrier-carrying tasks (T). entries: the temporal tasks as written (E).
        sequence: the sequenced (``F``) tasks in order of deadline ``b`` (then index).
        _q (L, 2) m, _sign (L,), _c (L,) m: the literal rows of all tasks;
        _members (T, W): each task's literals, padded with the index L of a +inf sentinel
        (``true`` and shorter conjunctions). Per entry: ``_main``, ``_left`` (the left
        side of a ``U``, else the index T of a +inf pseudo-task), ``_always`` (G),
        windows ``_a``, ``_b`` (s) widened by ``TIME_TOL``.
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
