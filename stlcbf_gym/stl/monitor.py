"""Robustness of STL formulas on a sampled trajectory (Donze-Maler quantitative semantics).

For a trajectory sampled at strictly increasing ``times`` (N,) seconds with robot
``positions`` (N, 2) metres, ``rho(phi, t_k)`` is defined at every sample time::

    rho(true)            = +inf
    rho(mu)              = h(p_k)                    (metres, see formula.Predicate)
    rho(!phi)            = -rho(phi)
    rho(phi1 & phi2)     = min(rho(phi1), rho(phi2))
    rho(F[a,b] phi, t)   = max  of rho(phi, t1) over samples t1 in [t+a, t+b]
    rho(G[a,b] phi, t)   = min  of rho(phi, t1) over samples t1 in [t+a, t+b]
    rho(phi1 U[a,b] phi2, t) = max over samples t1 in [t+a, t+b] of
                               min(rho(phi2, t1), min over samples t2 in [t, t1] of rho(phi1, t2))

Windows are closed and include samples within ``TIME_TOL`` (1e-9 s) of their ends,
so that float times such as ``0.01 * k`` land in the window they belong to.
Windows that extend past the last sample are clipped to the recorded samples,
and an empty window gives -inf for F and U and +inf for G: a trajectory that
stops early (e.g. an episode terminated once the mission was decided) is judged
only on what was recorded, and an ``F`` whose window was never reached counts as
violated.  The monitor accepts full STL (any nesting), not only the fragment.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .formula import Always, And, Eventually, Formula, Not, Or, Predicate, TrueFormula, Until

TIME_TOL = 1e-9


def _validate(formula, times, positions, places):
    """Check the arguments; return times (N,), positions (N, 2) and the used places."""
    if not isinstance(formula, Formula):
        raise TypeError(f"formula must be a Formula, got {type(formula).__name__}")
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"times must have shape (N,) with N >= 1, got {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times must be finite")
    steps = np.diff(times)
    if np.any(steps <= TIME_TOL):
        k = int(np.argmax(steps <= TIME_TOL)) + 1
        raise ValueError(
            f"times must be strictly increasing by more than {TIME_TOL} s: "
            f"times[{k}]={times[k]!r} after times[{k - 1}]={times[k - 1]!r}"
        )
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (times.size, 2):
        raise ValueError(
            f"positions must have shape (N, 2) = ({times.size}, 2) to match times, "
            f"got {positions.shape}"
        )
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    if not isinstance(places, Mapping):
        raise TypeError(f"places must be a Mapping of name -> position, got {type(places).__name__}")
    used = {}
    for name in sorted(formula.places()):
        if name not in places:
            raise ValueError(
                f"unknown place {name!r} in the formula; known places in places: {sorted(places)}"
            )
        q = np.asarray(places[name], dtype=float)
        if q.shape not in ((2,), (times.size, 2)):
            raise ValueError(
                f"places[{name!r}] must have shape (2,) or ({times.size}, 2), got {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise ValueError(f"places[{name!r}] must be finite")
        used[name] = q
    return times, positions, used


def _windows(times: np.ndarray, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Index ranges [lo[k], hi[k]) of samples with times in [t_k + a, t_k + b] (+- TIME_TOL)."""
    lo = np.searchsorted(times, times + a - TIME_TOL, side="left")
    hi = np.searchsorted(times, times + b + TIME_TOL, side="right")
    return lo, hi


def _window_reduce(signal, lo, hi, reduce, empty):
    """out[k] = reduce over signal[lo[k]:hi[k]] (shape (N,)), ``empty`` for empty windows.

    Sparse table: row j holds the reduction over [i, i + 2**j); a window of length L
    is the union of two (overlapping) blocks of length 2**floor(log2 L).
    """
    out = np.full(signal.size, empty)
    length = hi - lo
    rows = np.flatnonzero(length > 0)
    if rows.size == 0:
        return out
    table = [signal]
    width = 1
    while 2 * width <= length.max():
        prev = table[-1]
        level = np.full(signal.size, empty)
        level[: signal.size - width] = reduce(prev[:-width], prev[width:])
        table.append(level)
        width *= 2
    table = np.stack(table)
    level = np.frexp(length[rows])[1] - 1  # floor(log2 L), exact for integers
    span = np.left_shift(1, level)
    out[rows] = reduce(table[level, lo[rows]], table[level, hi[rows] - span])
    return out


