"""Exact batched QP solver for three unknowns: the dual active-set method of
:mod:`~stlcbf_gym.shield.active_set` with every linear-algebra step in closed form.

Solves N independent problems (the shield's plain QP, one per robot)

    min_z 1/2 z'Hz + f'z   s.t.  lo <= A z <= hi        (z in R^3, m two-sided rows)

with the semantics, tolerances, guards and result of
:func:`~stlcbf_gym.shield.active_set.solve_batch`: absent bounds are those of magnitude
>= ``NO_BOUND``, ``lo == hi`` is an equality row, status ``SOLVED``, ``INFEASIBLE`` or
``MAX_ITER``.

In ``x = L'z`` (``H = L L'``) the problem is the Euclidean projection of ``x0 = -L^{-1} f``
onto a polytope of R^3, so at most three one-sided constraints ``n x >= b`` (unit
normals ``n``, the rows' ``L^{-1} a`` scaled) are active, and every linear-algebra step has
a closed form. The active normals fill the leading slots of a basis ``B`` of R^3, the
other slots are padded with vectors orthogonal to their span (none active: ``e_x`` and
two more; one, ``n_1``: two unit vectors orthogonal to it, Duff et al.'s branchless
construction; two: ``c = n_1 x n_2``), and the dual basis ``D`` (``d_i . B_j = delta_ij``)
is three cross products over the triple product ``det B``. Then:

* the point on the active set, recomputed after each full step rather than accumulated:
  ``x = x0 + sum_active (b_i - n_i.x0) d_i``, with multipliers ``u_i = d_i.(x - x0)``;
* the primal direction for the constraint ``p`` being added is the padded part of
  ``n_p = sum_j (d_j.n_p) B_j`` (none active: ``n_p``; one: ``n_p`` less its component
  along ``n_1``; two: ``(c.n_p / |c|^2) c``; three: 0), the dual direction
  ``r_i = d_i.n_p`` on the active slots;
* linear dependence (``|z| <= 1e-10 |n_p|``) and infeasibility are judged as in
  ``active_set``.

Two-sided rows are scanned once (m residuals, not 2m): a row's excess is
``max(lo - tol - a z, a z - hi - tol) / |L^{-1} a|``, its distance beyond the tolerance,
and the most violated row is the one of largest excess. An active row is left out of
the scan whole, so a row that contradicts itself (``lo - hi > tol``) is declared
infeasible as soon as one of its sides becomes active (as in ``active_set``). Residuals
are taken in z on the rows as given (``a z = n x``), so only the few normals in play are
ever transformed.

A warm start (``start=``, per problem: e.g. its active set at the previous solve of a
sequence) fills the leading slots; it is kept if the minimiser with its constraints as
equalities is dual feasible (multipliers >= 0) and their normals well conditioned, and
replaced by the cold start otherwise, so the minimiser is the same either way (to the
tolerance, see :func:`solve_batch3`). A problem whose start is its active set at the
answer ends after one scan of its rows.

Every step is an elementwise operation on (3, L) or (3, 3, L) arrays of the L problems
still running, lanes last, plus one batched (L, m, 3) @ (L, 3) product and four
elementwise passes over (L, m) for the residuals per iteration. Finished problems leave the working set
once they are a quarter of it. No loop over problems or rows, only over iterations.

Backends. The code is written once against the array API (through ``array_api_compat``):
numpy arrays (or lists) in give numpy arrays out, torch tensors (CPU or CUDA) in give
tensors on the same device out, by the same algorithm step for step. On the CPU, numpy
inputs go by default to :mod:`~stlcbf_gym.shield.active_set3_numba`, the same steps
compiled as loops over problems and rows (``compiled=False`` runs this array code on
them): the array code pays for about 200 array operations an iteration and a dozen
(N, m) temporaries, the compiled loops for the arithmetic only, and small batches pay for
Python, not for the maths (``benchmarks/bench_vector.py``'s ``compiled_over_array_code``
measures what the compiled loops buy).
"""
from __future__ import annotations

import math

import numpy as np
from array_api_compat import array_namespace, is_torch_array
from array_api_compat import device as device_of
from array_api_compat import numpy as xp_numpy

