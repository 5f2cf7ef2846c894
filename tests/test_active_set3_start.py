"""The closed-form solver's warm start (``solve_batch3(start=...)``, the batched shield's
plain rungs from each robot's last active set): the same minimiser as the cold start,
checked against the KKT conditions, in fewer iterations; the compiled kernel and the
array code take the same steps from any start; a start that is not dual feasible or
whose normals are dependent starts cold (hand-valued); bad starts are named."""
import numpy as np
import pytest
import torch
from qp_helpers import assert_kkt, assert_paths_agree, metrics, shield_like_batch

from stlcbf_gym.shield.active_set import INFEASIBLE, NO_BOUND, SOLVED, solve_batch
from stlcbf_gym.shield.active_set3 import factor3, solve_batch3, solve_factored3, start_from_active


def solve(path, H, f, A, lo, hi, start):
    """``solve_batch3`` from ``start`` by ``path``: its compiled kernel or its array code
    (both after its checks), or the kernel unchecked (``solve_factored3``, the shield's
    way: the kernel's own guards alone)."""
    if path == "unchecked kernel":
        as_array = lambda v: np.ascontiguousarray(v, dtype=float)  # noqa: E731
        return solve_factored3(factor3(H), as_array(f), as_array(A), as_array(lo), as_array(hi),
                               start=np.asarray(start, dtype=np.int64))
    return solve_batch3(H, f, A, lo, hi, start=start, compiled=path == "kernel")


PATHS = ["kernel", "array code", "unchecked kernel"]


def random_starts(rng, N, m):
    """(N, 3) starts of 0 to 3 one-sided constraints on distinct rows, either side, any
    slot (-1 elsewhere)."""
    start = np.full((N, 3), -1, dtype=np.int64)
    for i in range(N):
        k = rng.integers(0, 4)
        rows = rng.choice(m, size=k, replace=False)
        slots = rng.choice(3, size=k, replace=False)
        start[i, slots] = rows + m * rng.integers(0, 2, size=k)
    return start


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("metric", ["2I", "dense", "per problem"])
def test_a_start_at_the_last_active_set_gives_the_same_minimiser_without_iterations(metric, compiled):
    rng = np.random.default_rng(11 + len(metric))
    H = metrics(metric, rng)
    f, A, lo, hi, kind = shield_like_batch(rng, 240, 46, H)
    cold = solve_batch3(H, f, A, lo, hi, compiled=compiled)
    solved = cold.status == SOLVED
    start = np.where(solved[:, None], start_from_active(cold.active), -1)
    warm = solve_batch3(H, f, A, lo, hi, start=start, compiled=compiled)
    np.testing.assert_array_equal(warm.status, cold.status)
    np.testing.assert_allclose(warm.x[solved], cold.x[solved], rtol=0, atol=1e-9)
    assert_kkt(H, f, A, lo, hi, warm)
    assert np.all(warm.iterations <= cold.iterations)
    # the kept starts end at once; dropped ones (a multiplier rounded below 0 at a
    # degenerate vertex) take the cold start's steps
    kept = warm.iterations[solved] == 0
    assert kept.mean() >= 0.9 and cold.iterations[solved].sum() >= 2 * len(kept)
    np.testing.assert_array_equal(warm.iterations[solved][~kept], cold.iterations[solved][~kept])


@pytest.mark.parametrize("metric", ["2I", "diagonal", "dense", "per problem"])
def test_the_kernel_takes_the_array_codes_steps_from_any_start(metric):
    rng = np.random.default_rng(23 + len(metric))
    H = metrics(metric, rng)
    f, A, lo, hi, kind = shield_like_batch(rng, 240, 20, H)
    start = random_starts(rng, 240, 20)
    warm = assert_paths_agree(H, f, A, lo, hi, kind, start=start)
    cold = solve_batch3(H, f, A, lo, hi)
    np.testing.assert_array_equal(warm.status, cold.status)  # any start: the same verdict,
    solved = cold.status == SOLVED
    np.testing.assert_allclose(warm.x[solved], cold.x[solved], rtol=0, atol=1e-9)  # the same minimiser
    assert_kkt(H, f, A, lo, hi, warm)
    assert np.any(warm.iterations != cold.iterations)  # and the start made a difference


