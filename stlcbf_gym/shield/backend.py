"""QP backends behind one seam: OSQP, and the exact dual active-set method.

Both take ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with a fixed sparsity pattern set up
once; every step only updates the vectors ``q, l, u`` and the values ``Ax``.
:meth:`QPBackend.solve` (OSQP, warm-started, polished) and :meth:`ExactBackend.solve`
(:func:`~stlcbf_gym.shield.active_set.solve_batch` on one problem) are the seam through
which the filter calls a solver (tests replace them to inject faults). :data:`SOLVERS`
names the backends a filter can use.
"""
from __future__ import annotations

import ctypes
import functools
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from . import active_set

#: OSQP settings shared by every problem: tight tolerances and polishing, so that an
#: accepted solution sits on its (tightened) active constraints to ~1e-9.
OSQP_SETTINGS = dict(
    verbose=False, polishing=True, warm_starting=True, eps_abs=1e-6, eps_rel=1e-6,
    polish_refine_iter=5, check_termination=10,
)


@dataclass
class QPResult:
    """One solve: x (n,) or None, OSQP's status string, iterations, and the wall time of
    OSQP's ``solve()`` call (s)."""

    x: np.ndarray | None
    status: str
    iterations: int
    solve_time: float


OSQP_INFINITY = active_set.NO_BOUND  # OSQP treats bounds beyond this as absent (its 1e30)
_SOLVED = osqp.SolverStatus.OSQP_SOLVED  # "solved inaccurate" does not count (METHOD.md §5)
_STOPPED_BY_SIGINT = osqp.SolverStatus.OSQP_SIGINT
_POLISHED = 1  # info.status_polish: the active set was identified and solved exactly
_CAN_BLOCK = hasattr(signal, "pthread_sigmask")
_SIGINT_ONLY = {signal.SIGINT}


@contextmanager
def _sigint_deferred():
    """Hold Ctrl-C back from OSQP's C code and deliver it to Python afterwards.

    OSQP installs its own SIGINT handler (process-wide) while it solves and, when the
    signal lands, stops with status "interrupted", or finishes without noticing: either
    way the user's Ctrl-C is swallowed (and the filter would see a solver fault). SIGINT
    is blocked in this thread, so that a signal sent meanwhile stays pending and reaches
    Python's handler (``KeyboardInterrupt``) as the call returns. Blocking one thread is
    not enough: the kernel hands a process's signal to any thread that does not block it
    (BLAS's, tqdm's), where OSQP's handler, while installed, takes it; :meth:`QPBackend.solve`
    therefore asks OSQP afterwards (:func:`_osqp_caught_sigint`) and hands such a signal
    on (:func:`_hand_on_sigint`). Where the platform has no ``pthread_sigmask``
    (Windows) only the second half applies.
    """
    if not _CAN_BLOCK:
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGINT_ONLY)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@functools.lru_cache(maxsize=None)
def _interrupt_probe(module_name: str) -> Callable[[], int] | None:
    """OSQP's own "a SIGINT landed in my handler" flag for the build in extension module
    ``module_name`` (the C function ``osqp_is_interrupted`` it exports; reset when a
    solve starts), or None where the build does not export it."""
    module = sys.modules.get(module_name)
    try:
        probe = ctypes.CDLL(module.__file__).osqp_is_interrupted
    except (AttributeError, OSError, TypeError):
        return None
    probe.argtypes, probe.restype = [], ctypes.c_int
    return probe


def _hand_on_sigint() -> None:
    """Send a SIGINT that OSQP's handler took to the process again, now that Python's
    handler (or whatever disposition the process had) is back: the kernel hands it to a
    thread that does not block it (the main thread, normally: ``KeyboardInterrupt``),
    or keeps it pending until this thread's mask is restored. Not to this thread alone:
    a thread that leaves Ctrl-C to the main thread blocks SIGINT for good."""
    os.kill(os.getpid(), signal.SIGINT)