from . import active_set, active_set3_numba
from .active_set3_numba import START_INDEPENDENCE
from .active_set import DEPENDENT, INFEASIBLE, MAX_ITER, NO_BOUND, ROUNDING, SOLVED, ActiveSetResult

#: The default feasibility tolerance, in the units of the rows.
TOL = 1e-9


def max_iterations(m: int) -> int:
    """The default iteration limit for problems of m rows: ``4 (3 + m)``."""
    return 4 * (3 + m)

__all__ = ["factor3", "solve_batch3", "solve_factored3", "start_from_active"]

#: The records of the active set's slots, (RECORD, 3 slots, L): the unit normal n in x (3
#: rows), the bound b of ``n x >= b``, the factor w of ``n = w L^{-1} a`` (the row's sign
#: over its norm), the multiplier u and the constraint's index j (-1: empty slot).
NORMAL, BOUND, FACTOR, MULT, INDEX, RECORD = slice(0, 3), 3, 4, 5, 6, 7
#: Finished problems leave the working set once they are this fraction of it.
COMPACT = 0.25


def solve_batch3(H, f, A, lo, hi, *, tol: float = TOL, max_iter: int | None = None, start=None,
                 compiled: bool = True) -> ActiveSetResult:
    """Solve N problems ``min 1/2 z'Hz + f'z  s.t.  lo <= A z <= hi`` in three unknowns.

    Args:
        H: (3, 3) shared, or (N, 3, 3); symmetric positive definite.
        f: (N, 3). A: (N, m, 3). lo, hi: (N, m); entries of magnitude >= ``NO_BOUND``
            (1e30) or infinite mean "no bound". numpy arrays (or nested lists), or torch
            tensors on one device (then every result field is a tensor there).
        tol: feasibility tolerance in the units of the rows, as in
            :func:`~stlcbf_gym.shield.active_set.solve_batch`.
        max_iter: iteration limit per problem; default ``4 (3 + m)``.
        start: a warm start, or None (the cold start, from the unconstrained minimiser):
            (N, 3) integers, problem i's one-sided constraints active from the start
            (j < m the lower bound of row j, j >= m the upper bound of row j - m; -1 for
            none, in any slot), e.g. the active set of the problem's previous solve
            (:attr:`~stlcbf_gym.shield.active_set.ActiveSetResult.active`, by
            :func:`start_from_active`). Entries whose bound is absent, or on a row that
            contradicts itself (``lo - hi > tol``), are left out. The method starts from
            the minimiser with them as equalities if that point is dual feasible (its
            multipliers >= 0) and their normals are well conditioned (each one's part
            off the span of those before it above ``START_INDEPENDENCE`` = 1e-3), and
            from the cold start otherwise. The answer is the QP's unique minimiser
            either way, to the solver's tolerance: where active rows meet at an angle
            theta and hold within ``tol`` of each other (a thin sliver), two
            starts may end at points ``tol / sin theta`` apart, both within ``tol`` of
            every row.
        compiled: numpy inputs are solved by the compiled kernel
            (:mod:`~stlcbf_gym.shield.active_set3_numba`, the same steps; the default) or,
            with False, by this array code. torch tensors always take the array code.

    Returns:
        :class:`~stlcbf_gym.shield.active_set.ActiveSetResult`: x (N, 3), status (N,) int8,
        iterations (N,) int64, objective (N,), multipliers (N, m), active (N, m) int8.
        Each problem's answer is the one it gets alone.
    """
    xp, H, f, A, lo, hi = _checked(H, f, A, lo, hi)
    if isinstance(tol, bool) or not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0 (units of the rows), got {tol!r}")
    N, m = A.shape[0], A.shape[1]
    if max_iter is None:
        max_iter = max_iterations(m)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    dev = device_of(A)
    start = _checked_start(xp, start, lo, hi, tol)
    shared = H.ndim == 2
    L_inv, diagonal = _factor(xp, H)
    if compiled and xp is xp_numpy:
        return solve_factored3((H, L_inv, diagonal), f, A, lo, hi, tol, max_iter, start)
    # the entries of L^{-1} that can be nonzero (row, column): a diagonal or a lower triangle
    terms = ((0, 0), (1, 1), (2, 2)) if diagonal else ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))
    M = _lanes_last(xp, L_inv)                                                # (3, 3, 1 or N)
    x0 = -_apply(xp, M, xp.matrix_transpose(f), terms)                       # (3, N): the start, in x = L'z

    # |L^{-1} a_j|^2 of every row, as sums over the three components (numpy reduces a
    # short last axis, or multiplies by a (3,) vector, several times slower)
    if diagonal:
        h_inv = 1.0 / H[..., [0, 1, 2], [0, 1, 2]]
        h_inv = h_inv if shared else h_inv[:, None, :]
        q = _sum3(A[..., i] * A[..., i] * h_inv[..., i] for i in range(3))
    else:
        A_x = A @ xp.matrix_transpose(L_inv)
        q = _sum3(A_x[..., i] * A_x[..., i] for i in range(3))
    inv_norm = 1.0 / xp.sqrt(xp.where(q > 0.0, q, 1.0))                      # (N, m); 1 for a zero row
    lo_t = xp.where(lo < NO_BOUND, lo - tol, -xp.inf)                         # relaxed by tol, absent: -inf
    hi_t = xp.where(hi > -NO_BOUND, hi + tol, xp.inf)

    out_x = xp.full((N, 3), xp.nan, dtype=xp.float64, device=dev)
    out_y = xp.zeros((N, m), dtype=xp.float64, device=dev)
    out_active = xp.zeros((N, m), dtype=xp.int8, device=dev)
    out_status = xp.full((N,), MAX_ITER, dtype=xp.int8, device=dev)
    out_iter = xp.zeros((N,), dtype=xp.int64, device=dev)
    n_run = N
    if m == 0:  # no rows: the unconstrained minimiser
        out_status[:] = SOLVED
        out_x = xp.matrix_transpose(_apply(xp, M, x0, terms, transpose=True))
        n_run = 0

    # The working set: data lanes first (A (L, m, 3), lo_t, hi_t, inv_norm (L, m)), state
    # lanes last. A one-sided constraint is j in [0, 2m): j < m the lower bound of row j,
    # j >= m the upper bound of row j - m (normal and bound negated).
    ids = xp.arange(n_run, device=dev)
    data = (A, lo_t, hi_t, inv_norm) + (() if shared else (L_inv,))
    blank = xp.zeros((RECORD, 1, 1), dtype=xp.float64, device=dev)
    blank[INDEX] = -1.0
    record = xp.zeros((RECORD, 3, n_run), dtype=xp.float64, device=dev) + blank
    e_x = xp.asarray([[1.0], [0.0], [0.0]], dtype=xp.float64, device=dev)
    if start is not None and n_run:
        record = _start_record(xp, record, start, A, lo, hi, inv_norm, M, x0, terms, e_x)
    p = xp.full((n_run,), -1, dtype=xp.int64, device=dev)                     # the constraint being added
    u_p = xp.zeros((n_run,), dtype=xp.float64, device=dev)                    # its multiplier so far
    its = xp.zeros((n_run,), dtype=xp.int64, device=dev)
    live = xp.ones((n_run,), dtype=xp.bool, device=dev)                       # not finished
    state = (x0[:, :n_run], x0[:, :n_run], record, p, u_p, its, live)
    slots = xp.arange(3, device=dev)[:, None]
    while ids.shape[0]:
        (A_l, lo_l, hi_l, inv_l, *L_inv_l), (x, x0_l, record, p, u_p, its, live) = data, state
        M_l = _lanes_last(xp, L_inv_l[0]) if L_inv_l else M                  # (3, 3, L or 1)
        L = ids.shape[0]
        lanes = xp.arange(L, device=dev)
        act = xp.astype(record[INDEX], xp.int64)                              # (3 slots, L)
        filled = act >= 0
        k = xp.sum(xp.astype(filled, xp.int64), axis=0)
        normals = record[NORMAL]                                              # (3, 3 slots, L)
        basis, dual = _basis(xp, normals, k, e_x)

        # Between repairs x is the minimiser on the active rows as equalities, from the
        # closed form rather than as the sum of the steps (whose rounding builds up).
        fresh = p < 0
        coef = xp.where(filled, record[BOUND] - xp.sum(normals * x0_l[:, None, :], axis=0), 0.0)
        x_a = x0_l + xp.sum(coef[None] * dual, axis=1)
        u_a = xp.where(filled, xp.maximum(xp.sum(dual * (x_a - x0_l)[:, None, :], axis=0), 0.0), 0.0)
        x = xp.where(fresh[None], x_a, x)
        u = xp.where(fresh[None], u_a, record[MULT])

        # the row of largest excess (distance beyond tol), the active rows left out
        az = (A_l @ xp.matrix_transpose(_apply(xp, M_l, x, terms, transpose=True))[..., None])[..., 0]  # (L, m)
        excess = xp.maximum(lo_l - az, az - hi_l) * inv_l
        excess[xp.broadcast_to(lanes, (3, L))[filled], (act % m)[filled]] = -xp.inf
        pick = xp.argmax(excess, axis=1)
        violated = excess[lanes, pick] > ROUNDING * xp.sqrt(xp.sum(x * x, axis=0))
        az_pick = az[lanes, pick]
        upper = az_pick - hi_l[lanes, pick] > lo_l[lanes, pick] - az_pick
        solved = fresh & ~violated
        out_of_iterations = ~solved & (its >= max_iter)
        p = xp.where(fresh, pick + m * xp.astype(upper, xp.int64), p)
        u_p = xp.where(fresh, 0.0, u_p)

        # the constraint p: n_p x >= b_p
        row_p, upper_p = p % m, p >= m
        w_p = (1.0 - 2.0 * xp.astype(upper_p, xp.float64)) * inv_l[lanes, row_p]
        b_p = w_p * xp.where(upper_p, hi[ids, row_p], lo[ids, row_p])
        n_p = _apply(xp, M_l, xp.matrix_transpose(A_l[lanes, row_p]), terms) * w_p          # (3, L)
        s_p = xp.sum(n_p * x, axis=0) - b_p
        along = xp.sum(dual * n_p[:, None, :], axis=0)                        # (3 slots, L): d_j . n_p
        r = xp.where(filled, along, 0.0)
        z = xp.sum(xp.where(filled, 0.0, along)[None] * basis, axis=1)       # the padded part of n_p
        zz = xp.sum(z * z, axis=0)
        dependent = zz <= (DEPENDENT ** 2) * xp.sum(n_p * n_p, axis=0)

        blocks = filled & (r > 0)
        ratio = xp.where(blocks, u / xp.where(blocks, r, 1.0), xp.inf)
        t_dual = xp.minimum(xp.minimum(ratio[0], ratio[1]), ratio[2])
        # the first slot where it is reached (reductions over a short first axis are slow)
        drop = xp.astype(ratio[0] != t_dual, xp.int64) * (1 + xp.astype(ratio[1] != t_dual, xp.int64))
        t_full = xp.where(dependent, xp.inf, -s_p / xp.where(dependent, 1.0, zz))
        infeasible = dependent & (t_dual == xp.inf) & ~solved & ~out_of_iterations
        step = live & ~(solved | out_of_iterations | infeasible)
        full = step & (t_full <= t_dual)
        # a row whose bounds are further apart than tol the wrong way round (lo - hi > tol,
        # from the bounds as given: lo - tol rounds to lo beyond |lo| ~ 1e7) is infeasible
        # as soon as one side is active (the other is then violated)
        infeasible = infeasible | (full & _contradicts(xp, lo[ids, row_p], hi[ids, row_p], tol))
        done = live & (solved | out_of_iterations | infeasible)
        t = xp.where(step, xp.minimum(t_dual, t_full), 0.0)
        x = x + xp.where(dependent, 0.0, t)[None] * z
        record[MULT] = xp.maximum(u - t[None] * r, 0.0)
        u_p = u_p + t
        # p goes into the first empty slot; slot `drop` is dropped by shifting the slots after it down
        add = full[None] & (slots == k[None])
        shift = (step & ~full)[None] & (slots >= drop[None])
        new = xp.stack([n_p[0], n_p[1], n_p[2], b_p, w_p, u_p, xp.astype(p, xp.float64)], axis=0)[:, None, :]
        down = xp.concat([record[:, 1:], xp.broadcast_to(blank, (RECORD, 1, L))], axis=1)
        record = xp.where(add[None], new, xp.where(shift[None], down, record))
        p = xp.where(full, -1, p)
        its = its + xp.astype(step, xp.int64)

        if bool(xp.any(done)):
            d = xp.nonzero(done)[0]
            g = ids[d]
            status = xp.full(g.shape, MAX_ITER, dtype=xp.int8, device=dev)
            status[infeasible[d]] = INFEASIBLE
            status[solved[d]] = SOLVED
            out_status[g] = status
            out_iter[g] = its[d]
            d = d[solved[d]]
            g = ids[d]
            out_x[g] = xp.matrix_transpose(_apply(xp, M_l if shared else M_l[..., d], x[:, d], terms, transpose=True))
            sel = filled[:, d]
            rows = (act[:, d] % m)[sel]
            lanes_g = xp.broadcast_to(g, sel.shape)[sel]
            out_y[lanes_g, rows] = (record[MULT][:, d] * record[FACTOR][:, d])[sel]
            out_active[lanes_g, rows] = xp.astype(1 - 2 * xp.astype(act[:, d] >= m, xp.int64), xp.int8)[sel]
            live = live & ~done
        state = (x, x0_l, record, p, u_p, its, live)
        finished = L - int(xp.sum(xp.astype(live, xp.int64)))
        if finished and finished >= COMPACT * L:
            keep = xp.nonzero(live)[0]
            ids = ids[keep]
            data = tuple(v[keep] for v in data)
            state = tuple(v[..., keep] for v in state)

    solved = out_status == SOLVED
    Hz = out_x @ H if shared else (H @ out_x[..., None])[..., 0]
    objective = 0.5 * _sum3(out_x[:, i] * Hz[:, i] for i in range(3)) + _sum3(f[:, i] * out_x[:, i] for i in range(3))
    multipliers = xp.where(solved[:, None], out_y, xp.nan)
    return ActiveSetResult(out_x, out_status, out_iter, objective, multipliers, out_active)


