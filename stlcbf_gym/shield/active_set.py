"""Exact dense QP solver: a batched dual active-set method (Goldfarb & Idnani, 1983).

Solves N independent, strictly convex problems at once,

    min_x 1/2 x'Hx + f'x   s.t.  lo <= A x <= hi        (x: n unknowns, m two-sided rows)

to the rounding error of the data, however thin the feasible set (OSQP's ADMM stalls on
slivers between nearly parallel rows). A two-sided row is two one-sided constraints
``C_j x >= b_j`` (``a x >= lo`` and ``-a x >= -hi``); a bound of magnitude >= 1e30 (or
inf) is absent and never enters; ``lo == hi`` is an equality row.

The dual method starts at the unconstrained minimiser ``-H^{-1} f`` (or, given
``start``, at the minimiser on those constraints as equalities, which the caller knows to
be dual feasible) and keeps the multipliers of its active set nonnegative while it
repairs, one at a time, the most violated constraint ``p`` (most violated in distance,
``violation / |L^{-1} C_p|``):

* primal direction ``z`` = the step that keeps the active rows fixed, dual direction
  ``r`` = how their multipliers change per unit of ``p``'s multiplier;
* the full step lands on ``p`` and adds it to the active set; a partial step stops where
  an active multiplier reaches 0 and drops that constraint first;
* ``z = 0`` means ``p`` depends linearly on the active set (a duplicate row): then only
  the multipliers move, and if no active multiplier can block either, no point
  satisfies the active rows and ``p``: infeasible;
* an active row is left out of the scan whole (its other side holds while one side is an
  equality), and a row that contradicts itself (``lo - hi > tol``, from the bounds as
  given) is infeasible as soon as one side enters.

The active rows stay linearly independent, so at most n are active, and the answer is
the exact vertex even where more than n rows meet. All N problems advance together in
vectorised array code: no loop over problems or rows, only over iterations; finished
problems leave the working set.

Factorisation. The problem is solved in ``x~ = L' x`` (``H = L L'``), where ``H`` is the
identity. Each iteration refactorises ``L^{-1} N`` (N: the active normals, at most n
columns, kept leading and padded with zeros) by a fresh batched QR, instead of the
Givens updates of the original paper: for n <= ~35 a factorisation costs little more
than an update, accumulates no rounding over iterations, and is one call (``qr``,
``solve``, ``cholesky``) that exists in numpy and torch alike. QR rather than the
normal equations ``N'H^{-1}N`` keeps the conditioning that of N, not its square, which
matters on nearly parallel rows. The code uses only operations that numpy and torch
share (``where``, integer-array indexing, ``concatenate``/``cat``, ``matmul``, ``linalg``),
so that it can later run on torch tensors as it is.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

SOLVED, INFEASIBLE, MAX_ITER = 0, 1, 2
STATUS_NAMES = ("solved", "infeasible", "max_iter")
#: The default feasibility tolerance (units of the rows) of every solve.
TOL = 1e-9
#: A bound of at least this magnitude is absent (OSQP's infinity; inf works too).
NO_BOUND = 1e30
#: A row's residual ``C_j x - b_j`` is computed to about ``eps |C_j| |x|`` (transformed
#: space): a violation counts only beyond ``tol`` plus this many times that, so that
#: rounding at a far vertex is not read as a violated (and then "infeasible") row.
ROUNDING = 8 * np.finfo(float).eps
#: ``p`` counts as linearly dependent on the active set when the part of its normal
#: (metric ``H^{-1}``) outside their span is below this fraction of it: a sine of the
#: angle between ``p`` and the span of 1e-10.
DEPENDENT = 1e-10


@dataclass(frozen=True)
class ActiveSetResult:
    """Solutions of N problems; :func:`solve` returns the same fields without the N axis.

    Attributes:
        x: (N, n) minimisers; NaN rows where not solved.
        status: (N,) int8, ``SOLVED``, ``INFEASIBLE`` or ``MAX_ITER`` (``STATUS_NAMES``).
        iterations: (N,) int64, primal-dual steps taken.
        objective: (N,) ``1/2 x'Hx + f'x``; NaN where not solved.
        multipliers: (N, m) ``y`` with ``H x + f = A' y``: ``y_i > 0`` on an active lower
            bound, ``< 0`` on an active upper bound, 0 on an inactive row (and NaN where
            not solved).
        active: (N, m) int8: +1 where the lower bound is in the final active set, -1 the
            upper bound, 0 neither.
    """

    x: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    objective: np.ndarray
    multipliers: np.ndarray
    active: np.ndarray

    @property
    def solved(self) -> np.ndarray:
        """(N,) bool: status is ``SOLVED``."""
        return self.status == SOLVED


def solve(H, f, A, lo, hi, *, tol: float = TOL, max_iter: int | None = None) -> ActiveSetResult:
    """One problem: H (n, n), f (n,), A (m, n), lo and hi (m,). :func:`solve_batch` on
    N = 1; the result's fields lose the batch axis (x (n,), status a 0-d int8, ...)."""
    f, A, lo, hi = (np.asarray(v, dtype=float) for v in (f, A, lo, hi))
    if f.ndim != 1 or A.ndim != 2 or lo.ndim != 1 or hi.ndim != 1:
        raise ValueError(f"solve takes one problem: f (n,), A (m, n), lo and hi (m,); got f {f.shape}, "
                         f"A {A.shape}, lo {lo.shape}, hi {hi.shape} (use solve_batch for a batch)")
    result = solve_batch(H, f[None], A[None], lo[None], hi[None], tol=tol, max_iter=max_iter)
    return ActiveSetResult(*(getattr(result, fld.name)[0] for fld in dataclasses.fields(result)))