def _osqp_caught_sigint(info, probe: Callable[[], int] | None) -> bool:
    """Whether OSQP's handler took a SIGINT during the solve just finished: it stopped
    for it, or (``probe``) it noted one and finished anyway."""
    return info.status_val == _STOPPED_BY_SIGINT or (probe is not None and probe() != 0)


class QPBackend:
    """``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with a fixed sparsity pattern.

    Set up through ``osqp.OSQP`` once; every step then calls the compiled solver object
    behind it (``osqp.OSQP._solver``, osqp 1.x) directly, because the Python wrapper's
    per-call bookkeeping (derivative caches, an info namespace, a deprecation warning)
    costs more than the solve itself on this 3-variable problem.

    Args:
        P: cost matrix, (n, n), positive definite (its upper triangle is used).
        A: constraint matrix (m, n) whose stored entries (explicit zeros included) define
            the pattern that :meth:`solve` receives in ``Ax`` (CSC order).
        max_iter: OSQP's iteration limit.

    A copy (``copy.deepcopy``, ``pickle``) sets OSQP up afresh from the initial data, as
    :meth:`reset` does (OSQP's solver object cannot be copied): it solves the same
    problems, from a cold start.
    """

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray, max_iter: int = 4000):
        self.n, self.m = A.shape[1], A.shape[0]
        self._settings = dict(OSQP_SETTINGS, max_iter=max_iter)
        self._data = (sp.triu(P, format="csc"), A.copy(), np.clip(l, -OSQP_INFINITY, OSQP_INFINITY),
                      np.clip(u, -OSQP_INFINITY, OSQP_INFINITY))
        self.reset()

    def reset(self) -> None:
        """Set the solver up afresh from the initial data. OSQP keeps state between
        solves (warm start, adapted step size, scaling); a fresh set-up per episode makes
        an episode replay bit for bit whatever ran before it, for one set-up per episode."""
        P, A, l, u = self._data
        wrapper = osqp.OSQP()
        with _sigint_deferred():
            wrapper.setup(P, np.zeros(self.n), A, l, u, **self._settings)
        self._wrapper = wrapper
        self._solver = wrapper._solver
        self._caught_sigint = _interrupt_probe(type(self._solver).__module__)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in ("_wrapper", "_solver", "_caught_sigint"):  # OSQP's objects: set up again
            del state[name]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.reset()

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> QPResult:
        """Update the problem in place and solve it. Absent bounds are +-``OSQP_INFINITY``.
        A solution is returned only when OSQP solved *and* polished it (an unpolished
        point is ADMM's, accurate to ``eps`` only: status ``"solved, unpolished"``).

        Non-finite data never reaches OSQP (it would corrupt the factorisation for
        every later solve): such a call returns status ``"invalid data"`` instead. Nor
        does a row whose lower bound lies above its upper one: OSQP refuses that update
        and would solve the previous problem again; the call returns ``"primal
        infeasible"`` (the exact certifier, which allows ``l - u`` up to its tolerance,
        decides in the filter). An update OSQP refuses all the same returns ``"invalid
        data"``.
        A Ctrl-C during the solve raises ``KeyboardInterrupt`` when it returns
        (:func:`_sigint_deferred`), never an "interrupted" status; where SIGINT is
        ignored, a solve it cut short is solved again (from where it stopped).
        """
        # A sum of squares is finite iff every entry is (absent bounds are +-1e30).
        if not math.isfinite(q @ q + Ax @ Ax + l @ l + u @ u):
            return QPResult(None, "invalid data (NaN or inf in q, A or the bounds)", 0, 0.0)
        if np.any(l > u):
            return QPResult(None, "primal infeasible (a row's lower bound above its upper)", 0, 0.0)
        solver = self._solver
        if solver.update_data_vec(q=q, l=l, u=u) or solver.update_data_mat(P_x=None, P_i=None, A_x=Ax, A_i=None):
            return QPResult(None, "invalid data (OSQP refused the update)", 0, 0.0)
        while True:
            with _sigint_deferred():
                tic = time.perf_counter()  # OSQP's own time, without the signal-mask calls
                solver.solve()
                elapsed = time.perf_counter() - tic
                info = solver.info
                caught = _osqp_caught_sigint(info, self._caught_sigint)
                if caught:
                    _hand_on_sigint()  # raised as the mask is restored
            # Here only if Python's handler did not raise (a pool worker ignores SIGINT):
            # a solve OSQP cut short for the signal is done again, never reported.
            if not (caught and info.status_val == _STOPPED_BY_SIGINT):
                break
        if info.status_val != _SOLVED:
            return QPResult(None, info.status, int(info.iter), elapsed)
        if info.status_polish != _POLISHED:  # ADMM's point, accurate to eps only: not the minimiser
            return QPResult(None, f"{info.status}, unpolished", int(info.iter), elapsed)
        return QPResult(solver.solution.x, info.status, int(info.iter), elapsed)