def test_torch_takes_the_same_steps_from_a_start():
    rng = np.random.default_rng(5)
    H = metrics("dense", rng)
    f, A, lo, hi, _ = shield_like_batch(rng, 120, 20, H)
    start = random_starts(rng, 120, 20)
    mine = solve_batch3(*(torch.as_tensor(v) for v in (H, f, A, lo, hi)), start=torch.as_tensor(start))
    ref = solve_batch3(H, f, A, lo, hi, start=start)
    np.testing.assert_array_equal(mine.status.numpy(), ref.status)
    solved = ref.status == SOLVED
    np.testing.assert_array_equal(mine.iterations.numpy()[solved], ref.iterations[solved])
    np.testing.assert_allclose(mine.x.numpy()[solved], ref.x[solved], rtol=0, atol=1e-9)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_start_that_breaks_the_promise_starts_cold(compiled):
    """min |z|^2 + f'z (H = 2I) s.t. z_0 >= 0 (row 0), z_1 <= 1 (row 1) and 2 z_0 >= 0
    (row 2, row 0's normal): by hand z = (max(-f_0 / 2, 0), min(-f_1 / 2, 1), -f_2 / 2).
    Started from z_0 >= 0 where f_0 = -2 (z_0 = 1 unconstrained): its multiplier there
    is f_0 = -2 < 0, not dual feasible. Started from rows 0 and 2 (dependent normals).
    Where f_0 = +2 the start z_0 >= 0 is the answer (multiplier 2): kept, no iteration,
    where the cold start takes one."""
    H = 2.0 * np.eye(3)
    f = np.array([[-2.0, -1.0, 0.5], [2.0, -1.0, 0.5], [-2.0, -4.0, 1.0], [2.0, -4.0, 1.0]])
    A = np.broadcast_to(np.array([[1.0, 0, 0], [0, 1.0, 0], [2.0, 0, 0]]), (4, 3, 3))
    lo, hi = np.array([[0.0, -NO_BOUND, 0.0]] * 4), np.array([[NO_BOUND, 1.0, NO_BOUND]] * 4)
    want = np.column_stack([np.maximum(-f[:, 0] / 2, 0.0), np.minimum(-f[:, 1] / 2, 1.0), -f[:, 2] / 2])
    cold = solve_batch3(H, f, A, lo, hi, compiled=compiled)
    np.testing.assert_allclose(cold.x, want, rtol=0, atol=1e-12)
    for start in ([0, -1, -1], [0, 2, -1], [2, -1, 0]):
        result = solve_batch3(H, f, A, lo, hi, start=np.array([start] * 4), compiled=compiled)
        assert np.all(result.status == SOLVED)
        np.testing.assert_allclose(result.x, want, rtol=0, atol=1e-12)
        if start == [0, -1, -1]:  # kept where f_0 = +2 (rows 1 and 3); dropped (cold) where f_0 = -2
            np.testing.assert_array_equal(result.iterations, cold.iterations - [0, 1, 0, 1])
        else:  # dependent: dropped everywhere
            np.testing.assert_array_equal(result.iterations, cold.iterations)
    assert list(cold.iterations) == [0, 1, 1, 2]


