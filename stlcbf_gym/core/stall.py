"""Stall detection and the tangential escape, for N robots (N = 1: the standalone filter).

A CBF shield can deadlock in a local minimum: with an obstacle on the straight line to
the goal, the STL barrier's gradient points into the obstacle, whose barrier forbids
exactly that direction, and the minimum-norm input is zero. The robot stops in front of
the obstacle, the STL row is relaxed (ladder rung 2) with a slack that grows as
``gamma_l(t)`` rises, and the task fails at its deadline.

Detection. A robot is *stopped* at a step when all of the following hold:

* it has an active goal: an active reach task (``F``, or the right side of an ``U``)
  with a ``dist(q) <= c`` predicate (holds between tasks and ``G`` tasks have none);
* its planar speed after the filter is below ``stall_speed`` (m/s);
* the STL slack is positive and not falling: ``slack_k > 0`` and
  ``slack_k >= slack_{k-1} - SLACK_TOL`` (it rises while ``gamma_l`` rises and stays
  flat once ``t*`` is passed; a robot that recovers lowers it).

It is *stalled* once it has been stopped at every step over at least ``stall_time`` s
(``t_k - t_first >= stall_time``, the sample times as the filter receives them). The
step at which that first holds is the first one reported ``stalled``.

Escape (``stall_escape``, off by default). From the step after a robot stalls,
``escape_speed`` (m/s) along the tangent of the obstacle surface near it is added to the
reference's planar velocity. The surface's normal is the sum of the unit normals
``(p - p_o) / |p - p_o|`` of the obstacles whose keep-out disc (``L + r_o + margin``)
lies within :data:`ESCAPE_RANGE` of the robot, each weighted by ``1 - gap / ESCAPE_RANGE``:
in front of one obstacle its tangent, in the notch between two touching obstacles the
direction along the pair, so that the robot follows the cluster's outline. The sense is
chosen when the robot stalls, towards the goal's side (counter-clockwise about the
obstacles on a tie, the goal straight behind them to within :data:`SENSE_TIE`, so that
rounding does not pick the side), and kept. The escape ends when the
straight segment from the robot to the goal clears the keep-out disc of every obstacle
near, when no obstacle is near any more, or when the goal is no longer active; a new
stall starts a new one. While a robot escapes, the filters' rung 2 drops the STL row
instead of weighting its slack (in a notch the weighted slack outweighs the bias and
holds the robot); the speed, obstacle, wall and wheel rows stay hard, so the bias is a
reference, never a bypass. A stall with no obstacle near (against a wall) has no escape.

The parameters are :class:`~stlcbf_gym.scenario.FilterSpec`'s ``stall_time``,
``stall_speed``, ``stall_escape`` and ``escape_speed`` (the scenario's ``filter:``).
"""
from __future__ import annotations

import numpy as np

#: Slack (m/s) the STL row may lose between two steps and still count as not falling:
#: rounding of the relaxed QP's solution.
SLACK_TOL = 1e-9
#: Time (s) two sample times may differ by and still count as ``stall_time`` apart.
TIME_TOL = 1e-9
#: m: obstacles whose keep-out disc lies within this of the robot's centre shape the
#: escape's tangent.
ESCAPE_RANGE = 0.5
#: The goal counts as straight behind the obstacles (a tie: counter-clockwise) when its
#: direction's component along the tangent is within this fraction of its distance:
#: rounding, which would otherwise pick the side (about 1e-14 on a symmetric approach).
SENSE_TIE = 1e-9


def reach_goals(tasks) -> np.ndarray:
    """Each task's first reach goal (T, 2) m: the place of its first ``dist(q) <= c``
    literal, NaN for a task without one (``G`` tasks, the left side of an ``U``)."""
    goals = np.full((len(tasks), 2), np.nan)
    for task in tasks:
        literals = task.literals
        if task.kind == "F" and literals.reach.any():
            goals[task.index] = literals.q[literals.reach][0]
    return goals


