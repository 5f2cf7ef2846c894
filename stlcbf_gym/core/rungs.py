"""The safety filter's ladder of QPs, formed, solved and checked by compiled passes over
N robots, with each robot's warm starts: what
:class:`~stlcbf_gym.core.shield.BatchShield` climbs for its batch, and what
:class:`~stlcbf_gym.shield.SafetyFilter` with ``solver="exact"`` climbs for its one robot
(N = 1), so that the two solve every rung with the same numbers, bit for bit (the
closed loop amplifies any rounding difference at a tie, left or right round an obstacle,
to metres).

A rung's QP is in ``z = u / u_max`` (:class:`~stlcbf_gym.shield.backend.SlackQP`): the
rows before the wheels' are ``A u_max``, the wheels' the fixed ``|z_i| <= 1``, every
bound tightened by ``tightening`` and scaled to z. The plain rungs (0, 1, and rung 2's
escape) are solved by the closed-form kernel for 3 unknowns
(:mod:`~stlcbf_gym.shield.active_set3_numba`), the slack rungs (2, 3) by the general one
(:mod:`~stlcbf_gym.shield.active_set_numba`), each from the robot's active set of its
last solve of that QP (none after a reset, a failed solve or ``u_ref`` taken; the slack
rungs then from the slacks' bounds ``s >= 0``, then cold). The answer is the QP's unique
minimiser whatever the start, to the solver's tolerance; only the iterations differ.
A candidate is accepted only if every row from the rung's first checked one on holds,
untightened, within ``feasibility_tol`` (and a slack rung's own rows with its slacks).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..shield import active_set, active_set3
from ..shield.active_set import MAX_ITER, SOLVED
from ..shield.active_set3_numba import kernel, start_of
from ..shield.active_set_numba import kernel as general_kernel
from ..shield.backend import SlackQP
from ..shield.constraints import NO_BOUND
from .rows import BatchRows, robot_satisfies, robot_violation

#: ``report["solver_status"]`` codes beyond :mod:`~stlcbf_gym.shield.active_set`'s:
#: ``u_ref`` accepted without a solve, and the brake after a failed emergency rung.
REFERENCE_FEASIBLE, BRAKE = -1, -2
STATUS_NAMES = {REFERENCE_FEASIBLE: "reference_feasible", BRAKE: "brake",
                **dict(enumerate(active_set.STATUS_NAMES))}
#: Robots a compiled rung forms and solves at a time: their rows (about 1 kB a robot,
#: 5 kB with the emergency rung's slacks) stay in cache between the forming, the solve
#: and the check.
BLOCK = 64


class CompiledRungs:
    """The ladder's QPs of the N robots of ``rows``, with their warm starts.

    Args:
        template: the filter whose QPs (``qp``, ``qp_stl_relaxed``, ``qp_emergency``),
            rows' scales in z (``_row_scale``, (m,)) and fixed wheel rows in z (``_Az``
            from the wheels' row on) define the rungs; its ``robot`` gives u_max.
        rows: the robots' rows (:class:`~stlcbf_gym.core.rows.BatchRows` of N robots).

    The filter's parameters (``tightening``, ``feasibility_tol``) are passed at each call.
    """

    def __init__(self, template, rows: BatchRows):
        self.rows, self.u_max = rows, template.robot.u_max
        self.plain_qp, self.relaxed, self.emergency = template.qp, template.qp_stl_relaxed, template.qp_emergency
        self.row_scale = template._row_scale
        self.Az_wheels = template._Az[rows.wheel.start:]  # the fixed wheel rows in z = u / u_max
        H, L_inv, diagonal = active_set3.factor3(self.plain_qp.certifier._H)  # the plain rungs' metric, factored once
        self._plain_factor = (np.ascontiguousarray(L_inv), diagonal, np.ascontiguousarray(H.reshape(-1, 3, 3)))
        # the slack rungs' metrics, checked and factored once (their QPs are built every step)
        self._slack_factors = {qp: active_set.factor(qp.certifier._H) for qp in (self.relaxed, self.emergency)}
        n = rows.A.shape[0]
        #: the plain rungs' warm start: each robot's active set of its last plain solve (N, 3)
        self.start = np.full((n, 3), -1, dtype=np.int64)
        #: the slack rungs' warm starts: each robot's active set of its last solve of that QP
        #: (N, 3 + n_s), one-sided constraints of its 2 (m + n_s): int16 where they fit (a robot's bytes count)
        self.slack_start = {qp: np.full((n, 3 + qp.n_s), -1,
                                        dtype=np.result_type(np.int16, np.min_scalar_type(2 * (qp.m + qp.n_s))))
                            for qp in self._slack_factors}

    def reset(self, index) -> None:
        """Forget the warm starts of robots ``index`` (k,) or a slice (a new episode)."""
        self.start[index] = -1
        for start in self.slack_start.values():
            start[index] = -1

    def rows_args(self, tightening: float) -> tuple:
        """The compiled rungs' rows: ``(A, lower, upper, scaled, u_max, A_fixed, tight,
        row_scale, stl)``: the rows in physical units (N, m, 3), (N, m), (N, m), the first
        fixed row (the wheels', ``A_fixed`` (m - scaled, 3) in z), u_max rad/s, the
        tightening, the rows' scales in z (m,) and the STL row's index."""
        rows = self.rows
        return (rows.A, rows.lower, rows.upper, rows.wheel.start, self.u_max, self.Az_wheels, tightening,
                self.row_scale, rows.stl)

    def plain_args(self) -> tuple:
        """The plain QP's for :func:`_plain_rung`: ``(two_Q, L_inv, diagonal, H, tol,
        max_iter, start)``: its metric factored once, the closed-form kernel's tolerance and
        iterations, and the robots' warm starts (N, 3)."""
        return (self.plain_qp._two_Q, *self._plain_factor, active_set3.TOL, active_set3.max_iterations(self.rows.m),
                self.start)

    def slack_args(self, qp: SlackQP) -> tuple:
        """A slack QP's for :func:`_slack_rung`: ``(two_Q, q_slack, S_rows, L_inv, H, tol,
        max_iter, start, slack_bounds)``: the slacks' costs (n_s,) and entries (m, n_s), the
        metric factored once (1, n_x, n_x), the general kernel's tolerance and iterations,
        the robots' warm starts (N, n_x) and the fallback start, the slacks' bounds."""
        H, L_inv = self._slack_factors[qp]
        return (qp._two_Q, qp._q[3:], qp._S_rows, L_inv[None], H[None], active_set.TOL,
                4 * (3 + qp.n_s + self.rows.m + qp.n_s), self.slack_start[qp], qp.slack_bounds)

    def plain(self, sub: np.ndarray, u_ref: np.ndarray, params, u, status, iterations, checked_from: int = 0,
              stl_off: bool = False) -> np.ndarray:
        """The plain QP for robots ``sub`` (k,) int64 (rows from ``checked_from`` on
        checked; ``stl_off``: the STL row unbounded), u_ref (N, 3) rad/s contiguous float;
        accepted inputs written into ``u`` (N, 3), ``status``, ``iterations`` (N,).
        ``params``: the filter's (tightening, feasibility_tol). Returns the robots of
        ``sub`` that failed."""
        failed = np.empty(len(sub), dtype=bool)
        _plain_rung(self.rows_args(params.tightening), sub, u_ref, checked_from, stl_off, self.plain_args(),
                    params.feasibility_tol, u, status, iterations, failed)
        return sub[failed]

    def slack(self, qp: SlackQP, sub: np.ndarray, u_ref: np.ndarray, params, u, status, iterations,
              checked_from: int, stl_off: bool) -> np.ndarray:
        """The slack QP ``qp`` (``relaxed`` or ``emergency``) for robots ``sub``, as
        :meth:`plain`. Returns the robots of ``sub`` that failed."""
        failed = np.zeros(len(sub), dtype=bool)
        _slack_rung(self.rows_args(params.tightening), sub, u_ref, checked_from, stl_off, self.slack_args(qp),
                    params.feasibility_tol, u, status, iterations, failed)
        return sub[failed]

    def fallback(self, left: np.ndarray, b: np.ndarray, escaping: np.ndarray, u_ref: np.ndarray, params, u, status,
                 iterations, ladder) -> None:
        """Rungs 2 and 3 and the brake for the robots ``left`` (k,) that the plain rungs
        failed, in one compiled pass (:func:`_slack_ladder`); b (N,) m, escaping (N,) bool."""
        rows = self.rows
        _slack_ladder(left, b, escaping, self.rows_args(params.tightening), u_ref, self.slack_args(self.relaxed),
                      self.plain_args(), self.slack_args(self.emergency), rows.speed.start, rows.wheel.start,
                      params.feasibility_tol, u, status, iterations, ladder)