def _until(left, right, lo, hi):
    """Robustness of ``left U right`` from the operand signals (N,) and the windows.

    A loop over output samples, O(N * window samples).
    """
    out = np.full(left.size, -np.inf)
    for k in np.flatnonzero(hi > lo):
        held = np.minimum.accumulate(left[k : hi[k]])[lo[k] - k :]  # min of left on [t_k, t1]
        out[k] = np.max(np.minimum(held, right[lo[k] : hi[k]]))
    return out


def _signal(formula, times, positions, places):
    if isinstance(formula, TrueFormula):
        return np.full(times.size, np.inf)
    if isinstance(formula, Predicate):
        return formula.h(positions, places)
    if isinstance(formula, Not):
        return -_signal(formula.child, times, positions, places)
    if isinstance(formula, And):
        return np.minimum.reduce([_signal(c, times, positions, places) for c in formula.children])
    if isinstance(formula, Or):
        return np.maximum.reduce([_signal(c, times, positions, places) for c in formula.children])
    lo, hi = _windows(times, formula.a, formula.b)
    if isinstance(formula, Eventually):
        child = _signal(formula.child, times, positions, places)
        return _window_reduce(child, lo, hi, np.maximum, -np.inf)
    if isinstance(formula, Always):
        child = _signal(formula.child, times, positions, places)
        return _window_reduce(child, lo, hi, np.minimum, np.inf)
    if isinstance(formula, Until):
        left = _signal(formula.left, times, positions, places)
        right = _signal(formula.right, times, positions, places)
        return _until(left, right, lo, hi)
    raise TypeError(f"unsupported formula node {type(formula).__name__}")


def robustness_signal(
    formula: Formula, times: np.ndarray, positions: np.ndarray, places: Mapping[str, np.ndarray]
) -> np.ndarray:
    """rho(formula, t_k) (metres) at every sample, shape (N,).

    times (N,) strictly increasing seconds; positions (N, 2) metres; places maps
    each place name of the formula to a position (2,) or, for a moving place, (N, 2).
    """
    times, positions, places = _validate(formula, times, positions, places)
    return _signal(formula, times, positions, places)


def robustness(
    formula: Formula,
    times: np.ndarray,
    positions: np.ndarray,
    places: Mapping[str, np.ndarray],
    t: float = 0.0,
) -> float:
    """rho(formula, t) (metres) for a sample time ``t`` (seconds, within TIME_TOL of one).

    A run satisfies the formula if ``robustness(...) > 0``.  Arguments as in
    :func:`robustness_signal`.
    """
    times, positions, places = _validate(formula, times, positions, places)
    k = int(np.searchsorted(times, t - TIME_TOL, side="left"))
    if k == times.size or abs(times[k] - t) > TIME_TOL:
        raise ValueError(
            f"t={t!r} is not a sample time (times span [{times[0]!r}, {times[-1]!r}])"
        )
    return float(_signal(formula, times, positions, places)[k])


def satisfaction_time(
    task: Eventually | Until,
    times: np.ndarray,
    positions: np.ndarray,
    places: Mapping[str, np.ndarray],
    after: float = 0.0,
) -> float | None:
    """First sample time t1 in [max(a, after), b] (seconds) at which the task's goal has
    robustness > 0, or None: the child of ``F[a,b] psi``, or the right side of
    ``left U[a,b] right`` (whether the left side held until then is not checked here).

    ``task`` is evaluated at time 0; ``after`` (s) is when the task was activated, so a
    goal touched before then does not count. Arguments as in :func:`robustness_signal`.
    """
    if not isinstance(task, (Eventually, Until)):
        raise TypeError(f"task must be an Eventually or Until formula, got {type(task).__name__}")
    times, positions, places = _validate(task, times, positions, places)
    goal = task.child if isinstance(task, Eventually) else task.right
    signal = _signal(goal, times, positions, places)
    in_window = (times >= max(task.a, after) - TIME_TOL) & (times <= task.b + TIME_TOL)
    hits = np.flatnonzero(in_window & (signal > 0.0))
    return float(times[hits[0]]) if hits.size else None