def solve_batch(H, f, A, lo, hi, *, tol: float = TOL, max_iter: int | None = None,
                compiled: bool = False, start=None, fallback=None) -> ActiveSetResult:
    """Solve N problems ``min 1/2 x'Hx + f'x  s.t.  lo <= A x <= hi``.

    Args:
        H: (n, n) shared by all problems, or (N, n, n); symmetric positive definite.
        f: (N, n). A: (N, m, n). lo, hi: (N, m); entries of magnitude >= ``NO_BOUND``
            (1e30) or infinite mean "no bound".
        tol: feasibility tolerance, in the units of the rows: a solution satisfies
            ``lo - tol <= A x <= hi + tol``, give or take the rounding of the residual
            (``ROUNDING |a_i L^{-T}| |L' x|``, about 2e-15 |a_i| |x| for ``H = I``),
            which matters only far out (|x| ~ 1e5 and beyond).
        max_iter: iteration limit per problem; default ``4 (n + m)``.
        compiled: solve with the compiled kernel (:mod:`~stlcbf_gym.shield.active_set_numba`,
            the same steps one problem at a time: far less per call on a few problems) instead
            of this array code (the default, as the single filter has always solved).
        start: one-sided constraints active from the start: ``j`` is ``A_j x >= lo_j``,
            ``m + j`` is ``A_j x <= hi_j``. Either (k,), shared by all problems, their
            bounds present, or (N, k), each problem's own (entries -1: none; e.g. the
            active set of its last solve, :func:`start_from_active`). The caller vouches
            that their normals are independent and that the minimiser on them as
            equalities is dual feasible (multipliers >= 0), e.g. the bounds ``s >= 0`` of
            slacks whose cost rises at 0: the solve then starts there, without the
            iterations that would add them one at a time (a slack that ends positive costs
            one to drop its bound again). A problem whose start is empty, or breaks the
            promise (a multiplier < 0, dependent normals, a bound absent, or a row that
            contradicts itself, ``lo - hi > tol``), starts from ``fallback`` instead, and
            where that breaks it too, cold. Default: none (the unconstrained minimiser).
            The minimiser is the same from any start, to the solver's tolerance: a row
            violated by less than ``tol`` is not added by a cold start, but is kept exact
            by a start that holds it, so where two nearly parallel rows meet the two
            answers may differ by about ``tol / sin(angle)``, both feasible to ``tol``.
        fallback: one-sided constraints (k',), shared, their bounds present: where a
            problem's ``start`` is empty or breaks the promise. Default: none.

    Returns:
        :class:`ActiveSetResult`. Each problem's answer is the one it gets alone.
    """
    H, f, A, lo, hi = _checked(H, f, A, lo, hi)
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0 (units of the rows), got {tol!r}")
    N, m, n = A.shape
    if max_iter is None:
        max_iter = 4 * (n + m)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")

    start = _checked_start(start, lo, hi, n)
    fallback = _checked_start(fallback, lo, hi, n, name="fallback")
    L_inv = _inverse_cholesky(H)                                  # (n, n) or (N, n, n)
    if compiled:
        return solve_factored((H, L_inv), f, A, lo, hi, tol, max_iter, start, fallback)
    L_inv_t = np.swapaxes(L_inv, -1, -2)
    # (N, m, n): the rows in x~ = L' x (one (N m, n) product for a shared H: numpy's
    # broadcast matmul over a stack is ~7x slower)
    A_t = (A.reshape(-1, n) @ L_inv_t).reshape(N, m, n) if L_inv_t.ndim == 2 else A @ L_inv_t
    b = np.concatenate([lo, -hi], axis=1)  # (N, 2m): C_j x~ >= b_j, C = [A_t; -A_t] (_normals)
    present = np.abs(b) < NO_BOUND
    b = np.where(present, b, 0.0)
    norm = np.sqrt(np.sum(A_t * A_t, axis=-1))
    norm = np.concatenate([norm, norm], axis=1)
    inv_scale = 1.0 / np.where(norm > 0, norm, 1.0)               # a zero row keeps its raw violation
    x0 = -_matvec(L_inv, f)                                       # (N, n): -L^{-1} f, the start

    out_x = np.full((N, n), np.nan)
    out_lam = np.zeros((N, 2 * m))
    out_in = np.zeros((N, 2 * m), dtype=bool)
    out_status = np.full(N, MAX_ITER, dtype=np.int8)
    out_iter = np.zeros(N, dtype=np.int64)
    if m == 0:  # no rows: the unconstrained minimiser
        out_status[:] = SOLVED
        out_x = _matvec(L_inv_t, x0)

    # The working set: every array of the problems still running, compacted as they finish.
    ids = np.arange(N) if m else np.arange(0)
    data = (A_t, b, present, inv_scale, ROUNDING * norm, x0)
    act = np.full((N, n), -1)          # active constraints, in leading slots, -1 = empty
    if m and (start.size or fallback.size):
        own = np.broadcast_to(start, (N, start.shape[-1]))
        if start.ndim == 2:  # each problem's own start: its entries into the leading slots
            own = np.take_along_axis(own, np.argsort(own < 0, axis=1, kind="stable"), axis=1)
        act[:, : own.shape[1]] = own
        on_fallback = ~np.any(act >= 0, axis=1)
        act[on_fallback, : fallback.size] = fallback
        # a start that is not what the caller vouched for is dropped: the fallback, then the cold start
        broken = _breaks_promise(act, A_t, b, present, x0, tol)
        act[broken] = -1
        retry = np.nonzero(broken & ~on_fallback)[0]
        if retry.size and fallback.size:
            act[retry, : fallback.size] = fallback
            act[retry[_breaks_promise(act[retry], A_t[retry], b[retry], present[retry], x0[retry], tol)]] = -1
    u = np.zeros((N, n))               # their multipliers (the start's: the first iteration's)
    in_set = np.zeros((N, 2 * m), dtype=bool)
    filled = np.nonzero(act >= 0)
    in_set[filled[0], act[filled]] = True
    p = np.full(N, -1)                 # the constraint being added, -1 = none
    u_p = np.zeros(N)                  # its multiplier so far
    its = np.zeros(N, dtype=np.int64)
    x = x0
    state = (x, act, u, in_set, p, u_p, its)
    slots = np.arange(n)
    cons = np.arange(2 * m)
    while ids.size:
        (A_l, b_l, present_l, inv_scale_l, rounding_l, x0_l), (x, act, u, in_set, p, u_p, its) = data, state
        live = np.arange(ids.size)
        Q, R, filled = _factor(A_l, act)
        # Between repairs x is the minimiser on the active rows as equalities (GI's
        # invariant): computed from the factorisation rather than as the sum of the
        # steps, whose rounding would build up (seen: 5e-8 at a vertex of rows 1e-4 apart).
        fresh = p < 0
        x_a, u_a = _on_active_set(Q, R, filled, act, b_l, x0_l)
        u_a = np.maximum(u_a, 0.0)
        x = np.where(fresh[:, None], x_a, x)
        u = np.where(fresh[:, None], u_a, u)
        Ax = _matvec(A_l, x)
        # an active row is left out of the scan whole: its other side holds while one side
        # is an equality (where lo <= hi + tol; a row that contradicts itself is caught as it
        # enters, below), and its residual would be rounding, read at a large bound as a
        # violation of a dependent constraint, hence "infeasible"
        other = np.concatenate([in_set[:, m:], in_set[:, :m]], axis=1)
        s = np.where(present_l & ~in_set & ~other, np.concatenate([Ax, -Ax], axis=1) - b_l, np.inf)
        violated = s < -(tol + rounding_l * np.sqrt(np.sum(x * x, axis=-1, keepdims=True)))
        pick = np.argmin(np.where(violated, s * inv_scale_l, np.inf), axis=1)
        solved = fresh & ~np.any(violated, axis=1)
        out_of_iterations = ~solved & (its >= max_iter)
        p = np.where(fresh, pick, p)
        u_p = np.where(fresh, 0.0, u_p)

        # z: n_p's part outside the span of the active normals; r: the coefficients of
        # the part inside (N r), zero in empty slots.
        n_p = _normals(A_l, p[:, None])[:, 0]                                      # (L, n)
        w = np.where(filled, _matvec(np.swapaxes(Q, -1, -2), n_p), 0.0)
        z = n_p - _matvec(Q, w)
        r = np.linalg.solve(R, w[..., None])[..., 0]
        zz = np.sum(z * z, axis=-1)
        dependent = zz <= (DEPENDENT ** 2) * np.sum(n_p * n_p, axis=-1)

        blocks = filled & (r > 0)
        ratio = np.where(blocks, u / np.where(blocks, r, 1.0), np.inf)
        k = np.argmin(ratio, axis=1)
        t_dual = np.min(ratio, axis=1)
        s_p = s[live, p]
        t_full = np.where(dependent, np.inf, -s_p / np.where(dependent, 1.0, zz))
        infeasible = dependent & np.isinf(t_dual) & ~solved & ~out_of_iterations
        step = ~(solved | out_of_iterations | infeasible)
        full = step & (t_full <= t_dual)
        # a row whose bounds are further apart than tol the wrong way round (lo - hi > tol,
        # from the bounds as given) is infeasible as soon as one side is active
        q = (p + m) % (2 * m)  # p's other side
        contradicts = present_l[live, p] & present_l[live, q] & (b_l[live, p] + b_l[live, q] > tol)
        infeasible = infeasible | (full & contradicts)
        done = solved | out_of_iterations | infeasible
        t = np.where(step, np.minimum(t_dual, t_full), 0.0)
        x = x + np.where(dependent, 0.0, t)[:, None] * z
        u = np.maximum(u - t[:, None] * r, 0.0)
        u_p = u_p + t
        partial = step & ~full
        dropped = act[live, k]
        in_set = (in_set | (full[:, None] & (cons == p[:, None]))) & ~(partial[:, None] & (cons == dropped[:, None]))
        # p goes into the first empty slot; slot k is dropped by shifting the slots after it down
        add = full[:, None] & (slots == np.sum(filled, axis=1)[:, None])
        shift = partial[:, None] & (slots >= k[:, None])
        act_down = np.concatenate([act[:, 1:], np.full_like(act[:, :1], -1)], axis=1)
        u_down = np.concatenate([u[:, 1:], np.zeros_like(u[:, :1])], axis=1)
        act = np.where(add, p[:, None], np.where(shift, act_down, act))
        u = np.where(add, u_p[:, None], np.where(shift, u_down, u))
        p = np.where(full, -1, p)
        its = its + step
        state = (x, act, u, in_set, p, u_p, its)

        if np.any(done):
            d, g = np.nonzero(done)[0], ids[done]
            out_status[g] = np.where(solved[d], SOLVED, np.where(infeasible[d], INFEASIBLE, MAX_ITER))
            out_iter[g] = its[d]
            d, g = d[solved[d]], g[solved[d]]
            out_x[g] = _matvec(L_inv_t if L_inv_t.ndim == 2 else L_inv_t[g], x[d])
            onehot = act[d][:, :, None] == cons                                    # (D, n slots, 2m)
            out_lam[g] = np.sum(np.where(onehot, u[d][:, :, None], 0.0), axis=1)
            out_in[g] = in_set[d]
            keep = ~done
            ids = ids[keep]
            data = tuple(v[keep] for v in data)
            state = tuple(v[keep] for v in state)

    solved = out_status == SOLVED
    Hx = (H @ out_x[..., None])[..., 0]
    objective = 0.5 * np.sum(out_x * Hx, axis=-1) + np.sum(f * out_x, axis=-1)
    multipliers = np.where(solved[:, None], out_lam[:, :m] - out_lam[:, m:], np.nan)
    active = (out_in[:, :m].astype(np.int8) - out_in[:, m:].astype(np.int8))
    return ActiveSetResult(out_x, out_status, out_iter, objective, multipliers, active)


