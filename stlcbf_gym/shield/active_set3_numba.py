"""The CPU kernel of :func:`~stlcbf_gym.shield.active_set3.solve_batch3`: the same
closed-form dual active-set method, compiled by numba, one problem at a time.

:mod:`~stlcbf_gym.shield.active_set3` is the algorithm (array-API code for numpy and
torch, CPU and CUDA); this module runs the same steps, in the same order and the same
float64 arithmetic, as scalar loops over the problems and their m rows. It exists for
speed alone: the array code pays ~200 array operations an iteration and a dozen (N, m)
temporaries, this kernel one pass over a problem's rows an iteration and no
temporaries; and it scales a row's excess by the row's norm only where the row is
violated (a row within its bounds is never picked), forming that norm then (not kept:
a per-problem cache cost more to clear than the few norms it saved). A warm-started
problem whose start is its answer costs one pass over its rows.
``tests/test_active_set3.py`` checks it against the array-API path and
quadprog. :func:`~stlcbf_gym.shield.active_set3.solve_batch3` calls it with checked
inputs, and the batched shield's compiled plain rung (:mod:`stlcbf_gym.core.shield`) on
the rows it forms.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .active_set import DEPENDENT, INFEASIBLE, MAX_ITER, NO_BOUND, ROUNDING, SOLVED

#: A warm start is kept only if each of its unit normals has a part off the span of those
#: before it above this (the sine of its angle to them): on nearly dependent normals the
#: minimiser with them as equalities, and its multipliers (~1 / sine), are rounding, and
#: a sign test on them proves nothing. The cold start adds such normals under
#: ``DEPENDENT`` and its dual steps; a start skips those, so it must be well conditioned.
START_INDEPENDENCE = 1e-3


def solve3(L_inv: np.ndarray, diagonal: bool, H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray,
           hi: np.ndarray, tol: float, max_iter: int, start: np.ndarray | None = None):
    """Solve the N problems; arguments as ``solve_batch3``'s after its checks, plus
    ``L_inv`` (1 or N, 3, 3), the inverse Cholesky factors of H (1 or N, 3, 3), and
    ``diagonal``: every H is diagonal; ``start`` (N, 3) int64 or None (the cold start).
    Returns x (N, 3), status (N,) int8, iterations (N,) int64, objective (N,), multipliers
    (N, m) (NaN unless solved), active (N, m) int8."""
    N, m = A.shape[0], A.shape[1]
    start = np.full((N, 3), -1, dtype=np.int64) if start is None else np.ascontiguousarray(start, dtype=np.int64)
    x = np.full((N, 3), np.nan)
    status = np.full(N, MAX_ITER, dtype=np.int8)
    iterations = np.zeros(N, dtype=np.int64)
    objective = np.empty(N)
    y = np.zeros((N, m))
    active = np.zeros((N, m), dtype=np.int8)
    kernel(np.ascontiguousarray(L_inv), bool(diagonal), np.ascontiguousarray(H.reshape(-1, 3, 3)),
            np.ascontiguousarray(f), np.ascontiguousarray(A), np.ascontiguousarray(lo), np.ascontiguousarray(hi),
            float(tol), int(max_iter), start, x, status, iterations, objective, y, active)
    return x, status, iterations, objective, y, active


@numba.njit(cache=True, nogil=True)
def _min(a, b):
    """``np.minimum``: NaN wins."""
    if a != a or b != b:
        return np.nan
    return a if a <= b else b


@numba.njit(cache=True, nogil=True)
def _max(a, b):
    """``np.maximum``: NaN wins."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@numba.njit(cache=True, nogil=True)
def _cross(a0, a1, a2, b0, b1, b2, out, col):
    """``out[:, col] = a x b`` (:func:`_cross3`)."""
    out[0, col], out[1, col], out[2, col] = _cross3(a0, a1, a2, b0, b1, b2)


