"""Mission bookkeeping of N robots over one shared formula: :class:`~stlcbf_gym.mission.Mission`'s
semantics (METHOD.md §3, §9) over arrays with a leading robot axis N.

The task template (names, kinds, windows, literals, the written-order entries) is the one
:class:`~stlcbf_gym.mission.Mission` builds; only the per-robot state is batched:

* event times ``activated_at``, ``satisfied_at``, ``failed_at`` (N, T) s, ``nan`` for none;
* the index of each robot's next sequenced task, and the monitor's folded robustness per
  entry (N, E) m.

Literals of all tasks are stacked (L of them) and evaluated for all robots in one vector
op; ``_members`` (T, W) gathers each task's literals, padded with a sentinel column (+inf
for minima, 0 for maxima), as ``Mission._build_monitor`` lays them out.
"""
from __future__ import annotations

import numpy as np

from ..mission import Mission, task_row
from ..stl import Formula
from ..stl.monitor import TIME_TOL  # s


def _none_if_nan(x: float) -> float | None:
    return None if np.isnan(x) else float(x)


def _rows(robots: np.ndarray | None) -> slice | np.ndarray:
    """All robots (a view) or the robots of the bool mask (N,) (an index array)."""
    return slice(None) if robots is None else np.flatnonzero(robots)