def factor(H) -> tuple[np.ndarray, np.ndarray]:
    """A metric H (n, n) or (N, n, n) checked and factored once, for a caller that solves
    many batches with it (:func:`solve_factored`): ``(H, L^{-1})``, float arrays of H's
    shape (``ValueError`` unless H is finite, symmetric and positive definite)."""
    try:
        H = np.asarray(H, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"H must be a numeric array, got {type(H).__name__} {H!r:.80}") from None
    if H.ndim not in (2, 3) or H.shape[-1] != H.shape[-2] or H.shape[-1] < 1:
        raise ValueError(f"H must have shape (n, n) or (N, n, n) with n >= 1, got {H.shape}")
    _check_metric(H)
    return H, _inverse_cholesky(H)


def solve_factored(factor: tuple[np.ndarray, np.ndarray], f: np.ndarray, A: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, tol: float = TOL, max_iter: int | None = None,
                   start: np.ndarray | None = None, fallback: np.ndarray | None = None) -> ActiveSetResult:
    """:func:`solve_batch` by the compiled kernel, without its input checks: for a caller
    that builds the problems itself and vouches for them, where the checks would cost
    more than the few solves (:func:`solve_batch` after its checks).

    factor: :func:`factor`'s, for H (n, n) or (N, n, n). f (N, n), A (N, m, n) finite
    float64; lo, hi (N, m) float64 without NaN. tol > 0; max_iter default ``4 (n + m)``;
    start (k,) or (N, k) and fallback (k',) int64 as :func:`solve_batch`'s (default none).
    """
    from . import active_set_numba  # numba compiles on first use

    H, L_inv = factor
    n, m = A.shape[2], A.shape[1]
    start = NO_START if start is None else start
    return ActiveSetResult(*active_set_numba.solve(L_inv, H, f, A, lo, hi, tol,
                                                   4 * (n + m) if max_iter is None else max_iter,
                                                   np.ascontiguousarray(start[None] if start.ndim == 1 else start),
                                                   NO_START if fallback is None else fallback))


