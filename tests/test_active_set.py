"""The batched dual active-set QP solver against quadprog (an independent Goldfarb-Idnani
in Fortran), hand-built geometry and the KKT conditions."""
import numpy as np
import pytest
from qp_helpers import (TOL, assert_kkt, contradictory_batch, random_batch, reference, sliver,
                        solve_with_a_bad_argument)

from stlcbf_gym.shield.active_set import (
    INFEASIBLE, MAX_ITER, NO_BOUND, SOLVED, STATUS_NAMES, factor, solve, solve_batch, solve_factored, start_from_active,
)


def assert_matches_reference(H, f, A, lo, hi, result):
    for i in range(f.shape[0]):
        Hi = H if H.ndim == 2 else H[i]
        ref = reference(Hi, f[i], A[i], lo[i], hi[i])
        assert ref is not None, f"quadprog finds problem {i} infeasible"
        x_ref, obj_ref = ref
        assert result.status[i] == SOLVED
        assert abs(result.objective[i] - obj_ref) <= 1e-6 * max(1.0, abs(obj_ref))
        np.testing.assert_allclose(result.x[i], x_ref, atol=1e-7)


@pytest.mark.parametrize("n, m", [(3, 46), (3, 8), (4, 30), (10, 60), (10, 5)])
def test_random_feasible_batches_match_quadprog(n, m):
    rng = np.random.default_rng(n * 100 + m)
    H, f, A, lo, hi = random_batch(rng, 120, n, m)
    result = solve_batch(H, f, A, lo, hi, tol=TOL)
    assert np.all(result.status == SOLVED)
    assert np.any(result.iterations >= 3)  # the batch exercises real active-set changes
    assert_matches_reference(H, f, A, lo, hi, result)
    assert_kkt(H, f, A, lo, hi, result)


def test_per_problem_H_equals_shared_H():
    rng = np.random.default_rng(3)
    H, f, A, lo, hi = random_batch(rng, 40, 4, 20)
    shared = solve_batch(H, f, A, lo, hi)
    stacked = solve_batch(np.broadcast_to(H, (40, 4, 4)).copy(), f, A, lo, hi)
    np.testing.assert_allclose(stacked.x, shared.x, atol=1e-12)
    Hs = np.stack([H * (1 + i) for i in range(40)])  # different H per problem
    result = solve_batch(Hs, f, A, lo, hi)
    assert_matches_reference(Hs, f, A, lo, hi, result)
    assert_kkt(Hs, f, A, lo, hi, result)


def test_emergency_shaped_problems_with_slacks_match_quadprog():
    """n = 3 + k: z and k slacks s >= 0 that loosen the rows they enter, heavy and
    different weights on the slacks (the emergency QP's shape)."""
    rng = np.random.default_rng(7)
    N, k, m_z = 30, 30, 40
    w = rng.uniform(10.0, 1e3, k)
    H = np.diag(np.concatenate([2.0 * np.ones(3), 2.0 * w]))
    f = np.concatenate([-2.0 * rng.normal(size=(N, 3)), np.broadcast_to(w, (N, k))], axis=1)
    Az = rng.normal(size=(N, m_z, 3))
    S = np.zeros((m_z, k))
    S[np.arange(k), np.arange(k)] = 1.0
    A = np.concatenate([np.concatenate([Az, np.broadcast_to(S, (N, m_z, k))], axis=2),
                        np.concatenate([np.zeros((N, k, 3)), np.broadcast_to(np.eye(k), (N, k, k))], axis=2)], axis=1)
    lo = np.concatenate([rng.uniform(0.5, 3.0, (N, k)), rng.uniform(-3.0, -0.5, (N, m_z - k)), np.zeros((N, k))],
                        axis=1)  # the rows with slacks ask for much (slacks needed); the rest hold at z = 0
    hi = np.full((N, m_z + k), NO_BOUND)
    hi[:, :3] = lo[:, :3] + 1.0
    result = solve_batch(H, f, A, lo, hi)
    assert_matches_reference(H, f, A, lo, hi, result)
    assert_kkt(H, f, A, lo, hi, result)