@pytest.mark.parametrize("path", PATHS)
def test_a_start_on_an_absent_bound_is_left_out(path):
    """z_0 >= 0, z_1 <= 1, z_2 free (its bounds absent in every spelling), H = 2I, by hand
    z = (0, 1, 0) from z_ref = (-1, 2, 0). A start on an absent bound (row 0's upper,
    row 2's either side, ``NO_BOUND`` of either sign or inf) is left out, the rest kept:
    z_1 <= 1 kept (its multiplier 2), z_0 >= 0 added, one iteration."""
    H, f = 2.0 * np.eye(3), np.array([[2.0, -4.0, 0.0]] * 4)
    A = np.broadcast_to(np.eye(3), (4, 3, 3))
    lo = np.array([[0.0, -np.inf, -NO_BOUND], [0.0, -np.inf, NO_BOUND], [0.0, -np.inf, -np.inf], [0.0, -np.inf, 2e30]])
    hi = np.array([[NO_BOUND, 1.0, np.inf], [NO_BOUND, 1.0, -NO_BOUND], [np.inf, 1.0, NO_BOUND], [np.inf, 1.0, -2e30]])
    for extra in (3, 2, 5):  # row 0's upper bound; row 2's lower and upper
        start = np.array([[extra, 4, -1]] * 4)
        result = solve(path, H, f, A, lo, hi, start)
        np.testing.assert_allclose(result.x, [[0.0, 1.0, 0.0]] * 4, atol=1e-12)
        np.testing.assert_array_equal(result.iterations, 1)


@pytest.mark.parametrize("path", PATHS)
def test_a_start_on_a_row_that_contradicts_itself_is_left_out(path):
    """Row 0, 1 <= z_0 <= 0, cannot hold: started on either side of it (where its other
    side would be left out of the scan with the active row), the problem is still found
    infeasible, as from the cold start. Within tol (1 <= z_0 <= 1 - 1e-10, an equality
    row to the solver) the start on its lower side is kept (z_ref = 0: its multiplier is
    2), the one on its upper side is not dual feasible (-2) and starts cold; both end at
    z = (1, 0, 0)."""
    H, f, A = 2.0 * np.eye(3), np.zeros((1, 3)), np.eye(3)[None]
    for start in ([[0, -1, -1]], [[3, -1, -1]]):
        bad = solve(path, H, f, A, [[1.0, -1.0, -1.0]], [[0.0, 1.0, 1.0]], start)
        assert bad.status[0] == INFEASIBLE
        near = solve(path, H, f, A, [[1.0, -1.0, -1.0]], [[1.0 - 1e-10, 1.0, 1.0]], start)
        assert near.status[0] == SOLVED and near.iterations[0] == (0 if start[0][0] == 0 else 1)
        np.testing.assert_allclose(near.x, [[1.0, 0.0, 0.0]], atol=1e-12)


def test_start_from_active_by_hand():
    active = np.array([[0, 1, 0, -1], [0, 0, 0, 0], [-1, 1, 1, 0]], dtype=np.int8)
    np.testing.assert_array_equal(start_from_active(active), [[1, 7, -1], [-1, -1, -1], [4, 1, 2]])
    with pytest.raises(ValueError, match="at most three"):
        start_from_active(np.ones((1, 4), dtype=np.int8))


@pytest.mark.parametrize("start, message", [
    (np.zeros((2, 2), dtype=np.int64), r"start must be an integer array of shape \(N, 3\) = \(2, 3\)"),
    (np.zeros((2, 3)), "start must be an integer array"),
    (np.array([[0, -2, -1]] * 2), r"start's entries must lie in \[-1, 2m\) = \[-1, 10\)"),
    (np.array([[10, -1, -1]] * 2), r"\[-1, 10\)"),
    (np.array([[1, 6, -1]] * 2), "each row at most once"),
    (np.array([[1, -1, 1]] * 2), "each row at most once"),
])
def test_a_bad_start_is_named(start, message):
    A, lo, hi = np.zeros((2, 5, 3)), np.zeros((2, 5)), np.ones((2, 5))
    with pytest.raises(ValueError, match=message):
        solve_batch3(np.eye(3), np.zeros((2, 3)), A, lo, hi, start=start)


