"""The CPU kernel of :func:`~stlcbf_gym.shield.active_set.solve_batch`: the same
dual active-set method (Goldfarb & Idnani), compiled by numba, one problem at a time.

:mod:`~stlcbf_gym.shield.active_set` is the algorithm, as array code over the batch; this
module runs the same steps in the same order as scalar loops over the problems. The QR of
the active normals (Householder, LAPACK's sign convention) and the triangular solves are
loops, not LAPACK calls: on n <= ~12 unknowns a call costs more than its flops. The QR is
kept column by column: a slot's reflection depends only on the slots before it, so an
iteration reduces only the slots from the first one that changed (the added one, or the
dropped one and those after it), and the numbers are those of a QR of all the active
columns at once (no updates that build up rounding). Q is never formed: products with
Q_1 and Q_1' apply the reflections. It exists for the per-call cost alone: the array code
takes ~50 array operations an iteration whatever the batch, which is most of a rung's time
when a few robots fall back. :func:`~stlcbf_gym.shield.active_set.solve_factored` and
the shield's compiled slack rungs call it (:func:`kernel`); ``tests/test_active_set.py``
checks it against the array code and quadprog.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .active_set import DEPENDENT, INFEASIBLE, MAX_ITER, NO_BOUND, ROUNDING, SOLVED
from .active_set3_numba import _min  # np.minimum's NaN rule, shared by both kernels


def solve(L_inv: np.ndarray, H: np.ndarray, f: np.ndarray, A: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          tol: float, max_iter: int, start: np.ndarray, fallback: np.ndarray):
    """Solve the N problems; arguments as ``solve_batch``'s after its checks (``start`` (1, k)
    shared or (N, k), -1 an empty entry, and ``fallback`` (k',), int64), plus ``L_inv`` (n, n)
    or (N, n, n), the inverse of H's Cholesky factor. Returns x (N, n), status (N,)
    int8, iterations (N,) int64, objective (N,), multipliers (N, m), active (N, m) int8."""
    N, m, n = A.shape
    x = np.full((N, n), np.nan)
    status = np.full(N, MAX_ITER, dtype=np.int8)
    iterations = np.zeros(N, dtype=np.int64)
    objective = np.empty(N)
    y = np.full((N, m), np.nan)
    active = np.zeros((N, m), dtype=np.int8)
    kernel(np.ascontiguousarray(L_inv.reshape(-1, n, n)), np.ascontiguousarray(H.reshape(-1, n, n)),
            np.ascontiguousarray(f), np.ascontiguousarray(A), np.ascontiguousarray(lo), np.ascontiguousarray(hi),
            float(tol), int(max_iter), start, fallback, x, status, iterations, objective, y, active)
    return x, status, iterations, objective, y, active


@numba.njit(cache=True, nogil=True)
def _argmin(v):
    """``np.argmin``: the first NaN, else the first smallest."""
    best, pick = v[0], 0
    if best != best:
        return 0
    for j in range(1, v.shape[0]):
        if v[j] != v[j]:
            return j
        if v[j] < best:
            best, pick = v[j], j
    return pick


@numba.njit(cache=True, nogil=True)
def _max0(a):
    """``np.maximum(a, 0)``: NaN stays."""
    if a != a:
        return a
    return a if a >= 0.0 else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def kernel(L_inv, H, f, A, lo, hi, tol, max_iter, start, fallback, out_x, out_status, out_iter, out_obj, out_y,
           out_active):
    """The N problems solved into the outputs, which :func:`solve` initialises (x and y
    NaN, status ``MAX_ITER``, iterations and active 0); arguments as :func:`solve`'s,
    contiguous, with L_inv and H (1, n, n) or (N, n, n), ``start`` (1, k) or (N, k) the
    one-sided constraints active from the start (-1: none) and ``fallback`` (k',) those
    tried where a problem's start is empty or breaks the promise (``solve_batch``'s)."""
    N, m, n = A.shape
    shared = L_inv.shape[0] == 1
    A_t = np.empty((m, n))
    b = np.empty(2 * m)
    present = np.empty(2 * m, dtype=np.bool_)
    inv_scale = np.empty(2 * m)
    rounding = np.empty(2 * m)
    s = np.empty(2 * m)
    score = np.empty(2 * m)
    x0 = np.empty(n)
    x = np.empty(n)
    u = np.empty(n)
    act = np.empty(n, dtype=np.int64)
    in_set = np.empty(2 * m, dtype=np.bool_)
    V = np.empty((n, n))   # column j, rows j..: the Householder vector v of the active normal in slot j
    tau = np.empty(n)      # its 2 / (v'v) (0: no reflection)
    R = np.empty((n, n))   # R_1 of the active normals, upper triangle
    y = np.empty(n)
    v = np.empty(n)
    mult = np.empty(n)
    r = np.empty(n)
    b_A = np.empty(n)
    n_p = np.empty(n)
    w = np.empty(n)
    z = np.empty(n)
    ratio = np.empty(n)
    lam = np.zeros(2 * m)
    for i in range(N):
        M = L_inv[0] if shared else L_inv[i]
        Hi = H[0] if shared else H[i]
        for j in range(m):  # A_t = A M': the rows' zero entries skipped (most, in a slack rung's rows),
            for c in range(n):  # which leaves every sum's terms, order and bits as they were
                A_t[j, c] = 0.0
            for k in range(n):
                a = A[i, j, k]
                if a != 0.0:
                    for c in range(n):
                        A_t[j, c] += a * M[c, k]
            nrm = 0.0
            for c in range(n):
                nrm += A_t[j, c] * A_t[j, c]
            nrm = math.sqrt(nrm)
            for jj, bound in ((j, lo[i, j]), (j + m, -hi[i, j])):
                present[jj] = abs(bound) < NO_BOUND
                b[jj] = bound if present[jj] else 0.0
                inv_scale[jj] = 1.0 / (nrm if nrm > 0 else 1.0)
                rounding[jj] = ROUNDING * nrm
        for c in range(n):
            acc = 0.0
            for k in range(n):
                acc += M[c, k] * f[i, k]
            x0[c] = -acc
        if m == 0:
            _back(M, x0, out_x, i)
            out_status[i] = SOLVED
            _objective(Hi, f, out_x, out_obj, i)
            continue
        act[:] = -1
        u[:] = 0.0
        in_set[:] = False
        own = start[0] if start.shape[0] == 1 else start[i]
        on_fallback = _load_start(own, act, in_set) == 0
        if on_fallback:
            _load_start(fallback, act, in_set)
        x[:] = x0
        p, u_p, its = -1, 0.0, 0
        factored = 0  # the leading slots whose QR columns are current
        while True:
            count = 0
            for slot in range(n):
                if act[slot] >= 0:
                    count += 1
            # QR of the active normals as columns: the slots from the first changed one on
            # (a fresh QR's columns before it are the same numbers)
            for slot in range(factored, count):
                for c in range(n):
                    y[c] = _normal(A_t, act[slot], c, m)
                _add_column(V, tau, R, slot, y)
            factored = count
            fresh = p < 0
            if its == 0 and count > 0 and fresh and not _dual_feasible_start(R, count, A_t, act, m, V, tau, b, b_A,
                                                                             x0, y, v, mult, present, tol):
                # a start that is not what the caller vouched for is dropped: the fallback, then
                # the cold start
                for slot in range(n):
                    if act[slot] >= 0:
                        in_set[act[slot]] = False
                    act[slot] = -1
                factored = 0
                if not on_fallback:
                    on_fallback = True
                    _load_start(fallback, act, in_set)
                continue
            if fresh:  # the minimiser on the active rows as equalities, and its multipliers
                _on_active_set(R, count, act, V, tau, b, b_A, x0, y, v, mult)
                y[:] = 0.0
                y[:count] = v[:count]
                _apply_q(V, tau, count, y)
                for c in range(n):
                    x[c] = x0[c] + y[c]
                for slot in range(n):
                    u[slot] = _max0(mult[slot]) if slot < count else 0.0
            xx = 0.0
            for c in range(n):
                xx += x[c] * x[c]
            norm_x = math.sqrt(xx)
            any_violated = False
            for j in range(m):
                ax = 0.0
                for c in range(n):
                    ax += A_t[j, c] * x[c]
                whole = in_set[j] or in_set[j + m]  # an active row is left out of the scan whole
                for half in range(2):
                    jj = j + half * m
                    s[jj] = ((-ax if half else ax) - b[jj]) if present[jj] and not whole else np.inf
                    violated = s[jj] < -(tol + rounding[jj] * norm_x)
                    any_violated = any_violated or violated
                    score[jj] = s[jj] * inv_scale[jj] if violated else np.inf
            pick = _argmin(score)
            solved = fresh and not any_violated
            out_of_iterations = (not solved) and its >= max_iter
            if fresh:
                p, u_p = pick, 0.0

            # w = Q_1' n_p; z = n_p - Q_1 w = Q_2 Q_2' n_p, n_p's part outside the active span
            for c in range(n):
                n_p[c] = _normal(A_t, p, c, m)
                z[c] = n_p[c]
            _apply_qt(V, tau, count, z)
            for slot in range(count):
                w[slot] = z[slot]
                z[slot] = 0.0
            _apply_q(V, tau, count, z)
            _solve_upper(R, count, w, r)
            zz = 0.0
            nn = 0.0
            for c in range(n):
                zz += z[c] * z[c]
                nn += n_p[c] * n_p[c]
            dependent = zz <= (DEPENDENT ** 2) * nn
            for slot in range(n):
                ratio[slot] = u[slot] / r[slot] if (act[slot] >= 0 and r[slot] > 0) else np.inf
            k_drop = _argmin(ratio)
            t_dual = ratio[k_drop]
            t_full = np.inf if dependent else -s[p] / zz
            infeasible = dependent and t_dual == np.inf and not solved and not out_of_iterations
            step = not (solved or out_of_iterations or infeasible)
            full = step and t_full <= t_dual
            q = p + m if p < m else p - m  # p's other side: lo - hi > tol, infeasible as one side enters
            if full and present[p] and present[q] and b[p] + b[q] > tol:
                infeasible = True
            done = solved or out_of_iterations or infeasible
            t = _min(t_dual, t_full) if step else 0.0
            if not dependent:
                for c in range(n):
                    x[c] = x[c] + t * z[c]
            for slot in range(n):
                u[slot] = _max0(u[slot] - t * r[slot])
            u_p = u_p + t
            if full:  # p goes into the first empty slot
                in_set[p] = True
                act[count], u[count] = p, u_p
                p = -1
            elif step:  # slot k_drop leaves; the slots after it move down
                in_set[act[k_drop]] = False
                factored = min(factored, k_drop)
                for slot in range(k_drop, n):
                    if slot < n - 1:
                        act[slot], u[slot] = act[slot + 1], u[slot + 1]
                    else:
                        act[slot], u[slot] = -1, 0.0
            if step:
                its += 1
            if done:
                out_status[i] = SOLVED if solved else (INFEASIBLE if infeasible else MAX_ITER)
                out_iter[i] = its
                if solved:
                    _back(M, x, out_x, i)
                    lam[:] = 0.0
                    for slot in range(n):
                        if act[slot] >= 0:
                            lam[act[slot]] += u[slot]
                    for j in range(m):
                        out_y[i, j] = lam[j] - lam[j + m]
                        out_active[i, j] = (1 if in_set[j] else 0) - (1 if in_set[j + m] else 0)
                break
        _objective(Hi, f, out_x, out_obj, i)


@numba.njit(cache=True, nogil=True)
def _load_start(start, act, in_set):
    """The entries >= 0 of ``start`` (k,) into the leading slots of ``act`` (and
    ``in_set``), in order. Returns how many."""
    count = 0
    for j in range(start.shape[0]):
        if start[j] >= 0:
            act[count] = start[j]
            in_set[start[j]] = True
            count += 1
    return count


@numba.njit(cache=True, nogil=True, inline="always")
def _on_active_set(R, count, act, V, tau, b, b_A, x0, y, v, mult):
    """On the ``count`` active constraints ``act`` as equalities (their QR in V, tau, R):
    ``v = R_1^{-T} b_A - Q_1' x0`` (the minimiser is ``x0 + Q_1 v``) and the multipliers
    ``mult = R_1^{-1} v``, unclipped (b_A, y: scratch)."""
    for slot in range(count):
        b_A[slot] = b[act[slot]]
    _solve_lower_transposed(R, count, b_A, v)
    y[:] = x0
    _apply_qt(V, tau, count, y)
    for slot in range(count):
        v[slot] -= y[slot]
    _solve_upper(R, count, v, mult)


@numba.njit(cache=True, nogil=True)
def _dual_feasible_start(R, count, A_t, act, m, V, tau, b, b_A, x0, y, v, mult, present, tol):
    """Whether the ``count`` start constraints in ``act`` (their QR in V, tau, R) have
    their bounds present, independent normals (no pivot ``|R[j, j]|`` below ``DEPENDENT``
    times its column's norm), lie on no row that contradicts itself (``lo - hi > tol``:
    its other side is never scanned while one side is active) and have multipliers >= 0
    on them as equalities (:func:`_on_active_set`; b_A, y, v, mult: scratch)."""
    n = x0.shape[0]
    for slot in range(count):
        j = act[slot]
        q = j + m if j < m else j - m
        if not present[j] or (present[q] and b[j] + b[q] > tol):
            return False
    for slot in range(count):
        norm = 0.0
        for c in range(n):
            e = _normal(A_t, act[slot], c, m)
            norm += e * e
        if not abs(R[slot, slot]) > DEPENDENT * math.sqrt(norm):
            return False
    _on_active_set(R, count, act, V, tau, b, b_A, x0, y, v, mult)
    for slot in range(count):
        if not mult[slot] >= 0.0:
            return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def _normal(A_t, j, c, m):
    """Component c of the one-sided constraint j's normal: ``A_t[j]`` (j < m), ``-A_t[j - m]``."""
    return A_t[j, c] if j < m else -A_t[j - m, c]


@numba.njit(cache=True, nogil=True)
def _back(M, x, out_x, i):
    """``out_x[i] = L^{-T} x``."""
    n = x.shape[0]
    for c in range(n):
        acc = 0.0
        for k in range(n):
            acc += M[k, c] * x[k]
        out_x[i, c] = acc


@numba.njit(cache=True, nogil=True)
def _objective(Hi, f, out_x, out_obj, i):
    """``1/2 x'Hx + f'x`` of problem i (NaN where x is)."""
    n = f.shape[1]
    quad, lin = 0.0, 0.0
    for c in range(n):
        acc = 0.0
        for k in range(n):
            acc += Hi[c, k] * out_x[i, k]
        quad += out_x[i, c] * acc
        lin += f[i, c] * out_x[i, c]
    out_obj[i] = 0.5 * quad + lin


@numba.njit(cache=True, nogil=True, inline="always")
def _add_column(V, tau, R, j, y):
    """Householder QR, one column: y (n,), the column in slot j, is overwritten by the
    reflections of slots 0..j-1 (applied in order, as a QR of all columns at once applies
    them); its part above row j becomes ``R[:j, j]``, the rest reflection j,
    ``I - tau v v'``: v in ``V[j:, j]``, ``tau[j] = 2 / (v'v)`` (v = 0 and tau = 0 where
    nothing lies below the pivot, as LAPACK's) and ``R[j, j]`` (LAPACK's sign: opposite to
    the pivot's)."""
    n = y.shape[0]
    for k in range(j):
        _reflect(V, tau, k, y)
        R[k, j] = y[k]
    sq = 0.0
    for c in range(j + 1, n):
        sq += y[c] * y[c]
    pivot = y[j]
    if sq == 0.0:
        R[j, j], tau[j] = pivot, 0.0
        for c in range(j, n):
            V[c, j] = 0.0
        return
    norm = math.sqrt(pivot * pivot + sq)
    beta = -norm if pivot >= 0.0 else norm
    R[j, j] = beta
    V[j, j] = pivot - beta
    for c in range(j + 1, n):
        V[c, j] = y[c]
    tau[j] = 2.0 / (V[j, j] * V[j, j] + sq)


@numba.njit(cache=True, nogil=True, inline="always")
def _reflect(V, tau, k, y):
    """y (n,) by reflection k: ``y -= tau v (v'y)``, v = ``V[k:, k]`` (no division, no
    branch: this is the kernel's innermost loop)."""
    n = y.shape[0]
    acc = 0.0
    for c in range(k, n):
        acc += V[c, k] * y[c]
    scale = acc * tau[k]
    for c in range(k, n):
        y[c] -= scale * V[c, k]


@numba.njit(cache=True, nogil=True, inline="always")
def _apply_qt(V, tau, k, y):
    """``y = Q' y`` (Q = H_0 ... H_{k-1}, the first k reflections): ``y[:k] = Q_1' y``."""
    for j in range(k):
        _reflect(V, tau, j, y)


@numba.njit(cache=True, nogil=True, inline="always")
def _apply_q(V, tau, k, y):
    """``y = Q y``: ``Q_1 y[:k]`` where ``y[k:] = 0``."""
    for j in range(k - 1, -1, -1):
        _reflect(V, tau, j, y)


@numba.njit(cache=True, nogil=True, inline="always")
def _solve_upper(R, k, rhs, out):
    """``out[:k] = R_1^{-1} rhs[:k]`` by back substitution (R_1 = ``R[:k, :k]``, upper
    triangular); ``out[k:] = 0``, as a solve with the identity in the empty slots."""
    n = out.shape[0]
    for slot in range(n - 1, -1, -1):
        if slot >= k:
            out[slot] = 0.0
            continue
        acc = rhs[slot]
        for c in range(slot + 1, k):
            acc -= R[slot, c] * out[c]
        out[slot] = acc / R[slot, slot]


@numba.njit(cache=True, nogil=True, inline="always")
def _solve_lower_transposed(R, k, rhs, out):
    """``out[:k] = R_1^{-T} rhs[:k]`` by forward substitution; ``out[k:] = 0``."""
    n = out.shape[0]
    for slot in range(n):
        if slot >= k:
            out[slot] = 0.0
            continue
        acc = rhs[slot]
        for c in range(slot):
            acc -= R[c, slot] * out[c]
        out[slot] = acc / R[slot, slot]
