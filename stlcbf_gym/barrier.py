"""The time-varying STL barrier ``b(x, t)`` of one robot:
:class:`~stlcbf_gym.core.barrier.BatchBarrier` with N = 1 (its module docstring gives the
construction: Lindemann's ``gamma``, the smooth minimum, switching and the paper's
adaptive deadline, METHOD.md §3-4), over the tasks of a :class:`~stlcbf_gym.mission.Mission`.

The methods take the tasks they work on as a list of :class:`~stlcbf_gym.core.tasks.Task`
(the safety filter passes the mission's active ones) and plain floats; the batched engine
runs the same code for N robots.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core.barrier import MODES, BatchBarrier
from .core.tasks import Task
from .mission import Mission

__all__ = ["MODES", "STLBarrier", "TaskBarrier"]


@dataclass(frozen=True)
class TaskBarrier:
    """One task's ``gamma`` as its last build left it (times s, values m, slope m/s):
    ``gamma(t) = gamma_0 + slope (t - t_k)`` before ``t_star``, ``gamma_inf`` after."""

    t_k: float
    t_star: float
    gamma_0: float
    gamma_inf: float
    slope: float
    at_risk: bool
    P_c: int


class STLBarrier:
    """Builds and evaluates ``b(x, t)`` over tasks of one robot's mission.

    Args:
        mission: the robot's mission (its tasks; its batch of one carries the state).
        mode: ``"adaptive"`` or ``"fixed"``.
        eta: smooth-minimum sharpness, 1/m. b0: build margin, m.
        P_i, P_r, P_c_floor: the adaptive deadline's percentages.

    Attributes:
        batch: the :class:`~stlcbf_gym.core.barrier.BatchBarrier` of one robot behind it.
        t_star, P_c, at_risk: (T,) per task of ``mission.tasks``, as the last build left them.
    """

    def __init__(self, mission: Mission, mode: str, eta: float, b0: float, P_i: float, P_r: float,
                 P_c_floor: float):
        self.batch = BatchBarrier(mission.batch, mode, eta, b0, P_i, P_r, P_c_floor)
        self.mission, self.mode, self.eta, self.b0 = mission, mode, eta, b0
        self.P_c_max = self.batch.P_c_max
        self._row = np.zeros(1, dtype=np.int64)
        self._mask = np.zeros((len(mission.tasks), 1), dtype=bool)
        self._indices: list[int] = []
        self._index = np.zeros(0, dtype=np.int64)  # the same, as an array
        self._t, self._p, self._v, self._step = np.zeros(1), np.zeros((1, 2)), np.zeros(1), np.zeros(1)

    t_star = property(lambda self: self.batch._gamma[1, :, 0])
    P_c = property(lambda self: self.batch._P_c[:, 0])
    at_risk = property(lambda self: self.batch._at_risk[:, 0])

    def reset(self) -> None:
        self.batch.reset(slice(None))

    def task_barrier(self, index: int) -> TaskBarrier:
        """The ``gamma`` of task ``index`` (of ``mission.tasks``) as its last build left it."""
        batch = self.batch
        return TaskBarrier(*batch._gamma[:, index, 0].tolist(), bool(batch._at_risk[index, 0]),
                           int(batch._P_c[index, 0]))

    def _select(self, tasks: list[Task]) -> np.ndarray:
        """The mask (T, 1) of ``tasks`` (kept while the list's indices stay the same)."""
        indices = [task.index for task in tasks]
        if indices != self._indices:
            self._indices, self._index = indices, np.array(indices, dtype=np.int64)
            self._mask[:] = False
            self._mask[indices, 0] = True
        return self._mask

    def _point(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._t[0] = t
        self._p[0] = p
        return self._t, self._p

    def build(self, tasks: Task | list[Task], t: float, p: np.ndarray, v_max: float) -> None:
        """(Re)build the ``gamma`` of a task, or of a list of tasks, at time t (s) from position
        p (2,) with limit v_max (m/s). A rebuild keeps the task's ``P_c``; :meth:`reset`
        starts every task's at 0."""
        mask = self._select([tasks] if isinstance(tasks, Task) else tasks)
        if mask.any():
            self._v[0] = v_max
            self.batch._build(self._row, mask, *self._point(t, p), self._v)

    def rebuild_adaptive(self, tasks: list[Task], t: float, p: np.ndarray, v_max: float) -> None:
        """Rebuild every ``F`` task of ``tasks`` (adaptive mode only; no-op in fixed mode)."""
        mask = self.batch.adaptive_tasks(self._select(tasks))
        if mask.any():
            self._v[0] = v_max
            self.batch._build(self._row, mask, *self._point(t, p), self._v)

    def increment_counter(self, tasks: list[Task]) -> None:
        """P_c += 1 for every ``F`` task of ``tasks``, unless that would cross the floor."""
        self.batch._increment(self._row, self._select(tasks))

    def evaluate(self, tasks: list[Task], t: float, p: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """Composite barrier over ``tasks`` at (p (2,) m, t s).

        Returns:
            b (m; +inf with no task), db/dp (2,), db/dt (m/s), and the per-task ``b_l``
            (n_tasks,), in the order of ``tasks``.
        """
        return self.evaluate_with_loss(tasks, t, p, 0.0)[:4]

    def linearisation_loss(self, tasks: list[Task], t: float, p: np.ndarray, step: float) -> float:
        """How far ``b`` can fall below its linear prediction over one step that moves the
        robot at most ``step`` m (m; :meth:`BatchBarrier.linearisation_loss`)."""
        return self.evaluate_with_loss(tasks, t, p, step)[4]

    def evaluate_with_loss(self, tasks: list[Task], t: float, p: np.ndarray, step: float):
        """:meth:`evaluate` and :meth:`linearisation_loss` at once: b, db/dp, db/dt, b_tasks, loss."""
        mask = self._select(tasks)
        self._step[0] = step
        b, db_dp, db_dt, b_l, loss = self.batch._evaluate(self._row, *self._point(t, p), self._step, mask)
        return b.item(), db_dp[0], db_dt.item(), b_l[0, self._index], loss.item()
