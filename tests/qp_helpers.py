"""QP test cases and checks shared by the active-set solver tests: quadprog as the
independent reference, random and contradictory batches, the thin sliver, and the KKT
conditions of a solution; the shield-like batches, the metrics and the check that the
closed-form solver's compiled kernel and array code agree."""
import numpy as np
import quadprog

from stlcbf_gym.shield.active_set import NO_BOUND, SOLVED
from stlcbf_gym.shield.active_set3 import solve_batch3

TOL = 1e-9  # KKT tolerance of the exact solvers
OBJECTIVE = 1e-9  # relative agreement of objectives, max(1, |objective|)


def reference(H, f, A, lo, hi):
    """quadprog on one problem: (x, objective at x), or None when it finds no solution.
    Rows with lo == hi go in as equalities, absent bounds are left out. (quadprog's own
    objective value can be off far out: seen 3e-4 relative at |x| ~ 1e3.)"""
    lo, hi = np.where(np.abs(lo) < NO_BOUND, lo, -np.inf), np.where(np.abs(hi) < NO_BOUND, hi, np.inf)
    eq = lo == hi
    lower, upper = ~eq & np.isfinite(lo), ~eq & np.isfinite(hi)
    C = np.vstack([A[eq], A[lower], -A[upper]]).reshape(-1, A.shape[1])
    b = np.concatenate([lo[eq], lo[lower], -hi[upper]])
    if not b.size:  # quadprog needs a constraint
        x = -np.linalg.solve(H, f)
        return x, 0.5 * x @ H @ x + f @ x
    try:
        x = quadprog.solve_qp(H, -f, C.T, b, int(eq.sum()))[0]
    except ValueError as error:
        assert "inconsistent" in str(error)
        return None
    return x, 0.5 * x @ H @ x + f @ x


def random_batch(rng, N, n, m, absent=0.3):
    """N feasible problems: random H (shared), rows around a random feasible point,
    about ``absent`` of the bounds missing (as +-1e30 or +-inf)."""
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.5 * np.eye(n)
    f = 3.0 * rng.normal(size=(N, n))
    A = rng.normal(size=(N, m, n))
    Ax = np.einsum("kmn,kn->km", A, rng.normal(size=(N, n)))
    lo = Ax - rng.uniform(0.0, 1.0, (N, m))
    hi = Ax + rng.uniform(0.0, 1.0, (N, m))
    lo[rng.random((N, m)) < absent] = -NO_BOUND
    hi[rng.random((N, m)) < absent] = np.inf
    return H, f, A, lo, hi


def assert_kkt(H, f, A, lo, hi, result, tol=TOL):
    """Primal and dual feasibility, stationarity and complementary slackness of every
    solved problem, with the multipliers the solver returns."""
    ok = result.status == SOLVED
    if not ok.any():
        return
    x, y = result.x[ok], result.multipliers[ok]
    A, lo, hi, f = A[ok], lo[ok], hi[ok], f[ok]
    H = H if H.ndim == 2 else H[ok]
    Ax = np.einsum("kmn,kn->km", A, x)
    assert np.all(Ax >= lo - tol) and np.all(Ax <= hi + tol)                       # primal
    grad = (H @ x[..., None])[..., 0] + f
    scale = 1.0 + np.abs(y).max(axis=1, keepdims=True) * np.abs(A).max(axis=(1, 2))[:, None]
    np.testing.assert_allclose(grad - np.einsum("kmn,km->kn", A, y), 0.0, atol=1e-9 * scale.max())  # stationarity
    at_lo = np.where(y > 0, Ax - lo, 0.0)                                           # complementary slackness
    at_hi = np.where(y < 0, hi - Ax, 0.0)
    assert np.all(np.abs(at_lo) <= tol) and np.all(np.abs(at_hi) <= tol)
    # dual feasibility: a multiplier only on a bound that exists, of its sign
    assert not np.any((y > 0) & (np.abs(lo) >= NO_BOUND)) and not np.any((y < 0) & (np.abs(hi) >= NO_BOUND))