def test_contradictory_rows_are_infeasible_for_both_solvers():
    H, f, A, lo, hi = contradictory_batch(np.random.default_rng(11))
    result = solve_batch(H, f, A, lo, hi)
    assert np.all(result.status == INFEASIBLE)
    assert np.all(np.isnan(result.x)) and np.all(np.isnan(result.objective))
    for i in range(f.shape[0]):
        assert reference(H, f[i], A[i], lo[i], hi[i]) is None
    assert STATUS_NAMES[INFEASIBLE] == "infeasible"


def test_single_row_contradictions():
    """A row with lo > hi, and a zero row asking 0 >= 1e-3, are infeasible; a zero row
    asking 0 >= -1 is no constraint."""
    H, f = 2.0 * np.eye(3), np.zeros(3)
    a = np.array([[1.0, 2.0, 3.0]])
    assert solve(H, f, a, [1.0 + 1e-6], [1.0]).status == INFEASIBLE
    assert solve(H, f, np.zeros((1, 3)), [1e-3], [np.inf]).status == INFEASIBLE
    result = solve(H, -2.0 * np.ones(3), np.zeros((1, 3)), [-1.0], [np.inf])
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, np.ones(3), atol=1e-15)


@pytest.mark.parametrize("theta", [1e-1, 1e-2, 1e-3, 1e-4])
def test_thin_feasible_sliver_is_solved_at_its_vertex(theta):
    """1.492777 <= x1 and the edge at 1.494785: a sliver 2e-3 wide. The reference
    (0, 1e3, 0) lies beyond both rows, so the minimiser is their vertex (x3 = 0, x2 <= 21),
    by hand: x1 = 1.492777, x2 = (1.494785 - x1 cos) / sin, with both multipliers > 0."""
    H, f, A, lo, hi = sliver(theta, 1.492777, 1.494785)
    result = solve(H, f, A, lo, hi)
    x1 = 1.492777
    x2 = (1.494785 - x1 * np.cos(theta)) / np.sin(theta)
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, [x1, x2, 0.0], rtol=1e-12, atol=1e-12)
    # 2 (x - z_ref) = y1 a1 + y2 a2 with y1 > 0 (lower bound) and y2 < 0 (upper bound)
    y2 = 2.0 * (x2 - 1.0e3) / np.sin(theta)
    y1 = 2.0 * x1 - y2 * np.cos(theta)
    np.testing.assert_allclose(result.multipliers, [y1, y2], rtol=1e-8)
    assert list(result.active) == [1, -1]


def test_thin_sliver_inside_the_wheel_box():
    """The same sliver scaled into the wheel box |z_i| <= 1 (0.9 against 0.902, edge
    tilted by 0.01 rad), reference (0, 1, 0): the vertex x2 = (0.902 - 0.9 cos) / sin.
    (Seen: OSQP, set up as the filter's ``SlackQP``, stops at its 4000-iteration limit here.)"""
    theta = 0.01
    result = solve(*sliver(theta, 0.9, 0.902, box=1.0))
    x2 = (0.902 - 0.9 * np.cos(theta)) / np.sin(theta)
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, [0.9, x2, 0.0], rtol=1e-12, atol=1e-14)


def test_thin_infeasible_sliver():
    """The issue's numbers the other way round: the STL row asks x1 >= 1.494785 but the
    edge allows 1.492777 (tilted 1e-3 rad). They meet only at x2 ~ -2.0, outside the box
    |x_i| <= 1: infeasible, for both solvers."""
    H, f, A, lo, hi = sliver(1e-3, 1.494785, 1.492777, box=1.0)
    lo[2:], hi[2:] = -1.0, 1.0
    assert (1.492777 - 1.494785 * np.cos(1e-3)) / np.sin(1e-3) < -2.0  # where the rows meet
    result = solve(H, f, A, lo, hi)
    assert result.status == INFEASIBLE and np.all(np.isnan(result.x))
    assert reference(H, f, A, lo, hi) is None


def test_duplicate_rows_change_nothing():
    """x1 >= 1 written three times (once scaled by 2), and x1 + x2 >= 3 twice, min |x|^2:
    the answer of the two distinct rows, by hand: x = (1.5, 1.5, 0)."""
    A = np.array([[1.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [1.0, 1.0, 0], [1.0, 1.0, 0]])
    lo = np.array([1.0, 1.0, 2.0, 3.0, 3.0])
    hi = np.full(5, np.inf)
    result = solve(2.0 * np.eye(3), np.zeros(3), A, lo, hi)
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, [1.5, 1.5, 0.0], atol=1e-14)
    # total multiplier on x1 + x2 >= 3 is 3 (2x = y a), none on x1 >= 1 (inactive: 1.5 > 1)
    np.testing.assert_allclose(result.multipliers[3] + result.multipliers[4], 3.0, atol=1e-12)
    np.testing.assert_allclose(result.multipliers[:3], 0.0, atol=1e-14)