class StallMonitor:
    """Stall state of N robots over one mission.

    Args:
        n: robots N >= 1.
        goals: (T, 2) m, each task's first reach goal (NaN for a task without one).
        stall_time: s > 0. stall_speed: m/s > 0.
        escape: whether a stalled robot gets the tangential bias. escape_speed: m/s > 0.
        keep_out: ``L + margin`` (m), added to an obstacle's radius for its keep-out disc.

    Attributes:
        stalled: (N,) bool, the last :meth:`update`'s verdict.
        escaping: (N,) bool, whether the next step's reference gets the bias.
    """

    def __init__(self, n: int, goals: np.ndarray, stall_time: float, stall_speed: float, escape: bool,
                 escape_speed: float, keep_out: float):
        self.n, self.goals = n, np.asarray(goals, dtype=float).reshape(-1, 2)
        self._has_goal = ~np.isnan(self.goals[:, 0])
        self.stall_time, self.stall_speed = float(stall_time), float(stall_speed)
        self.escape, self.escape_speed, self.keep_out = bool(escape), float(escape_speed), float(keep_out)
        self.stalled = np.zeros(n, dtype=bool)
        self.escaping = np.zeros(n, dtype=bool)
        self._since = np.full(n, np.nan)      # time of the first step of the current stop, s
        self._stopping = False                # whether any robot is in a stop
        self._slack = np.zeros(n)             # the previous step's STL slack, m/s
        self._sense = np.ones(n)              # +1: counter-clockwise about the obstacle
        self._goal = np.zeros((n, 2))         # the goal the escape was started for, m

    def reset(self, index) -> None:
        """New episodes for robots ``index`` (an index array or a bool mask)."""
        self.stalled[index] = False
        self.escaping[index] = False
        self._since[index] = np.nan
        self._slack[index] = 0.0
        self._stopping = bool(np.isfinite(self._since).any())

    def goal(self, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each robot's active goal (N, 2) m and whether it has one (N,), from the
        active-task mask (N, T): the first active task with a reach goal."""
        with_goal = active & self._has_goal
        has = with_goal.any(axis=1)
        return self.goals[np.argmax(with_goal, axis=1)], has

    def bias(self, p: np.ndarray, active: np.ndarray, obstacles: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """The escape's planar velocity (N, 2) m/s, to add to the reference (zero where
        not escaping). Ends the escapes that are over (module docstring).

        Args: p (N, 2) m; active (N, T) bool; obstacles (N, K, 2) m; radii (N, K) m.
        """
        out = np.zeros((self.n, 2))
        if not self.escaping.any():
            return out
        goal, has = self.goal(active)
        rows = np.flatnonzero(self.escaping)
        normal, near = self._surface(p[rows], obstacles[rows], radii[rows])
        reach = radii[rows] + self.keep_out
        clear = _segment_distance(obstacles[rows], p[rows], goal[rows]) > reach      # (k, K)
        same = has[rows] & np.all(goal[rows] == self._goal[rows], axis=1)
        over = ~same | np.all(clear | ~near, axis=1) | ~near.any(axis=1)
        self.escaping[rows[over]] = False
        keep = ~over
        rows = rows[keep]
        out[rows] = self.escape_speed * self._sense[rows, None] * _left_of(normal[keep])
        return out

    def _surface(self, p: np.ndarray, obstacles: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The unit normal (k, 2) of the obstacle surface near each robot: the normals
        ``(p - p_o) / |p - p_o|`` of the obstacles within :data:`ESCAPE_RANGE` of their
        keep-out disc, weighted by ``1 - gap / ESCAPE_RANGE``; and which obstacles
        those are (k, K) (zero normal where there are none)."""
        offset = p[:, None] - obstacles                          # (k, K, 2)
        distance = np.linalg.norm(offset, axis=2)
        gap = distance - radii - self.keep_out
        near = gap < ESCAPE_RANGE
        weight = np.where(near, 1.0 - np.maximum(gap, 0.0) / ESCAPE_RANGE, 0.0)
        normal = np.einsum("ik,ikj->ij", weight / np.maximum(distance, 1e-12), offset)
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        return np.where(length > 1e-12, normal / np.maximum(length, 1e-12), 0.0), near

    def update(self, t: np.ndarray, speed: np.ndarray, slack: np.ndarray, active: np.ndarray, p: np.ndarray,
               obstacles: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Take in one step's result; returns ``stalled`` (N,) bool (and starts escapes).

        Args:
            t: (N,) s, the step's time. speed: (N,) m/s, planar speed of ``u_safe``.
            slack: (N,) m/s, the STL slack. active: (N, T) bool, the active tasks.
            p: (N, 2) m. obstacles: (N, K, 2) m and radii: (N, K) m, at time t.
        """
        slack, previous = np.array(slack, dtype=float), self._slack  # a copy, for the next step's test
        self._slack = slack
        slow = (speed < self.stall_speed) & (slack > 0.0)
        if not (self._stopping or slow.any()):  # no robot stopped: the usual case
            self.stalled = np.zeros(self.n, dtype=bool)
            return self.stalled.copy()
        goal, has = self.goal(active)
        stopped = has & slow & (slack >= previous - SLACK_TOL)
        self._since = np.where(stopped, np.where(np.isnan(self._since), t, self._since), np.nan)
        self._stopping = bool(stopped.any())
        stalled = stopped & (t - self._since >= self.stall_time - TIME_TOL)
        self.stalled = stalled
        if self.escape and stalled.any() and obstacles.shape[1]:
            self._start_escape(np.flatnonzero(stalled), goal, p, obstacles, radii)
        return stalled.copy()

    def _start_escape(self, rows: np.ndarray, goal: np.ndarray, p: np.ndarray, obstacles: np.ndarray,
                      radii: np.ndarray) -> None:
        """Start the escape of stalled robots ``rows`` (k,) with an obstacle near: keep
        the goal and choose the sense (module docstring)."""
        normal, near = self._surface(p[rows], obstacles[rows], radii[rows])
        found = near.any(axis=1)
        rows, normal = rows[found], normal[found]
        to_goal = goal[rows] - p[rows]
        along = np.einsum("ij,ij->i", _left_of(normal), to_goal)
        self._sense[rows] = np.where(along < -SENSE_TIE * np.linalg.norm(to_goal, axis=1), -1.0, 1.0)
        self._goal[rows] = goal[rows]
        self.escaping[rows] = True


def _left_of(normal: np.ndarray) -> np.ndarray:
    """``normal`` (k, 2) turned by +90 degrees: the counter-clockwise tangent."""
    return np.stack([-normal[:, 1], normal[:, 0]], axis=1)


def _segment_distance(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (k, K) m from the points c (k, K, 2) to the segments a-b (k, 2 each)."""
    ab = (b - a)[:, None]
    length2 = np.sum(ab * ab, axis=2)
    s = np.clip(np.sum((c - a[:, None]) * ab, axis=2) / np.maximum(length2, 1e-24), 0.0, 1.0)
    return np.linalg.norm(a[:, None] + s[..., None] * ab - c, axis=2)