def _start_record(xp, record, start, A, lo, hi, inv_norm, M, x0, terms, e_x):
    """The slots' records (RECORD, 3, N) with the checked start (N, 3) (packed, bounds
    present) in their leading slots, where it is usable: the cold start's ``record``
    elsewhere. Usable: its normals well conditioned (each one's part off the span of those
    before it above ``START_INDEPENDENCE``) and its multipliers on them as equalities
    >= 0 (the kernel's ``_usable_start``)."""
    N, m = A.shape[0], A.shape[1]
    lanes = xp.arange(N, device=device_of(A))
    filled = start >= 0                                                    # (N, 3)
    row, upper = start % m, start >= m
    for s in range(3):
        r, f_s = row[:, s], filled[:, s]
        w = (1.0 - 2.0 * xp.astype(upper[:, s], xp.float64)) * inv_norm[lanes, r]
        n = _apply(xp, M, xp.matrix_transpose(A[lanes, r]), terms) * w   # (3, N)
        b = w * xp.where(upper[:, s], hi[lanes, r], lo[lanes, r])
        new = xp.stack([n[0], n[1], n[2], b, w, xp.zeros_like(b), xp.astype(start[:, s], xp.float64)], axis=0)
        record[:, s] = xp.where(f_s[None], new, record[:, s])
    normals, k = record[NORMAL], xp.sum(xp.astype(filled, xp.int64), axis=1)
    slot_filled = xp.matrix_transpose(filled)                              # (3 slots, N)
    with np.errstate(divide="ignore", invalid="ignore"):  # dependent starts' det is 0 (their lanes are dropped)
        basis, dual = _basis(xp, normals, k, e_x)
        coef = xp.where(slot_filled, record[BOUND] - xp.sum(normals * x0[:, None, :], axis=0), 0.0)
        x_a = x0 + xp.sum(coef[None] * dual, axis=1)
        u_a = xp.sum(dual * (x_a - x0)[:, None, :], axis=0)
    n0, n1 = normals[:, 0], normals[:, 1]
    area = xp.sqrt(xp.sum(_cross(xp, n0, n1) ** 2, axis=0))
    det = xp.sum(basis[:, 0] * _cross(xp, basis[:, 1], basis[:, 2]), axis=0)
    least = START_INDEPENDENCE
    independent = ((k < 1) | (xp.sum(n0 * n0, axis=0) > least ** 2)) & ((k < 2) | (area > least)) \
        & ((k < 3) | (xp.abs(det) > least * area))
    usable = independent & xp.all(~slot_filled | (u_a >= 0.0), axis=0)
    blank = xp.zeros((RECORD, 3, 1), dtype=xp.float64, device=device_of(A))
    blank[INDEX] = -1.0
    return xp.where(usable[None, None], record, blank)