def test_equality_rows():
    """x1 + x2 + x3 = 1 (lo == hi) and x1 - x2 = 0.5, min |x|^2 (H = 2I). By hand:
    x = A'(AA')^{-1} b with A A' = diag(3, 2): x = (1/3 + 1/4, 1/3 - 1/4, 1/3),
    multipliers 2 (AA')^{-1} b = (2/3, 1/2)."""
    A = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]])
    b = np.array([1.0, 0.5])
    result = solve(2.0 * np.eye(3), np.zeros(3), A, b, b)
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, [1 / 3 + 1 / 4, 1 / 3 - 1 / 4, 1 / 3], atol=1e-14)
    np.testing.assert_allclose(result.multipliers, [2 / 3, 1 / 2], atol=1e-14)
    # the same equality with the sign of its multiplier forced negative: from above
    result = solve(2.0 * np.eye(3), np.full(3, -10.0), A[:1], b[:1], b[:1])
    np.testing.assert_allclose(result.x, [1 / 3] * 3, atol=1e-14)
    assert result.multipliers[0] < 0 and result.active[0] == -1


def test_more_than_n_rows_active_at_a_vertex():
    """Six planes through (1, 1, 1), all active there, reference 0: the vertex."""
    A = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0], [1.0, 1.0, 1.0], [0, 1.0, 1.0]])
    lo = np.array([1.0, 1.0, 1.0, 2.0, 3.0, 2.0])
    result = solve(2.0 * np.eye(3), np.zeros(3), A, lo, np.full(6, NO_BOUND))
    assert result.status == SOLVED
    np.testing.assert_allclose(result.x, [1.0, 1.0, 1.0], atol=1e-14)
    assert np.sum(result.active != 0) <= 3
    assert_kkt(2.0 * np.eye(3), np.zeros((1, 3)), A[None], lo[None], np.full((1, 6), NO_BOUND),
               solve_batch(2.0 * np.eye(3), np.zeros((1, 3)), A[None], lo[None], np.full((1, 6), NO_BOUND)))


@pytest.mark.parametrize("tilt, far", [(1e-4, 1e4), (1e-6, 1e6)])
def test_far_vertex_of_nearly_parallel_equalities(tilt, far):
    """Four equality rows in 4 unknowns, two of them ``tilt`` from parallel (2 a and
    a + tilt d), set to meet at a random point x_f: the answer is x_f whatever the cost,
    here more than ``far`` from the unconstrained minimiser. (Summing the steps instead
    of solving on the active set left 5e-8 residuals at 1e-4, read as violations and then
    "infeasible"; so did residuals at the rounding level of |a| |x| ~ 1e7 at 1e-6.)"""
    rng = np.random.default_rng(19)
    N, n = 50, 4
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    a = rng.normal(size=(N, n))
    A = np.stack([2.0 * a, a + tilt * rng.normal(size=(N, n)), rng.normal(size=(N, n)), rng.normal(size=(N, n))],
                 axis=1)
    x_f = np.linalg.solve(A, rng.normal(size=(N, n, 1)))[..., 0]
    b = np.einsum("kmn,kn->km", A, x_f)
    f = rng.normal(size=(N, n))
    result = solve_batch(H, f, A, b, b)
    assert np.all(result.status == SOLVED)
    size = np.abs(x_f).max()
    assert size > far
    np.testing.assert_allclose(result.x, x_f, rtol=0, atol=1e-8 * size)
    assert_kkt(H, f, A, b, b, result, tol=TOL + 1e-14 * size * np.abs(A).max())  # + the rounding of a x out there


