"""QP test cases and checks shared by the active-set solver tests: quadprog as the
independent reference, random and contradictory batches, the thin sliver, and the KKT
conditions of a solution."""
import numpy as np
import quadprog

from stlcbf_gym.shield.active_set import NO_BOUND, SOLVED

TOL = 1e-9  # KKT tolerance of the exact solvers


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