def _checked_start(xp, start, lo, hi, tol):
    """The start (see :func:`solve_batch3`) as an (N, 3) int64 array of xp's, its entries
    that cannot start (the kernel's ``_startable``: bound absent, or the row contradicts
    itself by more than tol) set to -1 and the rest packed into the leading slots in their
    order; None stays None. ``ValueError`` (naming ``start``) unless integers of shape
    (N, 3) in [-1, 2m), each row's constraints on distinct rows."""
    if start is None:
        return None
    N, m = lo.shape[0], lo.shape[1]
    values = np.asarray(start.cpu() if is_torch_array(start) else start)
    if values.shape != (N, 3) or not (values.dtype.kind in "iu" or (values.size == 0 and values.dtype == float)):
        raise ValueError(f"start must be an integer array of shape (N, 3) = ({N}, 3) (one-sided constraint "
                         f"indices, -1 for none), got {values.dtype} of shape {values.shape}")
    values = values.astype(np.int64)
    if values.size and (values.min() < -1 or values.max() >= 2 * m):
        raise ValueError(f"start's entries must lie in [-1, 2m) = [-1, {2 * m}) (j < m: the lower bound of "
                         f"row j; j >= m: the upper bound of row j - m), got {values.min()} to {values.max()}")
    filled = values >= 0
    if not m:  # no rows: every entry is -1 (checked above)
        return xp.asarray(values, device=device_of(lo))
    rows = np.where(filled, values % m, -1 - np.arange(3))                # distinct placeholders where empty
    if np.any(np.sort(rows, axis=1)[:, 1:] == np.sort(rows, axis=1)[:, :-1]):
        raise ValueError("start must name each row at most once per problem (one side of it)")
    lo_np, hi_np = (np.asarray(v.cpu() if is_torch_array(v) else v) for v in (lo, hi))
    lanes = np.arange(N)[:, None]
    row_lo, row_hi = lo_np[lanes, rows % m], hi_np[lanes, rows % m]
    startable = (np.abs(np.where(values >= m, row_hi, row_lo)) < NO_BOUND) & ~_contradicts(np, row_lo, row_hi, tol)
    values = np.where(filled & startable, values, -1)
    order = np.argsort(values < 0, axis=1, kind="stable")                 # the entries first, in their order
    values = np.take_along_axis(values, order, axis=1)
    return xp.asarray(values, device=device_of(lo))