def test_absent_rows_and_no_rows_give_the_unconstrained_minimiser():
    rng = np.random.default_rng(5)
    M = rng.normal(size=(4, 4))
    H = M @ M.T + np.eye(4)
    f = rng.normal(size=(6, 4))
    expected = -np.linalg.solve(H, f.T).T
    A = rng.normal(size=(6, 5, 4))
    lo = np.where(rng.random((6, 5)) < 0.5, -np.inf, -NO_BOUND)
    hi = np.where(rng.random((6, 5)) < 0.5, np.inf, 2 * NO_BOUND)
    for a, l, h in ((A, lo, hi), (A[:, :0], lo[:, :0], hi[:, :0])):
        result = solve_batch(H, f, a, l, h)
        assert np.all(result.status == SOLVED) and np.all(result.iterations == 0)
        np.testing.assert_allclose(result.x, expected, rtol=1e-12, atol=1e-12)
        assert np.all(result.active == 0) and np.all(result.multipliers == 0)


def test_a_mixed_batch_gives_each_problem_its_own_answer():
    """Solved, infeasible and iteration-limited problems in one batch: each gets what it
    gets alone."""
    rng = np.random.default_rng(13)
    feasible = random_batch(rng, 30, 3, 46)
    infeasible = contradictory_batch(rng, 30, 3, 46)
    H = feasible[0]
    parts = [np.concatenate([a, b]) for a, b in zip(feasible[1:], infeasible[1:])]
    order = rng.permutation(60)
    f, A, lo, hi = (v[order] for v in parts)
    batch = solve_batch(H, f, A, lo, hi)
    assert np.sum(batch.status == SOLVED) == 30 and np.sum(batch.status == INFEASIBLE) == 30
    for i in range(60):
        alone = solve(H, f[i], A[i], lo[i], hi[i])
        assert alone.status == batch.status[i] and alone.iterations == batch.iterations[i]
        np.testing.assert_allclose(alone.x, batch.x[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(alone.multipliers, batch.multipliers[i], rtol=0, atol=1e-12)


def test_iteration_limit_is_reported():
    rng = np.random.default_rng(17)
    H, f, A, lo, hi = random_batch(rng, 20, 3, 46)
    full = solve_batch(H, f, A, lo, hi)
    limited = solve_batch(H, f, A, lo, hi, max_iter=2)
    needs_more = full.iterations > 2
    assert needs_more.any()
    assert np.all(limited.status[needs_more] == MAX_ITER) and np.all(np.isnan(limited.x[needs_more]))
    np.testing.assert_array_equal(limited.x[~needs_more], full.x[~needs_more])


@pytest.mark.parametrize("change, message", [
    (dict(H=-np.eye(3)), "H must be positive definite"),
    (dict(H=np.eye(4)), r"H must have shape \(n, n\) = \(3, 3\)"),
    (dict(H=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "H must be symmetric"),
    (dict(f=np.zeros(3)), r"f must have shape \(N, n\)"),
    (dict(A=np.zeros((2, 5, 2))), r"A must have shape \(N, m, n\) = \(2, m, 3\)"),
    (dict(lo=np.full((2, 4), np.nan)), "lo must have shape"),
    (dict(hi=np.full((2, 5), np.nan)), "hi must not contain NaN"),
    (dict(A=np.full((2, 5, 3), np.inf)), "A must be finite"),
    (dict(f="fast"), "f must be a numeric array"),
    (dict(tol=0.0), "tol must be a finite number > 0"),
    (dict(max_iter=0), "max_iter must be an integer >= 1"),
])
def test_bad_input_is_named(change, message):
    with pytest.raises(ValueError, match=message):
        solve_with_a_bad_argument(solve_batch, change)


@pytest.mark.parametrize("start, message", [
    (np.array([0, 0]), "start must be distinct"), (np.array([10]), r"integers in \[0, 10\)"),
    (np.array([[0]]), "start must be distinct"), (np.array([0.0]), "start must be distinct"),
    (np.array([9]), "whose bound is absent"), (np.arange(4), r"at most n = 3 constraints"),
])
def test_a_bad_start_is_named(start, message):
    hi = np.ones((2, 5))
    hi[:, 4] = NO_BOUND  # constraint 5 + 4 = 9 (row 4's upper side) is absent
    with pytest.raises(ValueError, match=message):
        solve_batch(np.eye(3), np.zeros((2, 3)), np.zeros((2, 5, 3)), np.zeros((2, 5)), hi, start=start)
    with pytest.raises(ValueError, match=message):
        solve_batch(np.eye(3), np.zeros((2, 3)), np.zeros((2, 5, 3)), np.zeros((2, 5)), hi, start=start, compiled=True)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_start_that_breaks_the_promise_starts_cold(compiled):
    """min 1/2 |x|^2 + f'x s.t. x_0 >= 0 and 0 <= x_1 <= 1, whose minimiser is by hand
    x = (max(-f_0, 0), min(max(-f_1, 0), 1)). Started from x_0 >= 0 active (constraint 0):
    where f_0 = -1 its multiplier there is -1 (not dual feasible), where f_0 = +1 it is +1
    (kept: no iteration, where the cold start needs one). Started from both sides of row 1
    (constraints 1 and 3: the normals e_1 and -e_1, dependent)."""
    H = np.eye(2)
    f = np.array([[-1.0, -0.5], [1.0, -0.5], [-1.0, -3.0], [1.0, 2.0]])
    A = np.broadcast_to(np.eye(2), (4, 2, 2))
    lo, hi = np.zeros((4, 2)), np.array([[NO_BOUND, 1.0]] * 4)
    want = np.column_stack([np.maximum(-f[:, 0], 0.0), np.clip(-f[:, 1], 0.0, 1.0)])
    for start in ([0], [1, 3]):
        result = solve_batch(H, f, A, lo, hi, start=np.array(start), compiled=compiled)
        assert np.all(result.status == SOLVED)
        np.testing.assert_allclose(result.x, want, rtol=0, atol=1e-12)
    kept = solve_batch(H, f, A, lo, hi, start=np.array([0]), compiled=compiled)
    cold = solve_batch(H, f, A, lo, hi, compiled=compiled)
    assert kept.iterations[1] == 0 and cold.iterations[1] == 1  # f_0 = +1, f_1 inside: the start was kept


@pytest.mark.parametrize("compiled", [False, True])
def test_each_problem_starts_from_its_own_start_then_the_fallback_then_cold(compiled):
    """The hand problem above with per-problem starts (N, 2), -1 for none, and the
    fallback x_1 >= 0 (constraint 1, multiplier f_1 there). Cold, from x = -f: 0, 1, 1
    and 2 iterations (rows violated at -f). Problem 0's own start breaks (multiplier -1)
    and so does the fallback (-0.5): cold (kept, either would end at x_0 or x_1 = 0);
    problem 1's own start holds: no iteration; problem 2 has none and the fallback breaks
    (-3): cold; problem 3's own start is dependent, the fallback holds (2): one iteration."""
    H = np.eye(2)
    f = np.array([[-1.0, -0.5], [1.0, -0.5], [-1.0, -3.0], [1.0, 2.0]])
    A = np.broadcast_to(np.eye(2), (4, 2, 2))
    lo, hi = np.zeros((4, 2)), np.array([[NO_BOUND, 1.0]] * 4)
    want = np.column_stack([np.maximum(-f[:, 0], 0.0), np.clip(-f[:, 1], 0.0, 1.0)])
    start = np.array([[0, -1], [-1, 0], [-1, -1], [1, 3]])
    result = solve_batch(H, f, A, lo, hi, start=start, fallback=np.array([1]), compiled=compiled)
    cold = solve_batch(H, f, A, lo, hi, compiled=compiled)
    assert np.all(result.status == SOLVED)
    np.testing.assert_allclose(result.x, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cold.iterations, [0, 1, 1, 2])
    np.testing.assert_array_equal(result.iterations, [0, 0, 1, 1])


@pytest.mark.parametrize("start, fallback, message", [
    (np.array([[0, 0], [1, -1]]), None, "start must be distinct"),
    (np.array([[0], [10]]), None, r"integers in \[0, 10\)"),
    (np.array([[0], [-2]]), None, "start must be distinct"),
    (np.array([[0], [1], [2]]), None, r"\(N, k\) = \(2, k\)"),
    (np.full((2, 4), -1), None, r"at most n = 3 constraints"),
    (None, np.array([[0], [1]]), r"fallback must be distinct one-sided constraints \(k,\)"),
    (None, np.array([-1]), "fallback must be distinct"),
    (None, np.array([9]), "fallback names a constraint whose bound is absent"),
])
def test_a_bad_per_problem_start_or_fallback_is_named(start, fallback, message):
    hi = np.ones((2, 5))
    hi[:, 4] = NO_BOUND
    for compiled in (False, True):
        with pytest.raises(ValueError, match=message):
            solve_batch(np.eye(3), np.zeros((2, 3)), np.zeros((2, 5, 3)), np.zeros((2, 5)), hi, start=start,
                        fallback=fallback, compiled=compiled)


@pytest.mark.parametrize("compiled", [False, True])
def test_an_empty_per_problem_start_is_no_start(compiled):
    """A start (N, 0) names nothing: the same answer and iterations as no start."""
    rng = np.random.default_rng(4)
    A, lo = rng.normal(size=(2, 5, 3)), rng.uniform(0.5, 1.0, (2, 5))
    args = (np.eye(3), rng.normal(size=(2, 3)), A, lo, np.full((2, 5), NO_BOUND))
    cold = solve_batch(*args, compiled=compiled)
    empty = solve_batch(*args, compiled=compiled, start=np.zeros((2, 0), dtype=int))
    np.testing.assert_array_equal(empty.x, cold.x)
    np.testing.assert_array_equal(empty.iterations, cold.iterations)


def test_start_from_active_lists_each_problems_sides_in_row_order():
    """By hand: m = 3 rows; +1 is row j's lower side (j), -1 its upper side (3 + j)."""
    active = np.array([[1, 0, -1], [0, 0, 0], [-1, 1, 0]], dtype=np.int8)
    np.testing.assert_array_equal(start_from_active(active, 3), [[0, 5, -1], [-1, -1, -1], [3, 1, -1]])


@pytest.mark.parametrize("active", [
    np.array([1, 0, -1], dtype=np.int8),             # not (N, m)
    np.zeros((1, 2, 2), dtype=np.int8),
    np.array([[0.7, -0.2]]),                         # not integers
    np.array([[2, 0, 0]]),                           # not in {-1, 0, +1}
    np.ones((1, 4), dtype=np.int8),                  # more than n = 3 active
])
def test_a_bad_active_set_is_named(active):
    with pytest.raises(ValueError, match="active must be an"):
        start_from_active(active, 3)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_warm_start_from_a_neighbouring_solve_gives_the_same_minimiser(compiled):
    """The emergency shape, each problem started from the active set of the same problem
    with a perturbed reference (a robot's previous step), the slacks' bounds as fallback:
    the cold start's minimiser and active set, quadprog's answer and the KKT conditions,
    in fewer iterations than from the fallback; from its own final set, no iteration."""
    rng = np.random.default_rng(12)
    H, f, A, lo, hi = emergency_batch(rng)
    n, k = A.shape[2], 30
    bounds = np.arange(A.shape[1] - k, A.shape[1])
    cold = solve_batch(H, f, A, lo, hi, compiled=compiled)
    own = solve_batch(H, f, A, lo, hi, compiled=compiled, start=start_from_active(cold.active, n), fallback=bounds)
    assert np.all(own.iterations == 0)
    np.testing.assert_allclose(own.x, cold.x, rtol=0, atol=1e-9)
    previous = solve_batch(H, f + 0.05 * rng.normal(size=f.shape), A, lo, hi, compiled=compiled, start=bounds)
    warm = solve_batch(H, f, A, lo, hi, compiled=compiled, start=start_from_active(previous.active, n),
                       fallback=bounds)
    from_bounds = solve_batch(H, f, A, lo, hi, compiled=compiled, start=bounds)
    assert np.all(warm.status == SOLVED)
    np.testing.assert_allclose(warm.x, cold.x, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(warm.active, cold.active)
    assert warm.iterations.sum() < from_bounds.iterations.sum() / 2
    assert_matches_reference(H, f, A, lo, hi, warm)
    assert_kkt(H, f, A, lo, hi, warm)


def test_an_empty_start_is_the_cold_start():
    rng = np.random.default_rng(2)
    H, f, A, lo, hi = random_batch(rng, 10, 3, 12)
    cold = solve_batch(H, f, A, lo, hi)
    for start in ([], np.zeros(0, dtype=np.int64)):
        warm = solve_batch(H, f, A, lo, hi, start=start)
        np.testing.assert_array_equal(warm.x, cold.x)
        np.testing.assert_array_equal(warm.iterations, cold.iterations)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_start_at_the_slack_bounds_gives_the_same_minimiser_in_fewer_iterations(compiled):
    """The emergency shape from its k slacks' bounds s >= 0 active (rows m_z.. of its
    rows; dual feasible: each slack's cost rises at 0): the cold start's minimiser and
    quadprog's, without the k iterations that add those bounds one by one."""
    rng = np.random.default_rng(11)
    H, f, A, lo, hi = emergency_batch(rng)
    k = 30
    start = np.arange(A.shape[1] - k, A.shape[1])
    cold = solve_batch(H, f, A, lo, hi, compiled=compiled)
    warm = solve_batch(H, f, A, lo, hi, compiled=compiled, start=start)
    assert np.all(warm.status == SOLVED)
    np.testing.assert_allclose(warm.x, cold.x, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(warm.active, cold.active)
    assert np.all(warm.iterations <= cold.iterations - k // 2) and np.all(warm.iterations < cold.iterations)
    assert_matches_reference(H, f, A, lo, hi, warm)
    assert_kkt(H, f, A, lo, hi, warm)


@pytest.mark.parametrize("H, message", [
    (-np.eye(3), "H must be positive definite"),
    (np.zeros((3, 2)), r"H must have shape \(n, n\) or \(N, n, n\)"),
    (np.array([[1.0, 0.5], [0.0, 1.0]]), "H must be symmetric"),
    (np.diag([1.0, np.inf]), "H must be finite"),
    ("identity", "H must be a numeric array"),
])
def test_factor_names_a_bad_metric(H, message):
    with pytest.raises(ValueError, match=message):
        factor(H)


def test_a_factored_metric_solves_as_solve_batch():
    """solve_factored (no input checks, the shield's entry) on a shared and a per-problem H."""
    rng = np.random.default_rng(3)
    H, f, A, lo, hi = random_batch(rng, 20, 4, 12)
    for metric in (H, np.stack([H * (1 + i) for i in range(20)])):
        direct = solve_factored(factor(metric), f, A, lo, hi)
        array = solve_batch(metric, f, A, lo, hi)
        np.testing.assert_array_equal(direct.status, array.status)
        np.testing.assert_allclose(direct.x, array.x, rtol=0, atol=1e-9)


def emergency_batch(rng, N=30, k=30, m_z=40):
    """The emergency QP's shape (see the test above): z, k weighted slacks >= 0."""
    w = rng.uniform(10.0, 1e3, k)
    H = np.diag(np.concatenate([2.0 * np.ones(3), 2.0 * w]))
    f = np.concatenate([-2.0 * rng.normal(size=(N, 3)), np.broadcast_to(w, (N, k))], axis=1)
    S = np.zeros((m_z, k))
    S[np.arange(k), np.arange(k)] = 1.0
    A = np.concatenate([np.concatenate([rng.normal(size=(N, m_z, 3)), np.broadcast_to(S, (N, m_z, k))], axis=2),
                        np.concatenate([np.zeros((N, k, 3)), np.broadcast_to(np.eye(k), (N, k, k))], axis=2)], axis=1)
    lo = np.concatenate([rng.uniform(0.5, 3.0, (N, k)), rng.uniform(-3.0, -0.5, (N, m_z - k)), np.zeros((N, k))], axis=1)
    return H, f, A, lo, np.full((N, m_z + k), NO_BOUND)


@pytest.mark.parametrize("kind", ["random 3x46", "random 6x52", "random 10x5", "per-problem H", "no rows",
                                  "emergency", "emergency from its slack bounds", "emergency from a neighbour's set",
                                  "contradictory"])
def test_compiled_kernel_gives_the_array_codes_answers(kind):
    """solve_batch(compiled=True) (the shield's slack rungs) against the array code: the same
    status; where solved the same iterations, x to 1e-9, objectives to 1e-9 relative, the same active sets and
    multipliers; and against quadprog (1e-6 relative) where the problems are feasible."""
    rng = np.random.default_rng(len(kind))
    if kind.startswith("random") or kind == "per-problem H":
        n, m = (4, 20) if kind == "per-problem H" else map(int, kind.split()[1].split("x"))
        H, f, A, lo, hi = random_batch(rng, 60, n, m)
        if kind == "per-problem H":
            H = np.stack([H * (1 + i) for i in range(60)])
    elif kind == "no rows":
        H, f, A, lo, hi = random_batch(rng, 20, 5, 0)
    elif kind.startswith("emergency"):
        H, f, A, lo, hi = emergency_batch(rng)
    else:
        H, f, A, lo, hi = contradictory_batch(rng)
    start = np.arange(A.shape[1] - 30, A.shape[1]) if kind.endswith("slack bounds") else None  # its 30 s >= 0
    fallback = None
    if kind.endswith("set"):  # each problem from a perturbed one's active set, a third of them emptied
        fallback = np.arange(A.shape[1] - 30, A.shape[1])
        previous = solve_batch(H, f + 0.05 * rng.normal(size=f.shape), A, lo, hi, start=fallback)
        start = start_from_active(previous.active, A.shape[2])
        start[::3] = -1
    array = solve_batch(H, f, A, lo, hi, start=start, fallback=fallback)
    kernel = solve_batch(H, f, A, lo, hi, compiled=True, start=start, fallback=fallback)
    np.testing.assert_array_equal(kernel.status, array.status)
    assert kernel.status.dtype == np.int8 and kernel.active.dtype == np.int8
    ok = array.status == SOLVED  # (an infeasible problem's path to its verdict may differ by rounding)
    np.testing.assert_array_equal(kernel.iterations[ok], array.iterations[ok])
    np.testing.assert_array_equal(kernel.active[ok], array.active[ok])
    np.testing.assert_allclose(kernel.x[ok], array.x[ok], rtol=0, atol=1e-9)
    assert np.all(np.isnan(kernel.x[~ok])) and np.all(np.isnan(kernel.multipliers[~ok]))
    assert np.all(np.abs(kernel.objective[ok] - array.objective[ok]) <= 1e-9 * np.maximum(1.0, np.abs(array.objective[ok])))
    np.testing.assert_allclose(kernel.multipliers[ok], array.multipliers[ok], rtol=1e-9, atol=1e-9)
    if kind == "contradictory":
        assert np.all(kernel.status == INFEASIBLE)
    elif kind == "no rows":  # the unconstrained minimiser -H^{-1} f
        np.testing.assert_allclose(kernel.x, -np.linalg.solve(H, f.T).T, rtol=1e-12, atol=1e-12)
    else:
        assert_matches_reference(H, f, A, lo, hi, kernel)
        assert_kkt(H, f, A, lo, hi, kernel)


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_kernel_qr_factors_its_columns_by_the_definition(k):
    """The kernel's QR (Householder in loops, one column at a time, not LAPACK):
    ``V[:, :k] = Q_1 R_1`` with Q_1's columns orthonormal and R_1 upper triangular, on
    random and on nearly parallel columns; R_1 equal to LAPACK's up to the signs of its
    rows (the factor is unique up to them); Q' undoes Q."""
    from stlcbf_gym.shield.active_set_numba import _add_column, _apply_q, _apply_qt

    rng = np.random.default_rng(k)
    n = 7
    for V in (rng.normal(size=(n, n)), np.outer(rng.normal(size=n), np.ones(n)) + 1e-9 * rng.normal(size=(n, n))):
        reflections, tau, R = np.full((n, n), np.nan), np.full(n, np.nan), np.full((n, n), np.nan)
        for j in range(k):
            _add_column(reflections, tau, R, j, V[:, j].copy())
        Q1 = np.empty((n, k))
        for j in range(k):
            Q1[:, j] = np.eye(n)[j]
            _apply_q(reflections, tau, k, Q1[:, j])
        R1 = np.triu(R[:k, :k])
        np.testing.assert_allclose(Q1.T @ Q1, np.eye(k), rtol=0, atol=1e-14)
        np.testing.assert_allclose(Q1 @ R1, V[:, :k], rtol=0, atol=1e-14 * np.abs(V).max())
        R_lapack = np.linalg.qr(V[:, :k], mode="r")
        np.testing.assert_allclose(np.abs(R1), np.abs(R_lapack), rtol=1e-6, atol=1e-14 * np.abs(V).max())
        y = rng.normal(size=n)
        back = y.copy()
        _apply_qt(reflections, tau, k, back)
        _apply_q(reflections, tau, k, back)
        np.testing.assert_allclose(back, y, rtol=0, atol=1e-14)
