"""OSQP backend: one problem set up once, then updated in place every step.

The sparsity of ``P`` and ``A`` never changes, so every step only updates the vectors
``q, l, u`` and the values ``Ax`` (warm-started, polished). :meth:`QPBackend.solve` is the
single seam through which the filter calls the solver (tests replace it to inject faults).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

#: OSQP settings shared by every problem: tight tolerances and polishing, so that an
#: accepted solution sits on its (tightened) active constraints to ~1e-9.
OSQP_SETTINGS = dict(
    verbose=False, polishing=True, warm_starting=True, eps_abs=1e-7, eps_rel=1e-7,
    max_iter=4000, polish_refine_iter=5, check_termination=10,
)


@dataclass
class QPResult:
    """One solve: x (n,) or None, OSQP's status string, iterations, and its solve time (s)."""

    x: np.ndarray | None
    status: str
    iterations: int
    solve_time: float


class QPBackend:
    """``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with a fixed sparsity pattern.

    Args:
        P: cost matrix, (n, n), positive definite (its upper triangle is used).
        A: constraint matrix (m, n) whose stored entries (explicit zeros included) define
            the pattern that :meth:`solve` receives in ``Ax`` (CSC order).
    """

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray):
        self.n, self.m = A.shape[1], A.shape[0]
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(P, format="csc"), np.zeros(self.n), A, l, u, **OSQP_SETTINGS)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> QPResult:
        """Update the problem in place and solve it."""
        self._solver.update(q=q, l=l, u=u, Ax=Ax)
        res = self._solver.solve()
        x = res.x if res.info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE) else None
        return QPResult(x, res.info.status, int(res.info.iter), float(res.info.solve_time))


def dense_pattern_csc(rows: int, cols: int) -> sp.csc_matrix:
    """A (rows, cols) CSC matrix that stores every entry (value 1), so that a dense
    block ``M`` maps to its data as ``M.ravel(order="F")``."""
    indptr = np.arange(0, rows * cols + 1, rows, dtype=np.int64)
    indices = np.tile(np.arange(rows, dtype=np.int64), cols)
    return sp.csc_matrix((np.ones(rows * cols), indices, indptr), shape=(rows, cols))