#: :func:`solve_factored`'s default ``start``: none.
NO_START = np.zeros(0, dtype=np.int64)


def start_from_active(active: np.ndarray, n: int) -> np.ndarray:
    """Each problem's active set as a ``start`` (N, n) int64 for its next solve: the
    one-sided constraints of ``ActiveSetResult.active`` (N, m) int8 (+1: ``j``, the
    lower bound; -1: ``m + j``, the upper), in row order, -1 in the empty slots (all -1
    for a problem not solved: its ``active`` is 0). A ``ValueError`` names a bad
    ``active``: not (N, m) integers in {-1, 0, +1}, or more than n nonzero in a row."""
    from .active_set3_numba import start_of

    value = np.asarray(active)
    if value.ndim != 2 or value.dtype.kind not in "iu" or np.any(np.abs(value) > 1) \
            or np.any(np.sum(value != 0, axis=1) > n):
        limit = "three" if n == 3 else f"n = {n}"
        raise ValueError(f"active must be an (N, m) integer array of -1, 0, +1 with at most {limit} nonzero entries "
                         f"a row, got shape {value.shape}, dtype {value.dtype}")
    out = np.empty((value.shape[0], n), dtype=np.int64)
    start_of(np.ascontiguousarray(value, dtype=np.int8), out)
    return out