class ExactBackend:
    """The same problem, solved exactly by the dual active-set method: a solution is the
    true minimiser (to ~1e-12) and "infeasible" is a certificate, not an iteration limit.
    Same constructor and :meth:`solve` as :class:`QPBackend`; ``P`` is used whole;
    ``start``: :func:`~stlcbf_gym.shield.active_set.solve_batch`'s."""

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray, max_iter: int | None = None,
                 start: np.ndarray | None = None):
        self.n, self.m = A.shape[1], A.shape[0]
        self._start = start  # the constraints active from the start (active_set.solve_batch's)
        A = sp.csc_matrix(A)
        self._cols = np.repeat(np.arange(self.n), np.diff(A.indptr))  # CSC order of the stored entries
        self._rows = A.indices.copy()
        self._H = P.toarray()
        self._A = np.zeros((1, self.m, self.n))
        self._max_iter = max_iter

    def reset(self) -> None:
        """Stateless: every solve starts afresh (from the unconstrained minimiser, or the
        minimiser with ``start`` active)."""

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, Ax: np.ndarray) -> QPResult:
        """Solve with this step's data (as :meth:`QPBackend.solve`). Status ``"solved"``,
        ``"primal infeasible"`` or ``"maximum iterations reached"``."""
        if not math.isfinite(q @ q + Ax @ Ax + l @ l + u @ u):
            return QPResult(None, "invalid data (NaN or inf in q, A or the bounds)", 0, 0.0)
        self._A[0, self._rows, self._cols] = Ax
        tic = time.perf_counter()
        result = active_set.solve_batch(self._H, q[None], self._A, l[None], u[None], max_iter=self._max_iter,
                                        start=self._start)
        elapsed = time.perf_counter() - tic
        status = int(result.status[0])
        x = result.x[0].copy() if status == active_set.SOLVED else None
        return QPResult(x, EXACT_STATUS[status], int(result.iterations[0]), elapsed)


EXACT_STATUS = {active_set.SOLVED: "solved", active_set.INFEASIBLE: "primal infeasible",
                active_set.MAX_ITER: "maximum iterations reached"}
#: The filter's solver choices: OSQP, with the exact solver as the certifier of every
#: solution OSQP does not deliver; or the exact solver alone.
SOLVERS = ("osqp", "exact")


