"""Mission bookkeeping: which temporal task is active, satisfied or failed (METHOD.md §3, §9),
for N robots over one shared formula; the single robot's :class:`~stlcbf_gym.mission.Mission`
is this with N = 1.

The mission is the top-level conjunction of the formula's temporal tasks
(:class:`~stlcbf_gym.core.tasks.TaskLayout`):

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

A failure does not freeze the other tasks: each event follows its own rule at every
sample (the env ends the episode on a failure). Events use the exact robustness of the
inner formula (the monitor's, with its strict ``> 0``); the barrier uses the smooth
lower bound ``h_psi`` of :class:`~stlcbf_gym.core.tasks.Literals`.

Alongside, every sample is folded into the robustness of each temporal task at time 0
(F: max, G: min, U: max-min over its window, as the monitor defines them), so
:attr:`BatchMission.robustness` is what :func:`stlcbf_gym.stl.monitor.robustness` gives
on the trajectory so far, and :attr:`BatchMission.satisfied` is that robustness ``> 0``:
the one definition of satisfaction. The *phase duration* of an ``F`` or ``U`` task is
its satisfaction time minus its activation time; the mission's *total time* is the sum
of those (what Table I reports).

The per-robot state: event times ``activated_at``, ``satisfied_at``, ``failed_at`` (N, T)
s (``nan`` for none), the index of each robot's next sequenced task, and the monitor's
folded robustness per entry; one compiled pass per robot over its tasks advances it
(:func:`_advance`). Literals of all tasks are stacked (L of them); ``_members`` (W, T)
gathers each task's literals, padded with a sentinel row (+inf for minima, 0 for maxima
and weights), as :class:`~stlcbf_gym.core.tasks.TaskLayout` lays them out.

Layout: the state is stored task-major, (T, N) and (E, N), so that the reductions over
tasks and literals run over the leading axis (contiguous rows, one vector op each); the
public attributes are (N, T) views of it.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..stl import Formula
from ..stl.formula import CENTRE_DISTANCE, literal_value
from ..stl.monitor import TIME_TOL  # s
from .tasks import TaskLayout, task_row


def _none_if_nan(x: float) -> float | None:
    return None if np.isnan(x) else float(x)


_PER_ROBOT = {"t": ((), "s"), "p": ((2,), "m"), "v_max": ((), "m/s"), "step": ((), "m")}


def robot_mask(n: int, robots) -> np.ndarray:
    """``robots`` checked as a bool mask (n,)."""
    robots = np.asarray(robots)
    if robots.shape != (n,) or robots.dtype != bool:
        raise ValueError(f"robots must be a bool mask of shape ({n},), got {robots.dtype} array of shape "
                         f"{robots.shape}")
    return robots


def select(n: int, robots, **arrays) -> list:
    """[rows, *arrays[rows]]: the robots of the bool mask ``robots`` (n,) as an index array
    (None: all, as a slice, so that indexing gives views), and the per-robot arrays, each
    checked for its shape (t (n,) s, p (n, 2) m, v_max (n,) m/s, step (n,) m)."""
    rows = slice(None) if robots is None else np.flatnonzero(robot_mask(n, robots))
    out = [rows]
    for name, value in arrays.items():
        tail, unit = _PER_ROBOT[name]
        value = np.asarray(value, dtype=float)
        if value.shape != (n, *tail):
            raise ValueError(f"{name} must have shape {(n, *tail)} (one per robot, {unit}), got {value.shape}")
        out.append(value[rows])
    return out


def _column(values) -> np.ndarray:
    return np.asarray(values)[:, None]


class BatchMission:
    """Task activation, satisfaction and failure of N robots, and their robustness.

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment), shared.
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.
        n: number of robots N (>= 1).

    Attributes:
        tasks: the template task list of :class:`~stlcbf_gym.core.tasks.TaskLayout` (T
            tasks; the events are the arrays below: a batch leaves the Task objects' event
            fields alone).
        entries: the temporal tasks as written (E of them).
        activated_at, satisfied_at, failed_at: (N, T) s, ``nan`` = not (yet).
        active: (N, T) bool, activated and neither satisfied nor failed (``o_l = 1``);
            kept by :meth:`update` and :meth:`reset`.
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float, n: int):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n (the number of robots) must be an integer >= 1, got {n!r}")
        template = TaskLayout(formula, places, eta)
        self.n, self.eta = int(n), float(eta)
        self.tasks, self.entries = template.tasks, template.entries
        self.T = T = len(self.tasks)
        tasks = self.tasks
        # the stacked literals' centre x, y (m), sign and threshold (m), (4, L), for the
        # compiled passes; as columns (L, 1) for the array code; each task's members (W, T)
        # padded with L
        self._lit = np.ascontiguousarray(np.vstack([template._q[:, 0], template._q[:, 1], template._sign, template._c]))
        self._qx, self._qy, self._sign, self._c = (row[:, None] for row in self._lit)  # (constants: never written)
        self._members = template._members.T.copy()  # (W, T): reductions over members run over axis 0
        count = np.array([t.literals.n for t in tasks])
        #: every task is one literal, in order: per-task arrays are the per-literal ones
        self._one_each = bool((count == 1).all())
        self._multi = count >= 2  # (T,): the smooth minimum's own bend applies
        self._every = np.ones((1, 1), dtype=bool)  # ``tasks`` of a pass over every task
        # the tasks' and entries' constants of the compiled update (:func:`_advance`)
        is_G = np.array([t.kind == "G" for t in tasks])
        has_until = np.array([t.until_of is not None for t in tasks])
        self._sequence = np.array([t.index for t in template.sequence], dtype=np.int64)
        self._always = _column(template._always)  # (E, 1)
        self._advance_constants = (
            self._lit[0], self._lit[1], self._lit[2], self._lit[3],
            self._members, is_G, np.array([t.a for t in tasks], dtype=float),
            np.array([t.b - TIME_TOL for t in tasks]), np.array([t.b + TIME_TOL for t in tasks]), has_until,
            np.array([t.index if t.until_of is None else t.until_of for t in tasks], dtype=np.int64), self._sequence,
            template._main.astype(np.int64), template._left.astype(np.int64), template._always.astype(np.bool_),
            template._a.astype(float), template._b.astype(float), bool(has_until.any()))
        E = len(self.entries)
        self._act, self._sat, self._fail = (np.full((T, self.n), np.nan) for _ in range(3))
        self._active = np.zeros((T, self.n), dtype=bool)
        self._next = np.zeros(self.n, dtype=np.int64)
        self._all = np.arange(self.n)
        self._rho, self._prefix, self._left_until = (np.empty((E, self.n)) for _ in range(3))
        self.reset(slice(None))

    def reset(self, index) -> None:
        """Start new episodes for robots ``index`` (int array (k,), bool mask (N,) or slice)."""
        for events in (self._act, self._sat, self._fail):
            events[:, index] = np.nan
        self._active[:, index] = False
        self._next[index] = 0
        self._rho[:, index] = np.where(self._always, np.inf, -np.inf)
        self._prefix[:, index] = np.inf
        self._left_until[:, index] = np.inf

    activated_at = property(lambda self: self._act.T)
    satisfied_at = property(lambda self: self._sat.T)
    failed_at = property(lambda self: self._fail.T)
    active = property(lambda self: self._active.T)

    # ------------------------------------------------------------ literals (task-major)
    def _geometry(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p - q per literal and robot: dx, dy (L, k) m and the distance (L, k) m, p (k, 2)."""
        dx = p[:, 0] - self._qx
        dy = p[:, 1] - self._qy
        return dx, dy, np.sqrt(dx * dx + dy * dy)

    def _per_task(self, per_literal: np.ndarray, fill: float) -> np.ndarray:
        """(L, k) per literal -> (W, T, k) per task member, padding with ``fill``."""
        pad = np.full((1, per_literal.shape[1]), fill)
        return np.concatenate([per_literal, pad])[self._members]

    def _inner(self, p: np.ndarray) -> np.ndarray:
        """Exact robustness of every task's inner formula (T, k) m at p (k, 2)."""
        h = literal_value(self._sign, self._c, self._geometry(p)[2])
        return h if self._one_each else self._per_task(h, np.inf).min(axis=0)

    def _smooth(self, p: np.ndarray, step: np.ndarray | None = None, tasks: np.ndarray | None = None):
        """Each task's smooth ``h_psi`` (T, k) m and its gradient dh/dx, dh/dy (T, k) at p (k,
        2) m (h = +inf and gradient 0 for ``true``); with ``step`` (k,) m also each task's
        linearisation loss (T, k) m for moves of at most ``step``, else None. With ``tasks``
        (T, k) bool, only those (the others' entries 0). One compiled pass
        (:func:`_smooth_tasks`)."""
        k = len(p)
        out = np.empty((4, self.T, k))
        _smooth_tasks(self._lit, self._members, self._multi, self.eta, np.ascontiguousarray(p, dtype=float),
                      np.zeros(k) if step is None else np.ascontiguousarray(step, dtype=float), step is not None,
                      self._every if tasks is None else tasks, tasks is not None, out)
        return out[0], out[1], out[2], None if step is None else out[3]

    def _remaining(self, p: np.ndarray) -> np.ndarray:
        """Delta s (T, k) m at p (k, 2) m (:func:`_remaining_tasks`)."""
        out = np.empty((self.T, len(p)))
        _remaining_tasks(self._lit, self._members, np.ascontiguousarray(p, dtype=float), out)
        return out

    # ------------------------------------------------------------ literals (robot-major API)
    def inner_robustness(self, p: np.ndarray) -> np.ndarray:
        """Exact robustness (m) of every task's inner formula at positions p (k, 2): (k, T).

        Min over the conjunction's literals, +inf for ``true`` (``sqrt(dx*dx + dy*dy)``, as
        :func:`stlcbf_gym.stl.monitor.robustness_signal` computes it)."""
        return self._inner(np.asarray(p, dtype=float)).T

    def literal_values(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each task's smooth ``h_psi`` (k, T) m and ``dh_psi/dp`` (k, T, 2) at p (k, 2)."""
        h, gx, gy, _ = self._smooth(np.asarray(p, dtype=float))
        return h.T, np.stack([gx.T, gy.T], axis=-1)

    def remaining_distance(self, p: np.ndarray) -> np.ndarray:
        """Delta s (k, T) m at p (k, 2): each task's distance to its farthest reach goal's
        centre plus how far any avoid literal is violated (:func:`_remaining_tasks`)."""
        return self._remaining(np.asarray(p, dtype=float)).T

    def linearisation_loss(self, p: np.ndarray, step: np.ndarray) -> np.ndarray:
        """How far each task's ``h_psi(p + D)`` can fall below its linear prediction for
        ``|D| <= step``: (k, T) m at p (k, 2), step (k,) m (:func:`_smooth_tasks`)."""
        return self._smooth(np.asarray(p, dtype=float), np.asarray(step, dtype=float))[3].T

    # ------------------------------------------------------------ events
    def update(self, t: np.ndarray, p: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """Advance robots (all, or those of the bool mask (N,)) to the sample at t (N,) s with
        positions p (N, 2) m (the module docstring's rules). Call it at every sample, from
        t = 0.

        Returns activated (N, T) bool: tasks activated by this call (their barriers must be
        built now); False for robots outside ``robots``.
        """
        rows, t, p = select(self.n, robots, t=t, p=p)
        activated = np.zeros((self.n, self.T), dtype=bool)
        self._advance(self._all if robots is None else rows, np.ascontiguousarray(t), np.ascontiguousarray(p),
                      activated)
        return activated

    def _advance(self, robots: np.ndarray, t: np.ndarray, p: np.ndarray, activated: np.ndarray) -> None:
        """:meth:`update` without its checks, for callers that hold the arrays already:
        robots (k,) int64, t (k,) s, p (k, 2) m, contiguous float64; ``activated`` (N, T)
        bool is set (not cleared) where a task is activated."""
        _advance(robots, t, p, *self._advance_constants, self._act, self._sat, self._fail, self._active, self._next,
                 self._rho, self._prefix, self._left_until, activated)

    # ------------------------------------------------------------ state
    @property
    def current(self) -> np.ndarray:
        """(N,) int: index into ``tasks`` of the first sequenced task not yet satisfied (the
        active one, or else the next to activate), -1 if none (:attr:`Mission.current`)."""
        if len(self._sequence) == 0:
            return np.full(self.n, -1, dtype=np.int64)
        open_ = np.isnan(self._sat[self._sequence])  # (S, N)
        return np.where(open_.any(axis=0), self._sequence[open_.argmax(axis=0)], -1)

    @property
    def failed(self) -> np.ndarray:
        """(N,) bool: a sequenced task missed its window or a ``G`` side was violated."""
        return (~np.isnan(self._fail)).any(axis=0)

    @property
    def completed(self) -> np.ndarray:
        """(N,) bool: every task's events happened."""
        return ~np.isnan(self._sat).any(axis=0)

    @property
    def decided(self) -> np.ndarray:
        return self.failed | self.completed

    @property
    def robustness(self) -> np.ndarray:
        """(N,) m: rho(formula, 0) on each robot's samples so far."""
        return self._rho.min(axis=0)

    @property
    def satisfied(self) -> np.ndarray:
        """(N,) bool: robustness > 0 on the samples so far."""
        return self.robustness > 0.0

    def table(self, i: int) -> list[dict]:
        """Robot i's report: one row per temporal task, in written order (:func:`~stlcbf_gym.core.tasks.task_row`)."""
        return [task_row(entry, float(self._rho[j, i]), _none_if_nan(self._act[entry.main, i]),
                         _none_if_nan(self._sat[entry.main, i]), bool(self._left_until[j, i] > 0.0))
                for j, entry in enumerate(self.entries)]


@numba.njit(cache=True, nogil=True)
def _smooth_tasks(lit, members, multi, eta, p, step, with_loss, tasks, only, out):
    """Each task's smooth ``h_psi``, its gradient and (``with_loss``) its linearisation loss
    at every robot's p (k, 2) m, into out (4, T, k) = h, dh/dx, dh/dy, loss (0 without
    ``with_loss``), as :class:`~stlcbf_gym.core.tasks.Literals` defines them: literal L_j
    (``lit`` (4, L): centre (qx, qy)_j m, sign_j, threshold c_j m) has
    ``h_j = sign_j (c_j - d_j)`` and gradient ``-sign_j (p - q_j) / max(d_j, CENTRE_DISTANCE)``;
    a task is the smooth minimum (sharpness eta, 1/m) of its ``members`` (W, T) (index
    ``L`` pads; ``true``: +inf, gradient 0). The loss for moves of at most step (k,) m: the
    largest bend ``min(step^2 / (2 (d - step)), 2 step)`` (2 step within ``step`` of the
    centre) of the task's reach literals (sign +1), plus ``eta step^2 (1 - |grad|^2)_+ / 2``
    for a conjunction (``multi`` (T,)). With ``only``, the tasks of the mask ``tasks``
    (T, k) alone (the others' entries 0)."""
    W, T = members.shape
    qx, qy, sign, c = lit[0], lit[1], lit[2], lit[3]
    L = qx.shape[0]
    h, gx, gy, loss = out[0], out[1], out[2], out[3]
    value = np.empty(W)
    wx = np.empty(W)
    wy = np.empty(W)
    for r in range(p.shape[0]):
        px, py, s = p[r, 0], p[r, 1], step[r]
        for t in range(T):
            if only and not tasks[t, r]:
                h[t, r], gx[t, r], gy[t, r], loss[t, r] = 0.0, 0.0, 0.0, 0.0
                continue
            low, bend, count = np.inf, 0.0, 0
            for w in range(W):
                j = members[w, t]
                if j == L:  # the pad
                    value[w], wx[w], wy[w] = np.inf, 0.0, 0.0
                    continue
                count += 1
                dx, dy = px - qx[j], py - qy[j]
                d = math.sqrt(dx * dx + dy * dy)
                value[w] = sign[j] * (c[j] - d)
                scale = -sign[j] / (d if d > CENTRE_DISTANCE else CENTRE_DISTANCE)
                wx[w], wy[w] = scale * dx, scale * dy
                low = value[w] if value[w] < low else low
                if with_loss and sign[j] > 0:
                    room = d - s
                    curve = s * s / (2.0 * max(room, 1e-12)) if room > 0.0 else 2.0 * s
                    curve = min(curve, 2.0 * s)
                    bend = curve if curve > bend else bend
            if count == 0:  # ``true``
                h[t, r], gx[t, r], gy[t, r], loss[t, r] = np.inf, 0.0, 0.0, 0.0
                continue
            if count == 1:  # the literal itself (the smooth minimum's weights 1 and 0 exactly)
                g0 = g1 = 0.0
                for w in range(W):
                    if members[w, t] != L:
                        g0, g1 = wx[w], wy[w]
                h[t, r], gx[t, r], gy[t, r] = low, g0, g1
            else:
                total = 0.0
                for w in range(W):
                    value[w] = math.exp(-eta * (value[w] - low))
                    total += value[w]
                g0 = g1 = 0.0
                for w in range(W):
                    weight = value[w] / total
                    g0 += weight * wx[w]
                    g1 += weight * wy[w]
                h[t, r], gx[t, r], gy[t, r] = low - math.log(total) / eta, g0, g1
            if with_loss and multi[t]:
                bend += eta * s * s * max(0.0, 1.0 - (g0 * g0 + g1 * g1)) / 2.0
            loss[t, r] = bend


@numba.njit(cache=True, nogil=True)
def _remaining_tasks(lit, members, p, out):
    """Each task's Delta s at every robot's p (k, 2) m, into out (T, k) m: the distance to
    the centre of its farthest reach literal (sign +1; 0 if none) plus the largest
    violation ``max(sign (d - c), 0)`` of its avoid literals (``lit`` (4, L) and
    ``members`` (W, T) as :func:`_smooth_tasks` reads them; 0 for ``true``)."""
    W, T = members.shape
    L = lit.shape[1]
    for r in range(p.shape[0]):
        for t in range(T):
            far = violated = 0.0
            for w in range(W):
                j = members[w, t]
                if j == L:
                    continue
                dx, dy = p[r, 0] - lit[0, j], p[r, 1] - lit[1, j]
                d = math.sqrt(dx * dx + dy * dy)
                if lit[2, j] > 0:
                    far = d if d > far else far
                else:
                    v = lit[2, j] * (d - lit[3, j])
                    violated = v if v > violated else violated
            out[t, r] = far + violated


@numba.njit(cache=True, nogil=True)
def _advance(robots, t, p, qx, qy, sign, c, members, is_G, a, b_lo, b_hi, has_until, until_of, sequence, e_main,
             e_left, e_always, e_a, e_b, any_until, act, sat, fail, active, nxt, rho, prefix, left_until, activated):
    """Advance robot ``robots[i]`` to the sample at ``t[i]`` s, position ``p[i]`` (2,) m (the
    module docstring's rules), in place: event times act, sat, fail (T, N) s (NaN: none),
    ``active`` (T, N), the next sequenced task ``nxt`` (N,), the entries' folded robustness
    ``rho``, the until's left-side ``prefix`` minimum and ``left_until`` (its minimum up to
    the right side's satisfaction) (E, N); ``activated[robots[i], task]`` marks the tasks
    activated now.

    Literals (L): centres (qx, qy), sign, threshold c; ``members`` (W, T) each task's
    (index L pads). Tasks (T): is_G, window a, ``b_lo = b - TIME_TOL``, ``b_hi = b +
    TIME_TOL`` s, has_until (a U's left side) and ``until_of`` (its right side; itself
    otherwise); ``sequence`` the sequenced tasks in activation order. Entries (E): the
    main task, the left side (T: none), always (G), windows e_a, e_b widened by TIME_TOL.
    """
    W, T = members.shape
    L, E, n_seq = qx.shape[0], e_main.shape[0], sequence.shape[0]
    values = np.empty(T)
    rest = np.empty(T, dtype=np.bool_)
    for i in range(robots.shape[0]):
        r, now = robots[i], t[i]
        # the exact robustness of every task's inner formula: min over its literals (+inf: true)
        for task in range(T):
            low = np.inf
            for w in range(W):
                j = members[w, task]
                if j == L:
                    continue
                dx, dy = p[i, 0] - qx[j], p[i, 1] - qy[j]
                value = sign[j] * (c[j] - math.sqrt(dx * dx + dy * dy))
                low = value if (value < low or value != value) else low
            values[task] = low
        # fold the sample into each entry's robustness at time 0 (F max, G min, U max-min)
        for e in range(E):
            main = values[e_main[e]]
            reached = main
            if any_until:
                left = values[e_left[e]] if e_left[e] < T else np.inf
                met = (not e_always[e]) and sat[e_main[e], r] == sat[e_main[e], r]
                if now <= e_b[e] and not met:
                    left_until[e, r] = min(left_until[e, r], left)
                prefix[e, r] = min(prefix[e, r], left)
                reached = min(main, prefix[e, r])
            if e_a[e] <= now <= e_b[e]:
                rho[e, r] = min(rho[e, r], main) if e_always[e] else max(rho[e, r], reached)
        # G tasks start at the first sample
        for task in range(T):
            if is_G[task] and act[task, r] != act[task, r] and fail[task, r] != fail[task, r]:
                act[task, r] = 0.0
                active[task, r] = True
                activated[r, task] = True
        # sequenced tasks: check the active ones, activate the next, check it at once, ...
        k = nxt[r]
        while True:
            for task in range(T):
                if active[task, r] and not is_G[task]:
                    if a[task] - TIME_TOL <= now <= b_hi[task] and values[task] > 0.0:
                        sat[task, r] = now
                        active[task, r] = False
                    elif now > b_hi[task]:
                        fail[task, r] = now
                        active[task, r] = False
            if n_seq == 0 or k >= n_seq:
                break
            cand = sequence[k]
            if k > 0 and not (sat[sequence[k - 1], r] == sat[sequence[k - 1], r] and now >= a[cand] - TIME_TOL):
                break
            act[cand, r] = now
            active[cand, r] = True
            activated[r, cand] = True
            k += 1
        nxt[r] = k
        # G tasks (and the left sides of U): broken in the window, or over at b
        for task in range(T):
            rest[task] = False
            if active[task, r] and is_G[task]:
                if a[task] - TIME_TOL <= now <= b_hi[task] and values[task] <= 0.0:
                    fail[task, r] = now
                    active[task, r] = False
                else:
                    rest[task] = True
                    if not has_until[task] and now >= b_lo[task]:
                        sat[task, r] = now
                        active[task, r] = False
        if any_until:  # a U's left side ends with its right side
            for task in range(T):
                if rest[task] and has_until[task]:
                    right_sat, right_fail = sat[until_of[task], r], fail[until_of[task], r]
                    if right_sat == right_sat:
                        sat[task, r] = right_sat
                        active[task, r] = False
                    elif right_fail == right_fail:
                        fail[task, r] = right_fail
                        active[task, r] = False
