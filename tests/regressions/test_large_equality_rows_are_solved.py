"""Feasible QPs with equality rows of large norm are solved, not called infeasible.

The review's case: ``x1 = s`` and ``x1 + x2 + x3 = 3 s`` (rows scaled by s), feasible at
x = (1, 1, 1) exactly. ``solve_batch`` said INFEASIBLE at s = 1e6: the other side of the
active equality row, violated by rounding beyond the allowance, was picked and found
dependent. ``solve_batch3`` said INFEASIBLE from s = 1e7: its self-contradiction test read
``lo - tol`` and ``hi + tol``, where tol = 1e-9 rounds away. Both now leave an active row
out of the scan whole and test ``lo - hi > tol`` on the bounds as given."""
import numpy as np
import pytest
import torch
from qp_helpers import assert_kkt, contradictory_batch, reference

from stlcbf_gym.shield.active_set import INFEASIBLE, SOLVED, solve_batch
from stlcbf_gym.shield.active_set3 import solve_batch3

SOLVERS = {
    "active_set array code": lambda *p: solve_batch(*p),
    "active_set kernel": lambda *p: solve_batch(*p, compiled=True),
    "active_set3 kernel": lambda *p: solve_batch3(*p),
    "active_set3 array code": lambda *p: solve_batch3(*p, compiled=False),
    "active_set3 torch": lambda *p: solve_batch3(*(torch.as_tensor(v) for v in p)),
}


def numpy_result(result):
    return type(result)(*(v.numpy() if isinstance(v, torch.Tensor) else v for v in vars(result).values()))


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("scale", [1.0, 1e4, 1e5, 1e6, 1e7, 1e8])
def test_two_scaled_equality_rows(name, scale):
    A = np.array([[[1.0, 0.0, 0.0], [1.0, 1.0, 1.0]]]) * scale
    lo = np.array([[1.0, 3.0]]) * scale
    result = numpy_result(SOLVERS[name](np.eye(3), np.full((1, 3), 5.0), A, lo, lo.copy()))
    assert result.status[0] == SOLVED
    np.testing.assert_allclose(result.x[0], 1.0, rtol=0, atol=1e-9)  # the projection of (-5, -5, -5), by hand


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("scale", [1e2, 1e4, 1e6])
def test_random_equality_rows_match_quadprog(name, scale):
    rng = np.random.default_rng(int(scale))
    N = 60
    A = rng.normal(size=(N, 2, 3)) * scale
    lo = np.einsum("kmn,kn->km", A, rng.normal(size=(N, 3)))  # through a random point: feasible
    f = 5.0 * rng.normal(size=(N, 3))
    result = numpy_result(SOLVERS[name](np.eye(3), f, A, lo, lo.copy()))
    assert np.all(result.status == SOLVED)
    assert_kkt(np.eye(3), f, A, lo, lo.copy(), result, tol=1e-9 * scale)
    for i in range(N):
        x, _ = reference(np.eye(3), f[i], A[i], lo[i], lo[i])
        np.testing.assert_allclose(result.x[i], x, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", SOLVERS)
def test_rows_that_contradict_themselves_are_still_infeasible(name):
    """``lo - hi > tol`` on one row (by 1e-6 to 1): no point satisfies it."""
    H, f, A, lo, hi = contradictory_batch(np.random.default_rng(3))
    lo[:, 1], hi[:, 1] = lo[:, 0], hi[:, 0]  # the same row: a x >= c + d and a x <= c, both on row 0's copy
    A[:, 1] = A[:, 0]
    result = numpy_result(SOLVERS[name](H, f, A, lo, hi))
    assert np.all(result.status == INFEASIBLE)


@pytest.mark.parametrize("name", SOLVERS)
@pytest.mark.parametrize("lo, hi", [(np.inf, 1.0), (1e30, 1.0), (-1.0, -np.inf), (-1.0, -1e30)])
def test_an_absent_bound_of_either_sign_is_no_bound(name, lo, hi):
    """An absent bound (magnitude >= 1e30, or infinite) spelled with the other sign is no
    bound: the row is one-sided, not a row that contradicts itself (review of the fix above)."""
    f = np.array([[5.0 if hi < 0 else -5.0, 0.0, 0.0]])  # pushes x1 against the present bound
    result = numpy_result(SOLVERS[name](np.eye(3), f, np.array([[[1.0, 0.0, 0.0]]]), np.array([[lo]]),
                                        np.array([[hi]])))
    assert result.status[0] == SOLVED
    assert result.x[0, 0] == pytest.approx(-1.0 if hi < 0 else 1.0, abs=1e-12)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_start_on_a_row_that_contradicts_itself_is_infeasible(compiled):
    """``0 <= x1 <= -1`` started on its lower side: that side's row is left out of the scan,
    so the start is dropped for the cold start, which finds the row infeasible."""
    result = solve_batch(np.eye(2), np.zeros((1, 2)), np.array([[[1.0, 0.0]]]), np.array([[0.0]]),
                         np.array([[-1.0]]), start=np.array([0]), compiled=compiled)
    assert result.status[0] == INFEASIBLE