def _contradicts(xp, lo, hi, tol):
    """Whether rows with bounds lo, hi (as given) contradict themselves: both bounds present
    and ``lo - hi > tol`` (the kernel's ``_contradicts``)."""
    present = (lo < NO_BOUND) & (hi > -NO_BOUND)
    return present & (xp.where(present, lo, 0.0) - xp.where(present, hi, 0.0) > tol)


def _sum3(parts):
    """The sum of three arrays."""
    a, b, c = parts
    return a + b + c


def _lanes_last(xp, M):
    """(L, 3, 3) -> (3, 3, L) (a view)."""
    return xp.permute_dims(M, (1, 2, 0))


def _apply(xp, M, v, terms, transpose=False):
    """``M v`` (or ``M' v``) per lane, M (3, 3, L or 1), v (3, ...) with the L lanes last,
    summing only the ``terms`` (row, column) of M that can be nonzero -> (3, ...)."""
    out = [None, None, None]
    for i, j in terms:
        i, j, entry = (j, i, M[i, j]) if transpose else (i, j, M[i, j])
        term = entry * v[j]
        out[i] = term if out[i] is None else out[i] + term
    return xp.stack(out, axis=0)


def _cross(xp, a, b):
    """Cross products of (3, ...) arrays of unit vectors (or of vectors orthogonal to each
    other), as ``(a - s b) x b`` (the same product), ``s`` the sign of ``a . b`` where
    ``|a . b| > 1/2`` and 0 elsewhere: for nearly (anti)parallel unit vectors ``a - s b``
    is exact, so the product keeps a relative error of a few eps, where the plain
    formula's is eps over the sine of their angle (and the dependence test on a nearly
    dependent active set would read that rounding as an independent normal)."""
    ab = xp.sum(a * b, axis=0)
    d = a - xp.where(ab > 0.5, 1.0, xp.where(ab < -0.5, -1.0, 0.0))[None] * b
    return d[[1, 2, 0]] * b[[2, 0, 1]] - d[[2, 0, 1]] * b[[1, 2, 0]]