class BatchMission:
    """Task activation, satisfaction and failure of N robots, and their robustness.

    Args:
        formula: the parsed mission (a conjunction of tasks in the fragment), shared.
        places: name -> position (2,), m.
        eta: smooth-minimum sharpness for conjunctions inside a task, 1/m.
        n: number of robots N (>= 1).

    Attributes:
        tasks: the template task list of :class:`~stlcbf_gym.mission.Mission` (T tasks; the
            event fields of these Task objects stay None: the events are the arrays below).
        entries: the temporal tasks as written (E of them).
        activated_at, satisfied_at, failed_at: (N, T) s, ``nan`` = not (yet).
    """

    def __init__(self, formula: Formula, places: dict[str, np.ndarray], eta: float, n: int):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n (the number of robots) must be an integer >= 1, got {n!r}")
        template = Mission(formula, places, eta)
        self.n, self.eta = int(n), float(eta)
        self.tasks, self.entries = template.tasks, template.entries
        self.T = len(self.tasks)
        tasks = self.tasks
        # stacked literals (L,) and each task's members (T, W), padded with the sentinel index L
        self._q, self._sign, self._c = template._q, template._sign, template._c
        self._members = template._members
        self._reach = self._sign > 0
        count = np.array([t.literals.n for t in tasks])
        self._empty = count == 0  # ``true``: h = +inf
        self._multi = count >= 2  # the smooth minimum's bend applies
        owner = np.repeat(np.arange(self.T), count)
        self._alone = (count == 1)[owner]  # (L,) the only literal of its task: gradient 0 at its centre
        # task template (T,)
        self._is_G = np.array([t.kind == "G" for t in tasks])
        self._a = np.array([t.a for t in tasks])
        self._b = np.array([t.b for t in tasks])
        self._has_until = np.array([t.until_of is not None for t in tasks])
        self._until_of = np.array([t.index if t.until_of is None else t.until_of for t in tasks])
        self._sequence = np.array([t.index for t in template.sequence], dtype=np.int64)
        self._is_sequenced = ~self._is_G
        # entries (E,): windows already widened by TIME_TOL, as Mission folds them
        self._main, self._left, self._always = template._main, template._left, template._always
        self._entry_a, self._entry_b = template._a, template._b
        self.activated_at = np.full((self.n, self.T), np.nan)
        self.satisfied_at = np.full((self.n, self.T), np.nan)
        self.failed_at = np.full((self.n, self.T), np.nan)
        self._next = np.zeros(self.n, dtype=np.int64)
        E = len(self.entries)
        self._rho = np.empty((self.n, E))
        self._prefix = np.empty((self.n, E))
        self._left_until = np.empty((self.n, E))
        self.reset(slice(None))

    def reset(self, index) -> None:
        """Start new episodes for robots ``index`` (int array (k,), bool mask (N,) or slice)."""
        for events in (self.activated_at, self.satisfied_at, self.failed_at):
            events[index] = np.nan
        self._next[index] = 0
        self._rho[index] = np.where(self._always, np.inf, -np.inf)
        self._prefix[index] = np.inf
        self._left_until[index] = np.inf

    # ------------------------------------------------------------ literals
    def _distances(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p - q (k, L, 2) m and |p - q| (k, L) m for positions p (k, 2)."""
        diff = p[:, None, :] - self._q
        return diff, np.linalg.norm(diff, axis=-1)

    def _gather(self, per_literal: np.ndarray, fill: float) -> np.ndarray:
        """(k, L, ...) per literal -> (k, T, W, ...) per task member, padding with ``fill``."""
        pad = np.full(per_literal[:, :1].shape, fill)
        return np.concatenate([per_literal, pad], axis=1)[:, self._members]

    def inner_robustness(self, p: np.ndarray) -> np.ndarray:
        """Exact robustness (m) of every task's inner formula at positions p (k, 2): (k, T).

        Min over the conjunction's literals, +inf for ``true``; the same floats as
        :meth:`Mission.inner_robustness`."""
        h = self._sign * (self._c - self._distances(p)[1])
        return self._gather(h, np.inf).min(axis=-1)

    def literal_values(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each task's smooth ``h_psi`` (k, T) m and ``dh_psi/dp`` (k, T, 2) at p (k, 2), as
        :meth:`Literals.value_and_grad` (h = +inf and gradient 0 for ``true``)."""
        diff, d = self._distances(p)
        h = self._gather(self._sign * (self._c - d), np.inf)  # (k, T, W)
        at_centre = self._alone & (d <= 1e-12)  # as Literals' one-literal case: gradient 0 there
        unit = np.where(at_centre[..., None], 0.0, diff / np.maximum(d, 1e-12)[..., None])
        grads = self._gather(-self._sign[:, None] * unit, 0.0)  # (k, T, W, 2)
        if h.shape[-1] == 1:  # no conjunction: the literal itself
            return h[..., 0], grads[..., 0, :]
        m = np.where(self._empty, 0.0, h.min(axis=-1))
        w = np.exp(-self.eta * (h - m[..., None]))
        total = np.where(self._empty, 1.0, w.sum(axis=-1))
        value = np.where(self._empty, np.inf, m - np.log(total) / self.eta)
        return value, np.einsum("ktw,ktwj->ktj", w / total[..., None], grads)

    def remaining_distance(self, p: np.ndarray) -> np.ndarray:
        """Delta s (k, T) m at p (k, 2): distance to the farthest reach goal's centre plus
        how far any avoid literal is violated (:meth:`Literals.remaining_distance`)."""
        d = np.hypot(p[:, None, 0] - self._q[:, 0], p[:, None, 1] - self._q[:, 1])
        h = self._sign * (self._c - d)
        far = self._gather(np.where(self._reach, d, 0.0), 0.0).max(axis=-1)
        return far + self._gather(np.where(self._reach, 0.0, np.maximum(-h, 0.0)), 0.0).max(axis=-1)

    def linearisation_loss(self, p: np.ndarray, step: np.ndarray, grad: np.ndarray | None = None) -> np.ndarray:
        """How far each task's ``h_psi(p + D)`` can fall below its linear prediction for
        ``|D| <= step`` (k, T) m, at p (k, 2) with step (k,) m (:meth:`Literals.linearisation_loss`).

        ``grad`` (k, T, 2): ``literal_values(p)[1]`` if already computed."""
        step = np.asarray(step, dtype=float)[:, None]
        d = np.hypot(p[:, None, 0] - self._q[:, 0], p[:, None, 1] - self._q[:, 1])
        room = d - step
        bend = np.where(room > 0.0, step * step / (2.0 * np.maximum(room, 1e-12)), 2.0 * step)
        loss = self._gather(np.where(self._reach, np.minimum(bend, 2.0 * step), 0.0), 0.0).max(axis=-1)
        if not self._multi.any():
            return loss
        if grad is None:
            grad = self.literal_values(p)[1]
        flat = np.maximum(0.0, 1.0 - np.einsum("ktj,ktj->kt", grad, grad))
        return loss + np.where(self._multi, self.eta * step * step * flat / 2.0, 0.0)

    # ------------------------------------------------------------ events
    def update(self, t: np.ndarray, p: np.ndarray, robots: np.ndarray | None = None) -> np.ndarray:
        """Advance robots (all, or those of the bool mask (N,)) to the sample at t (N,) s with
        positions p (N, 2) m, as :meth:`Mission.update` does for each.

        Returns activated (N, T) bool: tasks activated by this call (their barriers must be
        built now); False for robots outside ``robots``.
        """
        rows = _rows(robots)
        t, p = np.asarray(t, dtype=float)[rows], np.asarray(p, dtype=float)[rows]
        values = self.inner_robustness(p)
        act, sat, fail = self.activated_at[rows], self.satisfied_at[rows], self.failed_at[rows]
        self._observe(rows, t, values, sat)
        tc = t[:, None]
        in_window = (self._a - TIME_TOL <= tc) & (tc <= self._b + TIME_TOL)
        late = tc > self._b + TIME_TOL
        met_now = in_window & (values > 0.0)
        activated = self._is_G & np.isnan(act) & np.isnan(fail)
        act[activated] = 0.0
        # sequenced tasks: check the active ones, activate the next, check it at once, ...
        nxt = self._next[rows]
        going = np.ones(len(t), dtype=bool)
        n_seq = len(self._sequence)
        while True:
            live = self._is_sequenced & np.isnan(sat) & np.isnan(fail) & ~np.isnan(act) & going[:, None]
            np.copyto(sat, tc, where=live & met_now)
            np.copyto(fail, tc, where=live & late)
            if n_seq == 0:
                break
            cand = self._sequence[np.minimum(nxt, n_seq - 1)]
            prev = self._sequence[np.maximum(nxt - 1, 0)]
            first = nxt == 0
            ready = first | (~np.isnan(sat[np.arange(len(t)), prev]) & (t >= self._a[cand] - TIME_TOL))
            going &= (nxt < n_seq) & ready
            if not going.any():
                break
            k = np.flatnonzero(going)
            act[k, cand[k]] = t[k]
            activated[k, cand[k]] = True
            nxt[k] += 1
        # G tasks (and the left sides of U)
        live = self._is_G & np.isnan(sat) & np.isnan(fail) & ~np.isnan(act)
        broken = live & in_window & (values <= 0.0)
        rest = live & ~broken
        right_sat, right_fail = sat[:, self._until_of], fail[:, self._until_of]
        hold = rest & self._has_until
        np.copyto(sat, right_sat, where=hold & ~np.isnan(right_sat))
        np.copyto(fail, right_fail, where=hold & np.isnan(right_sat) & ~np.isnan(right_fail))
        np.copyto(sat, tc, where=rest & ~self._has_until & (tc >= self._b - TIME_TOL))
        np.copyto(fail, tc, where=broken)
        self.activated_at[rows], self.satisfied_at[rows], self.failed_at[rows] = act, sat, fail
        self._next[rows] = nxt
        if robots is None:
            return activated
        out = np.zeros((self.n, self.T), dtype=bool)
        out[rows] = activated
        return out

    def _observe(self, rows, t: np.ndarray, values: np.ndarray, sat: np.ndarray) -> None:
        """Fold one sample (values (k, T) m at t (k,) s) into each entry's robustness at
        time 0 (the monitor's recursion; ``sat`` (k, T) the satisfaction times before it)."""
        main = values[:, self._main]
        left = np.concatenate([values, np.full((len(t), 1), np.inf)], axis=1)[:, self._left]
        prefix = np.minimum(self._prefix[rows], left)
        rho = self._rho[rows]
        tc = t[:, None]
        in_window = (self._entry_a <= tc) & (tc <= self._entry_b)
        hit = np.where(self._always, np.minimum(rho, main), np.maximum(rho, np.minimum(main, prefix)))
        met = ~self._always & ~np.isnan(sat[:, self._main])
        open_ = (tc <= self._entry_b) & ~met
        left_until = self._left_until[rows]
        self._rho[rows] = np.where(in_window, hit, rho)
        self._prefix[rows] = prefix
        self._left_until[rows] = np.where(open_, np.minimum(left_until, left), left_until)

    # ------------------------------------------------------------ state
    @property
    def active(self) -> np.ndarray:
        """(N, T) bool: activated, and neither satisfied nor failed (``o_l = 1``)."""
        return ~np.isnan(self.activated_at) & np.isnan(self.satisfied_at) & np.isnan(self.failed_at)

    @property
    def current(self) -> np.ndarray:
        """(N,) int: index into ``tasks`` of the first sequenced task not yet satisfied (the
        active one, or else the next to activate), -1 if none (:attr:`Mission.current`)."""
        open_ = np.isnan(self.satisfied_at[:, self._sequence])
        if open_.shape[1] == 0:
            return np.full(self.n, -1, dtype=np.int64)
        return np.where(open_.any(axis=1), self._sequence[open_.argmax(axis=1)], -1)

    @property
    def failed(self) -> np.ndarray:
        """(N,) bool: a sequenced task missed its window or a ``G`` side was violated."""
        return (~np.isnan(self.failed_at)).any(axis=1)

    @property
    def completed(self) -> np.ndarray:
        """(N,) bool: every task's events happened."""
        return ~np.isnan(self.satisfied_at).any(axis=1)

    @property
    def decided(self) -> np.ndarray:
        return self.failed | self.completed

    @property
    def robustness(self) -> np.ndarray:
        """(N,) m: rho(formula, 0) on each robot's samples so far."""
        return self._rho.min(axis=1)

    @property
    def satisfied(self) -> np.ndarray:
        """(N,) bool: robustness > 0 on the samples so far."""
        return self.robustness > 0.0

    def table(self, i: int) -> list[dict]:
        """Robot i's :meth:`Mission.table`: one row per temporal task, in written order."""
        act, sat = self.activated_at[i], self.satisfied_at[i]
        return [task_row(entry, float(self._rho[i, j]), _none_if_nan(act[entry.main]), _none_if_nan(sat[entry.main]),
                         bool(self._left_until[i, j] > 0.0))
                for j, entry in enumerate(self.entries)]