def contradictory_batch(rng, N=40, n=3, m=20):
    """Feasible random problems with one row pair made contradictory: a x >= c + d and
    (2a) x <= 2c, d in (1e-6, 1)."""
    H, f, A, lo, hi = random_batch(rng, N, n, m, absent=0.0)
    A[:, 1] = 2.0 * A[:, 0]
    lo[:, 0] = hi[:, 0] + 10.0 ** rng.uniform(-6, 0, N)
    lo[:, 1], hi[:, 1] = -np.inf, 2.0 * hi[:, 0]
    return H, f, A, lo, hi


def sliver(theta, lo_stl, hi_edge, box=None):
    """The STL row ``x1 >= lo_stl`` against a speed edge ``cos(theta) x1 + sin(theta) x2
    <= hi_edge`` (nearly parallel for small theta), min |x - (0, z2, 0)|^2, optionally
    inside the box |x_i| <= box. Returns H, f, A, lo, hi for one problem."""
    A = [[1.0, 0.0, 0.0], [np.cos(theta), np.sin(theta), 0.0]]
    lo, hi = [lo_stl, -NO_BOUND], [NO_BOUND, hi_edge]
    if box is not None:
        A += np.eye(3).tolist()
        lo += [-box] * 3
        hi += [box] * 3
    z_ref = np.array([0.0, 1.0 if box else 1.0e3, 0.0])
    return 2.0 * np.eye(3), -2.0 * z_ref, np.array(A), np.array(lo), np.array(hi)


def solve_with_a_bad_argument(solve, change: dict) -> None:
    """Call a batched QP solver (``solve(H, f, A, lo, hi, tol=, max_iter=)``) on a small
    valid problem (N = 2, m = 5, n = 3) with the arguments in ``change`` replaced."""
    args = dict(H=np.eye(3), f=np.zeros((2, 3)), A=np.zeros((2, 5, 3)), lo=np.zeros((2, 5)), hi=np.ones((2, 5)))
    args.update(change)
    kwargs = {k: args.pop(k) for k in ("tol", "max_iter") if k in args}
    solve(args["H"], args["f"], args["A"], args["lo"], args["hi"], **kwargs)


def unit(rng, size=()):
    v = rng.normal(size=size + (3,))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def shield_like_batch(rng, N, m, H):
    """N problems of m rows in three unknowns, of every kind the shield meets, shuffled:
    rows of different scales around a feasible point with absent bounds in every spelling
    (+-1e30, +-inf); slivers between rows 1e-3 rad apart and 1e-3 wide; duplicate rows
    (one scaled by 2); equality rows; vertices where 5 rows meet and are all active at
    the optimum; all rows absent; zero rows; contradictory row pairs (infeasible).
    H: (3, 3) or (N, 3, 3). Returns f, A, lo, hi and the kind of each problem."""
    kinds = ["random", "sliver", "duplicates", "equality", "vertex", "absent", "zero row", "infeasible"]
    kind = np.array([kinds[i % len(kinds)] for i in range(N)])[rng.permutation(N)]
    A = unit(rng, (N, m)) * 10.0 ** rng.uniform(-1, 1, (N, m, 1))
    feasible = rng.uniform(-1, 1, (N, 3))
    Ax = np.einsum("kmn,kn->km", A, feasible)
    lo = Ax - rng.uniform(0.0, 1.0, (N, m))
    hi = Ax + rng.uniform(0.0, 1.0, (N, m))
    lo[rng.random((N, m)) < 0.3] = -NO_BOUND
    lo[rng.random((N, m)) < 0.1] = -np.inf
    hi[rng.random((N, m)) < 0.3] = np.inf
    hi[rng.random((N, m)) < 0.1] = 2 * NO_BOUND
    z_ref = 3.0 * rng.normal(size=(N, 3))
    for i in range(N):
        Hi = H if H.ndim == 2 else H[i]
        if kind[i] == "sliver":  # a x >= a v and a' x <= a' v + 1e-3, a' = a turned by 1e-3 rad
            a = unit(rng)
            turn = np.cross(a, unit(rng))
            turn /= np.linalg.norm(turn)
            c = a @ feasible[i]
            A[i, 0], lo[i, 0], hi[i, 0] = a, c, np.inf
            A[i, 1] = np.cos(1e-3) * a + np.sin(1e-3) * turn
            lo[i, 1], hi[i, 1] = -np.inf, A[i, 1] @ feasible[i] + 1e-3
            z_ref[i] = feasible[i] + 10.0 * (turn - a)
        elif kind[i] == "duplicates":
            A[i, 1], lo[i, 1], hi[i, 1] = A[i, 0], lo[i, 0], hi[i, 0]
            A[i, 2], lo[i, 2], hi[i, 2] = 2 * A[i, 0], 2 * lo[i, 0], 2 * hi[i, 0]
            z_ref[i] = feasible[i] - 10.0 * A[i, 0]
        elif kind[i] == "equality":
            lo[i, :2] = hi[i, :2] = Ax[i, :2]
        elif kind[i] == "vertex":  # 5 rows tight at v; z_ref = v - H^{-1} sum lambda_i a_i, lambda > 0
            v = feasible[i]
            lo[i, :5], hi[i, :5] = Ax[i, :5], np.inf
            z_ref[i] = v - np.linalg.solve(Hi, A[i, :5].T @ rng.uniform(0.5, 2.0, 5))
        elif kind[i] == "absent":
            lo[i] = np.where(rng.random(m) < 0.5, -np.inf, -NO_BOUND)
            hi[i] = np.where(rng.random(m) < 0.5, np.inf, NO_BOUND)
        elif kind[i] == "zero row":  # 0 >= -1 is no constraint, 0 <= 1e-3 neither
            A[i, :2] = 0.0
            lo[i, :2], hi[i, :2] = (-1.0, -np.inf), (np.inf, 1e-3)
        elif kind[i] == "infeasible":  # a x >= c + d and 2 a x <= 2 c
            A[i, 1] = 2.0 * A[i, 0]
            lo[i, 0], hi[i, 0] = Ax[i, 0] + 10.0 ** rng.uniform(-6, 0), np.inf
            lo[i, 1], hi[i, 1] = -np.inf, 2.0 * Ax[i, 0]
    f = -(H @ z_ref[..., None])[..., 0] if H.ndim == 3 else -z_ref @ H
    return f, A, lo, hi, kind