def _basis(xp, normals, k, e_x):
    """The basis of R^3 whose first ``k`` (L,) slots are the active unit normals (3, 3
    slots, L) and whose other slots are orthogonal to their span, and its dual basis
    (``d_i . B_j = delta_ij``): both (3, 3 slots, L)."""
    n0, n1, n2 = normals[:, 0], normals[:, 1], normals[:, 2]
    b0 = xp.where((k == 0)[None], e_x, n0)
    # two unit vectors orthogonal to the unit b0 and to each other, without a branch
    # (Duff et al., "Building an orthonormal basis, revisited", 2017)
    sign = xp.copysign(xp.ones_like(b0[2]), b0[2])
    a = -1.0 / (sign + b0[2])
    c = b0[0] * b0[1] * a
    t1 = xp.stack([1.0 + sign * b0[0] * b0[0] * a, sign * c, -sign * b0[0]], axis=0)
    t2 = xp.stack([c, sign + b0[1] * b0[1] * a, -b0[1]], axis=0)
    low = (k <= 1)[None]
    b1 = xp.where(low, t1, n1)
    b2 = xp.where(low, t2, xp.where((k == 2)[None], _cross(xp, n0, n1), n2))
    cofactors = _cross(xp, xp.stack([b1, b2, b0], axis=1), xp.stack([b2, b0, b1], axis=1))  # B_{i+1} x B_{i+2}
    det = xp.sum(b0 * cofactors[:, 0], axis=0)
    return xp.stack([b0, b1, b2], axis=1), cofactors / det  # det != 0: the active normals are independent