@numba.njit(cache=True, nogil=True)
def _cross3(a0, a1, a2, b0, b1, b2):
    """``a x b`` for unit (or orthogonal) a, b, as ``(a - s b) x b``, ``s`` the sign of
    ``a . b`` where ``|a . b| > 1/2``, else 0 (accurate for nearly parallel normals;
    active_set3's ``_cross``)."""
    ab = a0 * b0 + a1 * b1 + a2 * b2
    s = 1.0 if ab > 0.5 else (-1.0 if ab < -0.5 else 0.0)
    a0, a1, a2 = a0 - s * b0, a1 - s * b1, a2 - s * b2
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True, nogil=True)
def _inv_norm(A, i, j, M, diagonal, h0, h1, h2):
    """``1 / |L^{-1} a|`` of row j of problem i (1 for a zero row); h: the diagonal of
    H^{-1} where H is diagonal (``diagonal``), else M = L^{-1} is used."""
    a0, a1, a2 = A[i, j, 0], A[i, j, 1], A[i, j, 2]
    if diagonal:
        q = a0 * a0 * h0 + a1 * a1 * h1 + a2 * a2 * h2
    else:
        c0 = a0 * M[0, 0] + a1 * M[0, 1] + a2 * M[0, 2]
        c1 = a0 * M[1, 0] + a1 * M[1, 1] + a2 * M[1, 2]
        c2 = a0 * M[2, 0] + a1 * M[2, 1] + a2 * M[2, 2]
        q = c0 * c0 + c1 * c1 + c2 * c2
    return 1.0 / math.sqrt(q if q > 0.0 else 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def kernel(L_inv, diagonal, H, f, A, lo, hi, tol, max_iter, start, out_x, out_status, out_iter, out_obj, out_y,
           out_active):
    """:func:`solve3`'s loop over the N problems, writing into its outputs (x NaN, status
    ``MAX_ITER``, y and active 0 on entry); compiled callers may call it on slices.

    ``start`` (N, 3) int64: problem i's one-sided constraints active from the start
    (``solve_batch3``'s), -1 for none. An entry whose bound is absent, or whose row
    contradicts itself (:func:`_startable`), is left out; a start
    that is not dual feasible or whose normals are nearly dependent (:func:`_usable_start`)
    is dropped in the first iteration, for the cold start."""
    N, m = A.shape[0], A.shape[1]
    shared = L_inv.shape[0] == 1
    normal = np.zeros((3, 3))   # component, slot
    bound = np.zeros(3)
    factor = np.zeros(3)
    mult = np.zeros(3)
    index = np.full(3, -1)
    basis = np.empty((3, 3))    # component, slot
    cof = np.empty((3, 3))
    dual = np.empty((3, 3))
    x0 = np.empty(3)
    x = np.empty(3)
    u = np.empty(3)
    n_p = np.empty(3)
    along = np.empty(3)
    ratio = np.empty(3)
    zdir = np.empty(3)
    for i in range(N):
        M = L_inv[0] if shared else L_inv[i]
        Hi = H[0] if shared else H[i]
        h0, h1, h2 = 1.0 / Hi[0, 0], 1.0 / Hi[1, 1], 1.0 / Hi[2, 2]
        # the start x0 = -L^{-1} f, in x = L'z
        x0[0] = -(M[0, 0] * f[i, 0])
        x0[1] = -(M[1, 0] * f[i, 0] + M[1, 1] * f[i, 1])
        x0[2] = -(M[2, 0] * f[i, 0] + M[2, 1] * f[i, 1] + M[2, 2] * f[i, 2])
        if m == 0:
            for c in range(3):
                x[c] = x0[c]
            _back(M, x, out_x, i)
            out_status[i] = SOLVED
            _objective(Hi, f, out_x, out_obj, i)
            continue
        _empty_slots(normal, bound, factor, mult, index, x, x0)
        p, u_p, its = -1, 0.0, 0
        k = 0
        for s in range(3):  # the start's constraints, in the leading slots
            q = start[i, s]
            if q < 0:
                continue
            row = q % m
            if not _startable(lo[i, row], hi[i, row], q >= m, tol):
                continue
            w = (-1.0 if q >= m else 1.0) * _inv_norm(A, i, row, M, diagonal, h0, h1, h2)
            normal[0, k], normal[1, k], normal[2, k] = _normal_in_x(A, i, row, M, w)
            bound[k], factor[k], index[k] = w * (hi[i, row] if q >= m else lo[i, row]), w, q
            k += 1
        warm = k > 0
        while True:
            k = 0
            for s in range(3):
                if index[s] >= 0:
                    k += 1
            # the basis: the k active normals, padded by vectors orthogonal to their span
            if k == 0:
                basis[0, 0], basis[1, 0], basis[2, 0] = 1.0, 0.0, 0.0
            else:
                for c in range(3):
                    basis[c, 0] = normal[c, 0]
            b00, b01, b02 = basis[0, 0], basis[1, 0], basis[2, 0]
            if k <= 1:
                sign = math.copysign(1.0, b02)
                a = -1.0 / (sign + b02)
                cc = b00 * b01 * a
                basis[0, 1], basis[1, 1], basis[2, 1] = 1.0 + sign * b00 * b00 * a, sign * cc, -sign * b00
                basis[0, 2], basis[1, 2], basis[2, 2] = cc, sign + b01 * b01 * a, -b01
            else:
                for c in range(3):
                    basis[c, 1] = normal[c, 1]
                if k == 2:
                    _cross(normal[0, 0], normal[1, 0], normal[2, 0], normal[0, 1], normal[1, 1], normal[2, 1], basis, 2)
                else:
                    for c in range(3):
                        basis[c, 2] = normal[c, 2]
            _cross(basis[0, 1], basis[1, 1], basis[2, 1], basis[0, 2], basis[1, 2], basis[2, 2], cof, 0)
            _cross(basis[0, 2], basis[1, 2], basis[2, 2], basis[0, 0], basis[1, 0], basis[2, 0], cof, 1)
            _cross(basis[0, 0], basis[1, 0], basis[2, 0], basis[0, 1], basis[1, 1], basis[2, 1], cof, 2)
            det = basis[0, 0] * cof[0, 0] + basis[1, 0] * cof[1, 0] + basis[2, 0] * cof[2, 0]
            for c in range(3):
                for s in range(3):
                    dual[c, s] = cof[c, s] / det  # a degenerate problem's NaNs stay NaN, as in numpy

            # between repairs x is the minimiser on the active rows as equalities (closed form)
            fresh = p < 0
            if fresh:
                coef0 = coef1 = coef2 = 0.0
                if index[0] >= 0:
                    coef0 = bound[0] - (normal[0, 0] * x0[0] + normal[1, 0] * x0[1] + normal[2, 0] * x0[2])
                if index[1] >= 0:
                    coef1 = bound[1] - (normal[0, 1] * x0[0] + normal[1, 1] * x0[1] + normal[2, 1] * x0[2])
                if index[2] >= 0:
                    coef2 = bound[2] - (normal[0, 2] * x0[0] + normal[1, 2] * x0[1] + normal[2, 2] * x0[2])
                for c in range(3):
                    x[c] = x0[c] + (coef0 * dual[c, 0] + coef1 * dual[c, 1] + coef2 * dual[c, 2])
                negative = False
                for s in range(3):
                    if index[s] >= 0:
                        u_s = (dual[0, s] * (x[0] - x0[0]) + dual[1, s] * (x[1] - x0[1])
                               + dual[2, s] * (x[2] - x0[2]))
                        negative = negative or not u_s >= 0.0
                        u[s] = _max(u_s, 0.0)
                    else:
                        u[s] = 0.0
                if warm:  # the start, checked once: the cold start unless it is usable
                    warm = False
                    if negative or not _usable_start(normal, k, det):
                        _empty_slots(normal, bound, factor, mult, index, x, x0)
                        continue
            else:
                for s in range(3):
                    u[s] = mult[s]

            # the row of largest excess (distance beyond tol), the active rows left out
            z0 = M[0, 0] * x[0] + M[1, 0] * x[1] + M[2, 0] * x[2]
            z1 = M[1, 1] * x[1] + M[2, 1] * x[2]
            z2 = M[2, 2] * x[2]
            skip0 = index[0] % m if index[0] >= 0 else -1
            skip1 = index[1] % m if index[1] >= 0 else -1
            skip2 = index[2] % m if index[2] >= 0 else -1
            pick, best = 0, -np.inf
            for j in range(m):
                if j == skip0 or j == skip1 or j == skip2:
                    e = -np.inf
                else:
                    az = A[i, j, 0] * z0 + A[i, j, 1] * z1 + A[i, j, 2] * z2
                    e = _max(_lo_t(lo, i, j, tol) - az, az - _hi_t(hi, i, j, tol))
                    if e > 0.0 or e != e:  # a row within its bounds cannot be picked: left unscaled
                        e *= _inv_norm(A, i, j, M, diagonal, h0, h1, h2)
                if e != e:  # the first NaN row is picked
                    pick, best = j, e
                    break
                if j == 0 or e > best:  # else the first of the largest
                    pick, best = j, e
            az_pick = A[i, pick, 0] * z0 + A[i, pick, 1] * z1 + A[i, pick, 2] * z2
            violated = best > ROUNDING * math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
            solved = fresh and not violated
            if solved:  # x, and the multipliers u, are the answer (no step: t = 0)
                out_status[i], out_iter[i] = SOLVED, its
                _back(M, x, out_x, i)
                for s in range(3):
                    if index[s] >= 0:
                        out_y[i, index[s] % m] = _max(u[s], 0.0) * factor[s]
                        out_active[i, index[s] % m] = -1 if index[s] >= m else 1
                break
            out_of_iterations = its >= max_iter
            if fresh:
                p = pick + (m if az_pick - _hi_t(hi, i, pick, tol) > _lo_t(lo, i, pick, tol) - az_pick else 0)
                u_p = 0.0

            # the constraint p: n_p x >= b_p
            row_p, upper_p = p % m, p >= m
            w_p = (-1.0 if upper_p else 1.0) * _inv_norm(A, i, row_p, M, diagonal, h0, h1, h2)
            b_p = w_p * (hi[i, row_p] if upper_p else lo[i, row_p])
            n_p[0], n_p[1], n_p[2] = _normal_in_x(A, i, row_p, M, w_p)
            s_p = (n_p[0] * x[0] + n_p[1] * x[1] + n_p[2] * x[2]) - b_p
            for s in range(3):
                along[s] = dual[0, s] * n_p[0] + dual[1, s] * n_p[1] + dual[2, s] * n_p[2]
            w0 = 0.0 if index[0] >= 0 else along[0]  # the padded part of n_p
            w1 = 0.0 if index[1] >= 0 else along[1]
            w2 = 0.0 if index[2] >= 0 else along[2]
            for c in range(3):
                zdir[c] = w0 * basis[c, 0] + w1 * basis[c, 1] + w2 * basis[c, 2]
            zz = zdir[0] * zdir[0] + zdir[1] * zdir[1] + zdir[2] * zdir[2]
            dependent = zz <= (DEPENDENT ** 2) * (n_p[0] * n_p[0] + n_p[1] * n_p[1] + n_p[2] * n_p[2])
            for s in range(3):
                r = along[s] if index[s] >= 0 else 0.0
                ratio[s] = u[s] / r if (index[s] >= 0 and r > 0) else np.inf
            t_dual = _min(_min(ratio[0], ratio[1]), ratio[2])
            drop = (1 if ratio[0] != t_dual else 0) * (1 + (1 if ratio[1] != t_dual else 0))
            t_full = np.inf if dependent else -s_p / zz
            infeasible = dependent and t_dual == np.inf and not out_of_iterations
            step = not (out_of_iterations or infeasible)
            full = step and t_full <= t_dual
            if full and _contradicts(lo[i, row_p], hi[i, row_p], tol):  # the bounds as given (lo - tol rounds at 1e7)
                infeasible = True
            t = _min(t_dual, t_full) if step else 0.0
            if not dependent:
                for c in range(3):
                    x[c] = x[c] + t * zdir[c]
            for s in range(3):
                r = along[s] if index[s] >= 0 else 0.0
                mult[s] = _max(u[s] - t * r, 0.0)
            u_p = u_p + t
            if full:  # p goes into the first empty slot
                for c in range(3):
                    normal[c, k] = n_p[c]
                bound[k], factor[k], mult[k], index[k] = b_p, w_p, u_p, p
                p = -1
            elif step:  # slot `drop` leaves; the slots after it move down
                for s in range(drop, 3):
                    if s < 2:
                        for c in range(3):
                            normal[c, s] = normal[c, s + 1]
                        bound[s], factor[s], mult[s], index[s] = bound[s + 1], factor[s + 1], mult[s + 1], index[s + 1]
                    else:
                        for c in range(3):
                            normal[c, s] = 0.0
                        bound[s], factor[s], mult[s], index[s] = 0.0, 0.0, 0.0, -1
            if step:
                its += 1
            if out_of_iterations or infeasible:
                out_status[i] = INFEASIBLE if infeasible else MAX_ITER
                out_iter[i] = its
                break
        _objective(Hi, f, out_x, out_obj, i)
        if out_status[i] != SOLVED:
            for j in range(m):
                out_y[i, j] = np.nan


@numba.njit(cache=True, nogil=True)
def _empty_slots(normal, bound, factor, mult, index, x, x0):
    """The cold start: no constraint in the slots, x at the unconstrained minimiser x0."""
    normal[:] = 0.0
    bound[:] = 0.0
    factor[:] = 0.0
    mult[:] = 0.0
    index[:] = -1
    for c in range(3):
        x[c] = x0[c]


@numba.njit(cache=True, nogil=True)
def _startable(lo, hi, upper, tol):
    """Whether a row with bounds lo, hi can start active on its upper (``upper``) or lower
    side: that bound present (magnitude below ``NO_BOUND``) and the row not contradicting
    itself (``lo - hi > tol``: the active row is left out of the scan, so its other side
    would never be checked; the cold start finds it infeasible when it adds it)."""
    bound = hi if upper else lo
    return abs(bound) < NO_BOUND and not _contradicts(lo, hi, tol)


@numba.njit(cache=True, nogil=True)
def _contradicts(lo, hi, tol):
    """Whether a row with bounds lo, hi (as given) contradicts itself: both bounds present
    (an absent one, of magnitude >= ``NO_BOUND``, either sign) and ``lo - hi > tol``."""
    return lo < NO_BOUND and hi > -NO_BOUND and lo - hi > tol


@numba.njit(cache=True, nogil=True)
def _lo_t(lo, i, j, tol):
    """Row j's lower bound of problem i relaxed by tol (-inf where absent)."""
    return lo[i, j] - tol if lo[i, j] < NO_BOUND else -np.inf


@numba.njit(cache=True, nogil=True)
def _hi_t(hi, i, j, tol):
    """Row j's upper bound of problem i relaxed by tol (+inf where absent)."""
    return hi[i, j] + tol if hi[i, j] > -NO_BOUND else np.inf


@numba.njit(cache=True, nogil=True)
def _normal_in_x(A, i, j, M, w):
    """``w L^{-1} a``, row j of problem i in x (w: its sign over its norm), as a 3-tuple."""
    a0, a1, a2 = A[i, j, 0], A[i, j, 1], A[i, j, 2]
    return (M[0, 0] * a0) * w, (M[1, 0] * a0 + M[1, 1] * a1) * w, (M[2, 0] * a0 + M[2, 1] * a1 + M[2, 2] * a2) * w


@numba.njit(cache=True, nogil=True)
def _usable_start(normal, k, det):
    """Whether the k start normals (3, k slots, each unit or 0) are well conditioned: each
    one's part off the span of those before it above ``START_INDEPENDENCE`` (the first:
    its norm; the second: ``|n_1 x n_2|``; the third: the basis' ``det`` over
    ``|n_1 x n_2|``, its height over their plane)."""
    if k >= 1 and not (normal[0, 0] ** 2 + normal[1, 0] ** 2 + normal[2, 0] ** 2 > START_INDEPENDENCE ** 2):
        return False
    if k >= 2:
        c0, c1, c2 = _cross3(normal[0, 0], normal[1, 0], normal[2, 0], normal[0, 1], normal[1, 1], normal[2, 1])
        area = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if not area > START_INDEPENDENCE:
            return False
        if k == 3 and not abs(det) > START_INDEPENDENCE * area:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def start_of(active, out):
    """``out[i]`` (N, k) ints: the one-sided constraints of problem i's active set
    ``active[i]`` (N, m) int8 (+1: row j's lower bound, j; -1: its upper bound, m + j) in
    row order, -1 after (the first k; k = 3 for this solver)."""
    m, slots = active.shape[1], out.shape[1]
    for i in range(active.shape[0]):
        k = 0
        for j in range(m):
            if active[i, j] != 0 and k < slots:
                out[i, k] = j if active[i, j] > 0 else m + j
                k += 1
        for s in range(k, slots):
            out[i, s] = -1


@numba.njit(cache=True, nogil=True)
def _back(M, x, out_x, i):
    """``out_x[i] = L^{-T} x``: z from x = L'z."""
    out_x[i, 0] = M[0, 0] * x[0] + M[1, 0] * x[1] + M[2, 0] * x[2]
    out_x[i, 1] = M[1, 1] * x[1] + M[2, 1] * x[2]
    out_x[i, 2] = M[2, 2] * x[2]


@numba.njit(cache=True, nogil=True)
def _objective(Hi, f, out_x, out_obj, i):
    """``1/2 z'Hz + f'z`` of problem i (NaN where z is)."""
    z = out_x[i]
    h0 = z[0] * Hi[0, 0] + z[1] * Hi[1, 0] + z[2] * Hi[2, 0]
    h1 = z[0] * Hi[0, 1] + z[1] * Hi[1, 1] + z[2] * Hi[2, 1]
    h2 = z[0] * Hi[0, 2] + z[1] * Hi[1, 2] + z[2] * Hi[2, 2]
    out_obj[i] = 0.5 * (z[0] * h0 + z[1] * h1 + z[2] * h2) + (f[i, 0] * z[0] + f[i, 1] * z[1] + f[i, 2] * z[2])