@pytest.mark.parametrize("path", PATHS)
def test_problems_without_rows_take_an_empty_start(path):
    """m = 0: the only start is all -1, and the answer the unconstrained minimiser -H^{-1} f."""
    H, f = 2.0 * np.eye(3), np.array([[1.0, -2.0, 4.0]] * 2)
    result = solve(path, H, f, np.zeros((2, 0, 3)), np.zeros((2, 0)), np.zeros((2, 0)), np.full((2, 3), -1))
    np.testing.assert_allclose(result.x, -f / 2.0, atol=1e-15)
    assert np.all(result.status == SOLVED) and np.all(result.iterations == 0)


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("theta, kept", [(0.1, True), (1e-2, True), (1e-4, False), (1e-7, False)])
def test_a_start_on_nearly_dependent_normals_starts_cold(path, theta, kept):
    """z_0 >= 1 (row 0) and (cos t, sin t, 0) z >= 1 (row 1) meet at the tip
    z* = (1, tan(t / 2), 0); z_ref = z* - (n_0 + n_1) / 2 (H = 2I, both multipliers 1)
    makes z* the answer, by hand. Started on both rows, the start is kept where they are
    well apart (t >= 1e-2: no iteration) and dropped for the cold start (its iterations)
    where their angle is below ``START_INDEPENDENCE`` = 1e-3."""
    n0, n1 = np.array([1.0, 0.0, 0.0]), np.array([np.cos(theta), np.sin(theta), 0.0])
    tip = np.array([1.0, np.tan(theta / 2.0), 0.0])
    H, f = 2.0 * np.eye(3), -(2.0 * (tip - (n0 + n1) / 2.0))[None]
    A, lo, hi = np.stack([n0, n1])[None], np.ones((1, 2)), np.full((1, 2), np.inf)
    cold = solve(path, H, f, A, lo, hi, np.full((1, 3), -1))
    warm = solve(path, H, f, A, lo, hi, np.array([[0, 1, -1]]))
    for result in (cold, warm):
        assert result.status[0] == SOLVED
        np.testing.assert_allclose(result.x[0], tip, rtol=0, atol=1e-9 / theta)
    assert warm.iterations[0] == (0 if kept else cold.iterations[0]) and cold.iterations[0] >= 1


@pytest.mark.parametrize("path", PATHS)
def test_nearly_opposite_normals_in_a_start_do_not_give_a_wrong_answer(path):
    """Found by a fuzz (review): row 2 an equality row, row 3 its normal turned by 1e-9 rad
    with its lower bound 3.5e-11 below, a dense H. The cold start and the generic solver
    agree; starts on row 3's lower and row 2's upper side (nearly opposite normals) were
    accepted (multipliers ~1e9 >= 0) and ended SOLVED at a point 280 tol outside row 2
    with the objective +10.69 (or at the iteration limit), against -15.22."""
    A = np.array([[[-0.3131199388221572, -1.6248831734744955, -1.4147243086787848],
                   [-1.68672332547569, 0.7259684634008378, -0.7650693500440047],
                   [0.06260025912424744, -0.622014182542398, 0.09119654187350762],
                   [0.0626002589800569, -0.6220141824673998, 0.09119654248401692],
                   [0.18780077694017072, -1.8660425474021993, 0.27358962745205073]]])
    lo = np.array([[-1.8394484299493314, -1.2141669735240455, -0.2672987876751032, -0.2672987877099536,
                    -0.8018963631298608]])
    hi = np.array([[0.07459543631479726, 0.29729076910683017, -0.2672987876751032, np.inf, np.inf]])
    f = np.array([[13.746162189570729, 37.5592790286612, 62.36207399449184]])
    H = np.array([[8.638229799476036, -1.8259890177791744, -1.5898498070143938],
                  [-1.8259890177791744, 3.324700815236658, -0.1107501543001721],
                  [-1.5898498070143938, -0.1107501543001721, 2.2393726363279565]])
    generic = solve_batch(H, f, A, lo, hi)
    assert generic.status[0] == SOLVED
    for start in ([3, 7, -1], [7, 3, -1], [4, 7, -1], -np.ones(3, dtype=int)):
        result = solve(path, H, f, A, lo, hi, np.array([start]))
        assert result.status[0] == SOLVED
        assert abs(result.objective[0] - generic.objective[0]) <= 1e-9 * abs(generic.objective[0])
        az = A[0] @ result.x[0]
        assert np.all(az >= lo[0] - 1e-9) and np.all(az <= hi[0] + 1e-9)