def factor3(H) -> tuple[np.ndarray, np.ndarray, bool]:
    """A metric H (3, 3) or (N, 3, 3) checked and factored once, for a caller that solves
    many batches with it (:func:`solve_factored3`): ``(H, L^{-1} (1 or N, 3, 3), diagonal)``
    (numpy; ``ValueError`` unless symmetric positive definite)."""
    n = len(H) if np.ndim(H) == 3 else 1
    xp, H = _checked(H, np.zeros((n, 3)), np.zeros((n, 0, 3)), np.zeros((n, 0)), np.zeros((n, 0)))[:2]
    return (H, *_factor(xp, H))


def solve_factored3(factor: tuple[np.ndarray, np.ndarray, bool], f: np.ndarray, A: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray, tol: float = TOL, max_iter: int | None = None,
                    start: np.ndarray | None = None) -> ActiveSetResult:
    """:func:`solve_batch3` by the compiled kernel on numpy arrays, without its input checks:
    for a caller that builds the rows itself and vouches for them (the shield, every step).

    factor: :func:`factor3`'s. f (N, 3), A (N, m, 3) finite float64; lo, hi (N, m) float64
    without NaN. tol > 0; max_iter default ``4 (3 + m)``. start: None or (N, 3) int64,
    each row's constraints on distinct rows (entries whose bound is absent, or on a row
    that contradicts itself, are left out by the kernel).
    """
    H, L_inv, diagonal = factor
    return ActiveSetResult(*active_set3_numba.solve3(L_inv, diagonal, H, f, A, lo, hi, tol,
                                                     max_iterations(A.shape[1]) if max_iter is None else max_iter,
                                                     start))


def start_from_active(active) -> np.ndarray:
    """The warm start (N, 3) int64 (:func:`solve_batch3`'s ``start``) of an active set
    (N, m) int8 (``ActiveSetResult.active``: +1 lower bound, -1 upper bound active, at
    most three rows per problem), in row order; numpy in, numpy out (a torch tensor is
    read on the CPU)."""
    return active_set.start_from_active(active.cpu() if is_torch_array(active) else active, 3)