@numba.njit(cache=True, nogil=True)
def _still_left(n: int, left: np.ndarray, tried: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """The robots (sorted indices) of ``left`` less those of ``tried`` (a subset) that did
    not fail (``failed``, a subset of ``tried``): a mask over the N robots, not set operations."""
    keep = np.zeros(n, dtype=np.bool_)
    for r in left:
        keep[r] = True
    for r in tried:
        keep[r] = False
    for r in failed:
        keep[r] = True
    return np.flatnonzero(keep)


@numba.njit(cache=True, nogil=True)
def _gather_qp_rows(A, lower, upper, sub, scaled, u_max, A_fixed, tight, row_scale, check, u_ref, two_Q, checked_from,
                    Az, lo, hi, f, inside):
    """Robot ``sub[i]``'s tightened rows in z into ``Az[k], lo[k], hi[k]``, k counting the
    robots formed: rows before ``scaled`` are ``A u_max``, the rest ``A_fixed``; bounds
    ``(lower + tight) row_scale`` and ``(upper - tight) row_scale``; and its objective's
    linear term ``f[k] = -(two_Q z_ref)``, ``z_ref = u_ref[sub[i]] / u_max`` (one pass, no
    fancy-indexed copies). With ``check``, a robot whose ``u_ref[sub[i]]`` satisfies rows
    ``[checked_from, m)`` narrowed by ``tight`` is marked ``inside[i]`` and not formed.
    Returns k."""
    k = 0
    for i in range(sub.shape[0]):
        r = sub[i]
        if check and robot_satisfies(A, lower, upper, r, u_ref[r, 0], u_ref[r, 1], u_ref[r, 2], checked_from,
                                     A.shape[1], tight):
            inside[i] = True
            continue
        for j in range(scaled):
            for c in range(3):
                Az[k, j, c] = A[r, j, c] * u_max
        for j in range(scaled, A.shape[1]):
            for c in range(3):
                Az[k, j, c] = A_fixed[j - scaled, c]
        for j in range(A.shape[1]):
            lo[k, j] = (lower[r, j] + tight) * row_scale[j]
            hi[k, j] = (upper[r, j] - tight) * row_scale[j]
        z0, z1, z2 = u_ref[r, 0] / u_max, u_ref[r, 1] / u_max, u_ref[r, 2] / u_max
        for c in range(3):
            f[k, c] = -(z0 * two_Q[c, 0] + z1 * two_Q[c, 1] + z2 * two_Q[c, 2])
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _plain_rung(rows, sub, u_ref, checked_from, stl_off, qp, feasibility_tol, u, status, iterations, failed):
    """A plain rung for robots ``sub`` (k,) on the CPU: :data:`BLOCK` robots at a time,
    their tightened rows formed (``rows``: :meth:`CompiledRungs.rows_args`;
    :func:`_gather_qp_rows`, robots whose reference u_ref (N, 3) satisfies them from
    ``checked_from`` on taking it with status ``REFERENCE_FEASIBLE``; with ``stl_off``
    row ``stl`` unbounded), solved by the closed-form kernel (``qp``:
    :meth:`CompiledRungs.plain_args`: two_Q, H (1, 3, 3), L_inv its inverse Cholesky
    factor, ``diagonal``, tol, max_iter) from ``start[r]`` and checked (:func:`_accept`),
    so that a block's rows are read back from cache rather than from memory. Writes u,
    status, iterations (N, ...), ``failed`` (k,) bool and ``start`` (N, 3) int64: robot
    r's active set where it was solved (its next warm start), none (-1) where not or
    where it took ``u_ref``."""
    A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
    two_Q, L_inv, diagonal, H, tol, max_iter, start = qp
    m = A.shape[1]
    size = min(BLOCK, sub.shape[0])  # scratch for one block: no more than the robots
    Az, lo, hi, f = np.empty((size, m, 3)), np.empty((size, m)), np.empty((size, m)), np.empty((size, 3))
    x, obj, y = np.empty((size, 3)), np.empty(size), np.empty((size, m))
    block_status, block_iterations = np.empty(size, dtype=np.int8), np.empty(size, dtype=np.int64)
    active, inside, fail = np.empty((size, m), dtype=np.int8), np.empty(size, dtype=np.bool_), np.empty(size, dtype=np.bool_)
    formed_robots, own = np.empty(size, dtype=np.int64), np.zeros(size)
    block_start = np.empty((size, 3), dtype=np.int64)
    for first in range(0, sub.shape[0], BLOCK):
        block = sub[first:first + BLOCK]
        inside[:] = False
        k = _gather_qp_rows(A, lower, upper, block, scaled, u_max, A_fixed, tight, row_scale, True, u_ref, two_Q,
                            checked_from, Az, lo, hi, f, inside)
        j = 0
        for i in range(block.shape[0]):
            r = block[i]
            if inside[i]:
                u[r, 0], u[r, 1], u[r, 2] = u_ref[r, 0], u_ref[r, 1], u_ref[r, 2]
                status[r], iterations[r] = REFERENCE_FEASIBLE, 0  # an earlier rung's count is not this one's
                start[r, 0], start[r, 1], start[r, 2] = -1, -1, -1
            else:
                formed_robots[j] = r
                block_start[j] = start[r]
                j += 1
        if k == 0:
            failed[first:first + block.shape[0]] = False
            continue
        if stl_off:
            lo[:k, stl] = -NO_BOUND
        x[:k] = np.nan
        block_status[:k] = MAX_ITER
        block_iterations[:k] = 0
        y[:k] = 0.0
        active[:k] = 0
        kernel(L_inv, diagonal, H, f[:k], Az[:k], lo[:k], hi[:k], tol, max_iter, block_start[:k], x[:k],
               block_status[:k], block_iterations[:k], obj[:k], y[:k], active[:k])
        _accept(x[:k], block_status[:k] == SOLVED, block_status[:k], block_iterations[:k], formed_robots[:k], u_max,
                A, lower, upper, checked_from, own[:k], feasibility_tol, u, status, iterations, fail[:k])
        start_of(active[:k], block_start[:k])
        for j in range(k):
            for c in range(3):
                start[formed_robots[j], c] = block_start[j, c] if block_status[j] == SOLVED else -1
        j = 0
        for i in range(block.shape[0]):
            if inside[i]:
                failed[first + i] = False
            else:
                failed[first + i] = fail[j]
                j += 1


@numba.njit(cache=True, nogil=True)
def _slack_rung(rows, sub, u_ref, checked_from, stl_off, qp, feasibility_tol, u, status, iterations, failed):
    """A slack rung for robots ``sub`` (k,): :data:`BLOCK` robots at a time, their
    tightened rows in z formed (``rows``: :meth:`CompiledRungs.rows_args`;
    :func:`_gather_qp_rows`; with ``stl_off`` row ``stl`` unbounded), extended by the
    slacks (``qp``: :meth:`CompiledRungs.slack_args`; :func:`_with_slacks`: S_rows (m,
    n_s), their linear costs ``q_slack`` (n_s,)), solved by the general active-set kernel
    (H, L_inv (1, n_x, n_x): the metric and its inverse Cholesky factor; tol, max_iter;
    from ``start[r]`` (N, n_x) ints, robot r's active set of its last solve of this QP,
    -1 for none, else from the slacks' bounds ``slack_bounds`` (n_s,) active,
    ``SlackQP.slack_bounds``) and checked from ``checked_from`` on against the rows and
    the rung's own slack rows (:func:`_slack_row_violation`, :func:`_accept`). Writes u,
    status, iterations (N, ...), ``failed`` (k,) bool and ``start``: robot r's active set
    where it was solved, none (-1) where not."""
    A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
    two_Q, q_slack, S_rows, L_inv, H, tol, max_iter, start, slack_bounds = qp
    m, n_s = A.shape[1], S_rows.shape[1]
    n_x, m_x = 3 + n_s, m + n_s
    size = min(BLOCK, sub.shape[0])  # scratch for one block: no more than the robots
    Az, lo, hi, f = np.empty((size, m, 3)), np.empty((size, m)), np.empty((size, m)), np.empty((size, 3))
    A_x, lo_x, hi_x, f_x = np.empty((size, m_x, n_x)), np.empty((size, m_x)), np.empty((size, m_x)), np.empty((size, n_x))
    x, obj, y = np.empty((size, n_x)), np.empty(size), np.empty((size, m_x))
    block_status, block_iterations = np.empty(size, dtype=np.int8), np.empty(size, dtype=np.int64)
    active, inside = np.empty((size, m_x), dtype=np.int8), np.zeros(size, dtype=np.bool_)
    x_checked, own = np.empty((size, n_x)), np.empty(size)
    block_start = np.empty((size, n_x), dtype=np.int64)
    for first in range(0, sub.shape[0], BLOCK):
        block = sub[first:first + BLOCK]
        k = _gather_qp_rows(A, lower, upper, block, scaled, u_max, A_fixed, tight, row_scale, False, u_ref, two_Q,
                            checked_from, Az, lo, hi, f, inside)
        if stl_off:
            lo[:k, stl] = -NO_BOUND
        _with_slacks(Az[:k], lo[:k], hi[:k], S_rows, A_x[:k], lo_x[:k], hi_x[:k])
        for i in range(k):
            f_x[i, :3] = f[i]
            f_x[i, 3:] = q_slack
            block_start[i] = start[block[i]]
        x[:k] = np.nan
        block_status[:k] = MAX_ITER
        block_iterations[:k] = 0
        y[:k] = np.nan
        active[:k] = 0
        general_kernel(L_inv, H, f_x[:k], A_x[:k], lo_x[:k], hi_x[:k], tol, max_iter, block_start[:k], slack_bounds,
                       x[:k], block_status[:k], block_iterations[:k], obj[:k], y[:k], active[:k])
        for i in range(k):  # the candidate the slack rows are checked at: 0 unless solved and finite
            usable = block_status[i] == SOLVED
            for c in range(n_x):
                usable = usable and math.isfinite(x[i, c])
            for c in range(n_x):
                x_checked[i, c] = x[i, c] if usable else 0.0
        _slack_row_violation(Az[:k], lo[:k], hi[:k], S_rows, x_checked[:k], tight, row_scale, own[:k])
        _accept(x[:k], block_status[:k] == SOLVED, block_status[:k], block_iterations[:k], block, u_max, A, lower,
                upper, checked_from, own[:k], feasibility_tol, u, status, iterations, failed[first:first + k])
        start_of(active[:k], block_start[:k])  # all -1 where not solved: its active is 0
        for i in range(k):
            start[block[i]] = block_start[i]


@numba.njit(cache=True, nogil=True)
def _slack_ladder(left, b, escaping, rows, u_ref, relaxed, plain, emergency, hard, wheels, feasibility_tol, u, status,
                  iterations, ladder):
    """Rungs 2 and 3 and the brake for the robots ``left`` (k,) that the plain rungs
    failed, in one pass (their few robots a step would otherwise spend most of their time
    between the rungs): rung 2 for those with an STL row (b (N,) finite): the STL-relaxed
    QP (``relaxed``: :meth:`CompiledRungs.slack_args`), or for those ``escaping`` (N,) a
    stall the plain QP with the STL row off (``plain``), the rows from ``hard`` on kept;
    rung 3 for the rest, the emergency QP (``emergency``; rows from ``wheels`` on, the STL
    row off); the brake (u = 0, status ``BRAKE``) where that fails too. ``rows`` as
    :func:`_plain_rung`'s; writes u, status, iterations and ``ladder`` (N,)."""
    n = u.shape[0]
    relax = left[np.isfinite(b[left])]
    if relax.size:
        ladder[relax] = 2
        out = escaping[relax]  # the escape: the STL row off, the hard rows kept
        relaxed_robots, escaping_robots = relax[~out], relax[out]
        failed_relaxed = np.zeros(relaxed_robots.shape[0], dtype=np.bool_)
        failed_escaping = np.zeros(escaping_robots.shape[0], dtype=np.bool_)
        if relaxed_robots.size:
            _slack_rung(rows, relaxed_robots, u_ref, hard, False, relaxed, feasibility_tol, u, status, iterations,
                        failed_relaxed)
        if escaping_robots.size:
            _plain_rung(rows, escaping_robots, u_ref, hard, True, plain, feasibility_tol, u, status, iterations,
                        failed_escaping)
        left = _still_left(n, left, relax, np.concatenate((relaxed_robots[failed_relaxed],
                                                           escaping_robots[failed_escaping])))
    if left.size:
        ladder[left] = 3
        failed = np.zeros(left.shape[0], dtype=np.bool_)
        _slack_rung(rows, left, u_ref, wheels, True, emergency, feasibility_tol, u, status, iterations, failed)
        for i in range(left.shape[0]):
            if failed[i]:
                u[left[i], 0], u[left[i], 1], u[left[i], 2] = 0.0, 0.0, 0.0
                status[left[i]] = BRAKE


@numba.njit(cache=True, nogil=True)
def _accept(x, solved, result_status, result_iterations, sub, u_max, A, lower, upper, checked_from, own, tol,
            u, status, iterations, failed):
    """A rung's acceptance check for robots ``sub`` (k,): robot ``sub[i]``'s candidate
    ``u = z u_max`` (z = x[i, :3]; 0 unless solved with x[i] (k, n_x) finite) is accepted
    if its largest violation of its rows from ``checked_from`` on (``robot_violation``),
    or ``own[i]`` (the slack rows', m/s; 0 for a plain rung) if larger, is at most
    ``tol``: then written into ``u[sub[i]]``. ``status``, ``iterations`` take the
    solver's; ``failed[i]`` marks the others."""
    m = A.shape[1]
    for i in range(sub.shape[0]):
        r = sub[i]
        ok = solved[i]
        for c in range(x.shape[1]):
            ok = ok and math.isfinite(x[i, c])
        u0 = x[i, 0] * u_max if ok else 0.0
        u1 = x[i, 1] * u_max if ok else 0.0
        u2 = x[i, 2] * u_max if ok else 0.0
        worst = robot_violation(A, lower, upper, r, u0, u1, u2, checked_from, m, 0.0)
        if own[i] > worst or own[i] != own[i]:
            worst = own[i]
        ok = ok and worst <= tol
        if ok:
            u[r, 0], u[r, 1], u[r, 2] = u0, u1, u2
        status[r], iterations[r] = result_status[i], result_iterations[i]
        failed[i] = not ok


@numba.njit(cache=True, nogil=True)
def _with_slacks(Az, lo, hi, S_rows, A, lo_full, hi_full):
    """A slack rung's QP rows in x = [z, s] from the rows in z of k robots, Az (k, m, 3),
    lo, hi (k, m), and the slacks' entries S_rows (m, n_s): ``A = [Az S_rows; 0 I]``
    (k, m + n_s, 3 + n_s), ``lo_full = [lo; 0]``, ``hi_full = [hi; NO_BOUND]`` (s >= 0)."""
    k, m, n_s = Az.shape[0], Az.shape[1], S_rows.shape[1]
    for i in range(k):
        for j in range(m):
            for c in range(3):
                A[i, j, c] = Az[i, j, c]
            for c in range(n_s):
                A[i, j, 3 + c] = S_rows[j, c]
            lo_full[i, j], hi_full[i, j] = lo[i, j], hi[i, j]
        for j in range(n_s):
            for c in range(3 + n_s):
                A[i, m + j, c] = 1.0 if c == 3 + j else 0.0
            lo_full[i, m + j], hi_full[i, m + j] = 0.0, NO_BOUND


@numba.njit(cache=True, nogil=True)
def _slack_row_violation(Az, lo, hi, S_rows, x, tight, row_scale, out):
    """``out[i]``: the largest violation (>= 0, in the rows' physical units) by x[i] = [z, s]
    of robot i's own slack rows ``lo <= Az z + S_rows s <= hi`` widened back by the
    tightening (``tight row_scale`` on each side), and of ``s >= 0`` through the rows the
    slacks enter, each row divided by its ``row_scale``. Az (k, m, 3), lo, hi (k, m),
    S_rows (m, n_s), x (k, 3 + n_s)."""
    k, m, n_s = Az.shape[0], Az.shape[1], S_rows.shape[1]
    for i in range(k):
        worst = 0.0
        for j in range(m):
            row = Az[i, j, 0] * x[i, 0] + Az[i, j, 1] * x[i, 1] + Az[i, j, 2] * x[i, 2]
            negative = 0.0
            for c in range(n_s):
                row += S_rows[j, c] * x[i, 3 + c]
                negative += abs(S_rows[j, c]) * max(-x[i, 3 + c], 0.0)
            widen = tight * row_scale[j]
            own = max(lo[i, j] - widen - row, row - hi[i, j] - widen, negative, 0.0) / row_scale[j]
            if own > worst or own != own:
                worst = own
        out[i] = worst


@numba.njit(cache=True, nogil=True)
def _intervention_and_slack(u, u_ref, A, lower, stl, norm, slack):
    """Per robot: ``norm = |u - u_ref|`` (rad/s) and the STL row's slack ``slack =
    max(0, lower[stl] - A[stl] u)`` (m/s; NaN where it is) of u, u_ref (N, 3) rad/s."""
    for r in range(u.shape[0]):
        d0, d1, d2 = u[r, 0] - u_ref[r, 0], u[r, 1] - u_ref[r, 1], u[r, 2] - u_ref[r, 2]
        norm[r] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        short = lower[r, stl] - (A[r, stl, 0] * u[r, 0] + A[r, stl, 1] * u[r, 1] + A[r, stl, 2] * u[r, 2])
        slack[r] = short if (short > 0.0 or short != short) else 0.0