class SlackQP:
    """The filter's QP in ``z = u / u_max`` (3,), optionally with slacks ``s >= 0``:

        min (z - z_ref)' Q (z - z_ref) + sum_j w_j (s_j^2 + s_j)
        s.t. l <= A z + S s <= u,  0 <= s

    ``A`` (m, 3) is dense and changes every step; ``S`` is fixed: slack ``j`` enters the
    rows ``rows_j`` with ``sign_j`` (+1 loosens a lower bound, -1 an upper bound). The
    linear term makes the penalty exact once ``w_j`` exceeds the constraint's multiplier.

    Args:
        Q: (3, 3) cost weight. m: rows of ``A``.
        slacks: ``[(rows_j, sign_j, w_j), ...]``; empty for the plain QP.
        solver: ``"osqp"`` (then :meth:`certify` re-solves exactly) or ``"exact"``.
    """

    def __init__(self, Q: np.ndarray, m: int, slacks: list[tuple[np.ndarray, float, float]] = (), solver: str = "osqp"):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        n_s = len(slacks)
        self.m, self.n_s = m, n_s
        rows = [np.arange(m, m + n_s)]
        cols = [np.arange(n_s)]
        vals = [np.ones(n_s)]
        for j, (r, sign, _) in enumerate(slacks):
            rows.append(np.asarray(r))
            cols.append(np.full(len(r), j))
            vals.append(np.full(len(r), sign))
        S = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m + n_s, n_s))
        S.sort_indices()
        self._S_rows = S[:m].toarray()  # (m, n_s): how the slacks enter the rows
        Z = sp.vstack([dense_pattern_csc(m, 3), sp.csc_matrix((n_s, 3))], format="csc")
        A = sp.hstack([Z, S], format="csc")
        weights = np.array([w for _, _, w in slacks], dtype=float)
        P = sp.block_diag([sp.csc_matrix(2.0 * Q), sp.diags(2.0 * weights)], format="csc")
        self._Ax = A.data.copy()
        self._q = np.concatenate([np.zeros(3), weights])
        self._l = np.concatenate([np.full(m, -OSQP_INFINITY), np.zeros(n_s)])
        self._u = np.full(m + n_s, OSQP_INFINITY)
        self._two_Q = 2.0 * Q
        # The relaxed problems are nearly linear programs on which ADMM converges slowly
        # (over 10,000 iterations); they are rare, so they may take longer.
        if solver == "osqp":
            self.backend = QPBackend(P, A, self._l, self._u, max_iter=20_000 if n_s else 4000)
        #: the one-sided constraints ``s >= 0`` (x's rows m..): at s = 0 each slack's cost
        #: rises (slope w_j > 0), so the minimiser with them as equalities is dual feasible
        #: and the exact solver starts there
        self.slack_bounds = np.arange(m, m + n_s, dtype=np.int64)
        self.certifier = ExactBackend(P, A, self._l, self._u, start=self.slack_bounds if n_s else None)
        if solver == "exact":
            self.backend = self.certifier

    def reset(self) -> None:
        self.backend.reset()
        self.certifier.reset()

    def row_violation(self, x: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Per-row violation (m,) (>= 0) of ``l <= A z + S s <= u`` by ``x = [z, s]``, and
        of ``s >= 0`` folded into the rows the slacks enter."""
        z, slack = x[:3], x[3:]
        rows = A @ z + self._S_rows @ slack
        violation = np.maximum(l - rows, rows - u)
        if self.n_s:
            violation = np.maximum(violation, self._S_rows.__abs__() @ np.maximum(-slack, 0.0))
        return np.maximum(violation, 0.0)

    def solve(self, z_ref: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPResult:
        """Solve for this step: z_ref (3,), A (m, 3), bounds (m,). ``x`` = [z, s]."""
        self._load(z_ref, A, l, u)
        return self.backend.solve(self._q, self._l, self._u, self._Ax)

    def certify(self, z_ref: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPResult:
        """The same problem as :meth:`solve`, solved by the exact solver."""
        self._load(z_ref, A, l, u)
        return self.certifier.solve(self._q, self._l, self._u, self._Ax)

    def _load(self, z_ref: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray) -> None:
        m = self.m
        self._q[:3] = -self._two_Q @ z_ref
        self._Ax[: 3 * m] = A.ravel(order="F")
        self._l[:m] = l
        self._u[:m] = u


def dense_pattern_csc(rows: int, cols: int) -> sp.csc_matrix:
    """A (rows, cols) CSC matrix that stores every entry (value 1), so that a dense
    block ``M`` maps to its data as ``M.ravel(order="F")``."""
    indptr = np.arange(0, rows * cols + 1, rows, dtype=np.int64)
    indices = np.tile(np.arange(rows, dtype=np.int64), cols)
    return sp.csc_matrix((np.ones(rows * cols), indices, indptr), shape=(rows, cols))
