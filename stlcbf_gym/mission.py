"""The mission of one robot: :class:`~stlcbf_gym.core.mission.BatchMission` with N = 1 (its
module docstring gives the rules: which temporal task is active, satisfied or failed,
METHOD.md §3, §9), with each event also written on its :class:`~stlcbf_gym.core.tasks.Task`.

This class is shared by the safety filter (switching ``o_l``) and the environment
(reward, termination, reports), so both agree on every event; the batched engine runs
the same code for N robots.
"""
from __future__ import annotations

import numpy as np

from .core.mission import BatchMission
from .core.tasks import Task
from .stl import Formula


class Mission:
    """Task activation, satisfaction and failure over one episode, and its robustness.

    Args: formula, places, eta: as :class:`~stlcbf_gym.core.tasks.TaskLayout`.

    Attributes:
        tasks: the barrier-carrying tasks, with the episode's event times.
        entries: the temporal tasks as written. sequence: the sequenced tasks in order.
        batch: the :class:`~stlcbf_gym.core.mission.BatchMission` of one robot behind it.
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float):
        self.batch = BatchMission(formula, places, eta, 1)
        self.tasks: list[Task] = self.batch.tasks
        self.entries = self.batch.entries
        self.sequence = [self.tasks[i] for i in self.batch._sequence]
        self._G = [task for task in self.tasks if task.kind == "G"]
        self._t, self._p = np.zeros(1), np.zeros((1, 2))
        self._robot, self._activated = np.zeros(1, dtype=np.int64), np.zeros((1, len(self.tasks)), dtype=bool)
        self.reset()

    def reset(self) -> None:
        self.batch.reset(slice(None))
        for task in self.tasks:
            task.activated_at = task.satisfied_at = task.failed_at = None

    def inner_robustness(self, p: np.ndarray) -> list[float]:
        """Exact robustness (m) of every task's inner formula at p (2,), one float per task
        (min over the conjunction's literals, +inf for ``true``)."""
        return self.batch.inner_robustness(np.asarray(p, dtype=float)[None])[0].tolist()

    def update(self, t: float, p: np.ndarray) -> list[Task]:
        """Advance to the sample at time t (s) with the robot at p (2,) (call it at every
        sample, from t = 0). Returns the tasks activated by this call (their barriers must
        be built now): the ``G`` tasks, then the sequenced ones in activation order."""
        self._t[0] = t
        self._p[0] = p
        self._activated.fill(False)
        b = self.batch
        b._advance(self._robot, self._t, self._p, self._activated)
        activated = self._activated[0]
        for task, act, sat, fail in zip(self.tasks, b._act[:, 0].tolist(), b._sat[:, 0].tolist(), b._fail[:, 0].tolist()):
            task.activated_at = None if act != act else act
            task.satisfied_at = None if sat != sat else sat
            task.failed_at = None if fail != fail else fail
        return [task for task in self._G if activated[task.index]] + \
            [task for task in self.sequence if activated[task.index]]

    @property
    def active_tasks(self) -> list[Task]:
        return [t for t in self.tasks if t.active]

    # the state, read off the events on the Task objects (plain floats: no numpy call per query)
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
        return any(task.failed_at is not None for task in self.tasks)

    @property
    def completed(self) -> bool:
        """Every task's events happened: each ``F``/``U`` met in its window, each ``G`` window over."""
        return all(task.satisfied_at is not None for task in self.tasks)

    @property
    def decided(self) -> bool:
        return self.failed or self.completed

    @property
    def robustness(self) -> float:
        """rho(formula, 0) (m) on the samples so far: what the monitor gives for that trajectory."""
        return min(self.batch._rho[:, 0].tolist())

    @property
    def satisfied(self) -> bool:
        """The one definition of satisfaction: robustness > 0 on the samples so far."""
        return self.robustness > 0.0

    def table(self) -> list[dict]:
        """One row per temporal task, in the formula's written order
        (:func:`~stlcbf_gym.core.tasks.task_row`)."""
        return self.batch.table(0)