def _checked_start(start, lo: np.ndarray, hi: np.ndarray, n: int, name: str = "start") -> np.ndarray:
    """``start`` as an int64 array: (k,) distinct one-sided constraints of the rows lo, hi
    (N, m), each bound present in every problem, k <= n; or, for ``start`` only, (N, k),
    each row's entries >= 0 distinct, -1 for none, k <= n. A ``ValueError`` names it."""
    if start is None or (np.ndim(start) in (1, 2) and np.size(start) == 0):  # (0,) or (N, 0): none
        return NO_START
    N, m = lo.shape
    value = np.asarray(start)
    shared = value.ndim == 1
    per_problem = name == "start" and value.ndim == 2 and value.shape[0] == N
    ok = (shared or per_problem) and value.dtype.kind in "iu" and np.all((value >= -per_problem) & (value < 2 * m))
    if ok:
        ordered = np.sort(value.reshape(-1, value.shape[-1]), axis=1)
        ok = not np.any((ordered[:, 1:] == ordered[:, :-1]) & (ordered[:, 1:] >= 0))
    if not ok:
        shapes = "(k,)" if name == "fallback" else f"(k,) or (N, k) = ({N}, k) with -1 for none"
        raise ValueError(f"{name} must be distinct one-sided constraints {shapes}, integers in [0, {2 * m}) "
                         f"(j: lo_j, m + j: hi_j), got {start!r:.80}")
    if value.shape[-1] > n:
        raise ValueError(f"{name} must name at most n = {n} constraints (independent normals), got {value.shape[-1]}")
    if shared and not np.all(np.abs(np.concatenate([lo, -hi], axis=1)[:, value]) < NO_BOUND):
        raise ValueError(f"{name} names a constraint whose bound is absent (|bound| >= {NO_BOUND:g}): "
                         f"{start!r:.80}")
    return value.astype(np.int64)