def _factor(xp, H):
    """``(L^{-1} (1 or N, 3, 3), diagonal)`` of a checked H (3, 3) or (N, 3, 3)."""
    L_inv = _inverse_cholesky(xp, H[None] if H.ndim == 2 else H)
    return L_inv, bool(xp.all(H[..., [0, 0, 1], [1, 2, 2]] == 0.0))


def _inverse_cholesky(xp, H):
    """``L^{-1}`` (B, 3, 3) for ``H = L L'`` (B, 3, 3), by the closed-form 3 x 3 Cholesky
    factorisation (no LAPACK call per tiny matrix); ``ValueError`` unless every H is
    positive definite."""
    h = lambda i, j: H[:, i, j]  # noqa: E731
    d0 = h(0, 0)
    ok = d0 > 0
    l00 = xp.sqrt(xp.where(ok, d0, 1.0))
    l10, l20 = h(1, 0) / l00, h(2, 0) / l00
    d1 = h(1, 1) - l10 * l10
    ok = ok & (d1 > 0)
    l11 = xp.sqrt(xp.where(ok, d1, 1.0))
    l21 = (h(2, 1) - l20 * l10) / l11
    d2 = h(2, 2) - l20 * l20 - l21 * l21
    ok = ok & (d2 > 0)
    if not bool(xp.all(ok)):
        raise ValueError("H must be positive definite (the QP strictly convex)")
    l22 = xp.sqrt(d2)
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    zero = xp.zeros_like(i00)
    return xp.stack([xp.stack([i00, zero, zero], axis=1), xp.stack([i10, i11, zero], axis=1),
                     xp.stack([i20, i21, i22], axis=1)], axis=1)


def _checked(H, f, A, lo, hi):
    """The namespace and the data as float64 arrays of consistent shapes (see
    :func:`solve_batch3`), or a ``ValueError`` that names the argument."""
    values = {"H": H, "f": f, "A": A, "lo": lo, "hi": hi}
    tensors = [v for v in values.values() if is_torch_array(v)]
    xp = array_namespace(*tensors) if tensors else xp_numpy
    dev = device_of(tensors[0]) if tensors else None
    arrays = {}
    for name, value in values.items():
        try:
            if is_torch_array(value):
                arrays[name] = xp.astype(value, xp.float64) if value.dtype != xp.float64 else value
            else:
                arrays[name] = xp.asarray(np.asarray(value, dtype=float), device=dev)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a numeric array, got {type(value).__name__} {value!r:.80}") from None
    H, f, A, lo, hi = arrays.values()
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"f must have shape (N, 3), got {tuple(f.shape)}")
    N = f.shape[0]
    if A.ndim != 3 or A.shape[0] != N or A.shape[2] != 3:
        raise ValueError(f"A must have shape (N, m, 3) = ({N}, m, 3), got {tuple(A.shape)}")
    m = A.shape[1]
    for name, v in (("lo", lo), ("hi", hi)):
        if tuple(v.shape) != (N, m):
            raise ValueError(f"{name} must have shape (N, m) = ({N}, {m}), got {tuple(v.shape)}")
        if N * m and bool(xp.isnan(xp.min(v))):  # min propagates NaN
            raise ValueError(f"{name} must not contain NaN (use +-inf or +-1e30 for no bound)")
    if tuple(H.shape) not in ((3, 3), (N, 3, 3)):
        raise ValueError(f"H must have shape (3, 3) or (N, 3, 3) = ({N}, 3, 3), got {tuple(H.shape)}")
    for name, v in (("H", H), ("f", f), ("A", A)):
        if math.prod(v.shape) and not (bool(xp.isfinite(xp.min(v))) and bool(xp.isfinite(xp.max(v)))):
            raise ValueError(f"{name} must be finite (no NaN or inf)")
    if math.prod(H.shape) and bool(xp.any(xp.abs(H - xp.matrix_transpose(H)) > 1e-12 * xp.max(xp.abs(H)))):
        raise ValueError("H must be symmetric (to 1e-12 relative)")
    return xp, H, f, A, lo, hi