def metrics(name, rng):
    """The metric H of the QP: 2I (the shield's), a diagonal, a dense one, one per problem."""
    if name == "2I":
        return 2.0 * np.eye(3)
    if name == "diagonal":
        return np.diag(rng.uniform(0.1, 10.0, 3))
    M = rng.normal(size=(3, 3))
    if name == "dense":
        return M @ M.T + 0.3 * np.eye(3)
    M = rng.normal(size=(240, 3, 3))
    return M @ np.swapaxes(M, 1, 2) + 0.3 * np.eye(3)


def assert_paths_agree(H, f, A, lo, hi, kind=None, start=None):
    """The compiled kernel (the numpy default) against the array code on numpy
    (``compiled=False``), both from ``start``: status identical; where solved, the
    iteration counts, x to 1e-9, the objective to 1e-9 relative and, where multipliers are
    unique, multipliers and active sets. Returns the kernel's result."""
    kernel = solve_batch3(H, f, A, lo, hi, start=start)
    array = solve_batch3(H, f, A, lo, hi, start=start, compiled=False)
    np.testing.assert_array_equal(kernel.status, array.status)
    assert kernel.status.dtype == np.int8 and kernel.active.dtype == np.int8 and kernel.iterations.dtype == np.int64
    ok = array.status == SOLVED
    np.testing.assert_array_equal(kernel.iterations[ok], array.iterations[ok])
    np.testing.assert_allclose(kernel.x[ok], array.x[ok], rtol=0, atol=1e-9)
    assert np.all(np.isnan(kernel.x[~ok])) and np.all(np.isnan(kernel.multipliers[~ok]))
    scale = np.maximum(1.0, np.abs(array.objective[ok]))
    assert np.all(np.abs(kernel.objective[ok] - array.objective[ok]) <= OBJECTIVE * scale)
    unique = ok if kind is None else ok & (kind != "vertex") & (kind != "duplicates")
    scale = np.maximum(1.0, np.abs(array.multipliers[unique]).max(axis=1, keepdims=True, initial=0.0))
    assert np.all(np.abs(kernel.multipliers[unique] - array.multipliers[unique]) <= 1e-9 * scale)
    np.testing.assert_array_equal(kernel.active[unique], array.active[unique])
    return kernel