def _inverse_cholesky(H):
    """``L^{-1}`` of ``H = L L'`` (..., n, n); ``ValueError`` unless H is positive definite."""
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise ValueError("H must be positive definite (the QP strictly convex)") from None
    return np.linalg.inv(L)


def _matvec(M, v):
    """(..., n, k) @ (..., k) -> (..., n)."""
    return (M @ v[..., None])[..., 0]


def _normals(A, j):
    """Normals of the one-sided constraints j (L, k): ``A_j`` for ``j < m`` (the lower
    bound of row j), ``-A_{j-m}`` otherwise (the upper bound). A (L, m, n); returns
    (L, k, n)."""
    m = A.shape[1]
    rows = A[np.arange(A.shape[0])[:, None], j % m]
    return np.where((j < m)[..., None], rows, -rows)


def _factor(A, act):
    """QR of the active normals as columns: A (L, m, n) the rows (in ``x~``), act (L, n)
    the active constraints in leading slots (-1 empty, see :func:`_normals`). Returns
    Q (L, n, n), R (L, n, n) with the identity in place of the empty slots' rows and
    columns (so that a solve with it leaves those slots 0), and filled (L, n) bool."""
    filled = act >= 0
    normals = _normals(A, act)                                                   # (L, slots, n)
    Q, R = np.linalg.qr(np.where(filled[:, None, :], np.swapaxes(normals, -1, -2), 0.0))
    both = filled[:, :, None] & filled[:, None, :]
    return Q, np.where(both, R, np.eye(act.shape[1])), filled


def _on_active_set(Q, R, filled, act, b, x0):
    """The minimiser of ``1/2 |x~ - x0|^2`` subject to the active rows as equalities
    ``N' x~ = b_A``, and its multipliers (clipped at 0), from the factorisation
    ``N = Q_1 R_1`` of :func:`_factor`: ``x~ = x0 + Q_1 v`` with
    ``v = R_1^{-T} b_A - Q_1' x0`` and ``R_1 lam = v``. b (L, 2m), x0 (L, n); returns
    x~ (L, n) and the multipliers (L, n slots), unclipped."""
    b_A = np.where(filled, b[np.arange(b.shape[0])[:, None], act], 0.0)
    v = np.linalg.solve(np.swapaxes(R, -1, -2), b_A[..., None])[..., 0] - np.where(
        filled, _matvec(np.swapaxes(Q, -1, -2), x0), 0.0)
    lam = np.linalg.solve(R, v[..., None])[..., 0]
    return x0 + _matvec(Q, v), lam


def _breaks_promise(act, A, b, present, x0, tol):
    """(L,) bool: problems whose start ``act`` (L, n) (leading slots, -1 empty) is not
    empty and names an absent bound, a row that contradicts itself (``lo - hi > tol``) or
    a set that is not :func:`_dual_feasible`; rows A (L, m, n) in ``x~``, bounds b and
    present (L, 2m), x0 (L, n)."""
    m = A.shape[1]
    filled = act >= 0
    j, q = np.where(filled, act, 0), np.where(filled, (act + m) % (2 * m), 0)
    rows = np.arange(act.shape[0])[:, None]
    bad = ~present[rows, j] | (present[rows, q] & (b[rows, j] + b[rows, q] > tol))
    return np.any(filled, axis=1) & (np.any(filled & bad, axis=1) | ~_dual_feasible(A, act, b, x0))


def _dual_feasible(A, act, b, x0):
    """(L,) bool: the active set ``act`` (L, n) of each problem (rows A (L, m, n) in
    ``x~``, bounds b (L, 2m), start x0 (L, n)) has independent normals (no pivot of their
    QR below ``DEPENDENT`` times its column's norm) and multipliers >= 0 on it as equalities."""
    Q, R, filled = _factor(A, act)
    norms = np.sqrt(np.sum(_normals(A, act) ** 2, axis=-1))                     # (L, slots)
    pivots = np.abs(np.diagonal(R, axis1=-2, axis2=-1))
    independent = np.all(~filled | (pivots > DEPENDENT * norms), axis=1)
    R = np.where(independent[:, None, None], R, np.eye(act.shape[1]))            # (their solve is not read)
    _, lam = _on_active_set(Q, R, filled, act, b, x0)
    return independent & np.all(~filled | (lam >= 0.0), axis=1)


def _checked(H, f, A, lo, hi):
    """The data as float arrays of consistent shapes (see :func:`solve_batch`), or a
    ``ValueError`` that names the argument."""
    arrays = []
    for name, value in (("H", H), ("f", f), ("A", A), ("lo", lo), ("hi", hi)):
        try:
            arrays.append(np.asarray(value, dtype=float))
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a numeric array, got {type(value).__name__} {value!r:.80}") from None
    H, f, A, lo, hi = arrays
    if f.ndim != 2 or f.shape[1] < 1:
        raise ValueError(f"f must have shape (N, n) with n >= 1, got {f.shape}")
    N, n = f.shape
    if A.ndim != 3 or A.shape[0] != N or A.shape[2] != n:
        raise ValueError(f"A must have shape (N, m, n) = ({N}, m, {n}), got {A.shape}")
    m = A.shape[1]
    for name, v in (("lo", lo), ("hi", hi)):
        if v.shape != (N, m):
            raise ValueError(f"{name} must have shape (N, m) = ({N}, {m}), got {v.shape}")
        if np.isnan(v).any():
            raise ValueError(f"{name} must not contain NaN (use +-inf or +-1e30 for no bound)")
    if H.shape not in ((n, n), (N, n, n)):
        raise ValueError(f"H must have shape (n, n) = ({n}, {n}) or (N, n, n) = ({N}, {n}, {n}), got {H.shape}")
    for name, v in (("f", f), ("A", A)):
        if not np.isfinite(v).all():
            raise ValueError(f"{name} must be finite (no NaN or inf)")
    _check_metric(H)
    return H, f, A, lo, hi


def _check_metric(H):
    """``ValueError`` unless H (..., n, n) is finite and symmetric (to 1e-12 relative)."""
    if not np.isfinite(H).all():
        raise ValueError("H must be finite (no NaN or inf)")
    if np.any(np.abs(H - np.swapaxes(H, -1, -2)) > 1e-12 * np.max(np.abs(H), initial=0.0)):
        raise ValueError("H must be symmetric (to 1e-12 relative)")
