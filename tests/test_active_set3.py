"""The closed-form three-unknown solver against the generic batched solver
(``active_set.solve_batch``), quadprog (an independent Goldfarb-Idnani in Fortran), the
KKT conditions and hand-built geometry; its torch path against its numpy path."""
import warnings

import numpy as np
import pytest
import torch
from qp_helpers import (OBJECTIVE, assert_kkt, assert_paths_agree, contradictory_batch, metrics, random_batch, reference,
                        shield_like_batch, sliver, solve_with_a_bad_argument, unit)

from stlcbf_gym.shield.active_set import INFEASIBLE, MAX_ITER, NO_BOUND, SOLVED, solve_batch
from stlcbf_gym.shield.active_set3 import factor3, solve_batch3, solve_factored3

def assert_same_answers(H, f, A, lo, hi, mine, other):
    """Status identical; where solved, objectives to OBJECTIVE relative and x close."""
    np.testing.assert_array_equal(mine.status, other.status)
    ok = mine.status == SOLVED
    scale = np.maximum(1.0, np.abs(other.objective[ok]))
    assert np.all(np.abs(mine.objective[ok] - other.objective[ok]) <= OBJECTIVE * scale)
    np.testing.assert_allclose(mine.x[ok], other.x[ok], rtol=0, atol=1e-6)
    assert np.all(np.isnan(mine.x[~ok])) and np.all(np.isnan(mine.objective[~ok]))


@pytest.mark.parametrize("metric", ["2I", "diagonal", "dense", "per problem"])
@pytest.mark.parametrize("m", [8, 46, 60])
def test_shield_like_batches_match_the_generic_solver_and_quadprog(metric, m):
    rng = np.random.default_rng(m + len(metric))
    H = metrics(metric, rng)
    f, A, lo, hi, kind = shield_like_batch(rng, 240, m, H)
    mine = solve_batch3(H, f, A, lo, hi)
    assert_same_answers(H, f, A, lo, hi, mine, solve_batch(H, f, A, lo, hi))
    assert_kkt(H, f, A, lo, hi, mine)
    assert np.all(mine.status[kind == "infeasible"] == INFEASIBLE)
    assert np.all(mine.status[kind != "infeasible"] == SOLVED)
    assert np.all(mine.iterations[kind == "absent"] == 0)
    assert np.any(mine.iterations >= 3)  # real active-set changes happen
    # the vertex kind ends with its five tight rows holding (at most three in the active set)
    vertex = kind == "vertex"
    Ax = np.einsum("kmn,kn->km", A[vertex, :5], mine.x[vertex])
    np.testing.assert_allclose(Ax, lo[vertex, :5], atol=1e-8)
    assert np.all(np.sum(mine.active != 0, axis=1) <= 3)
    quadprog_failed = []
    for i in range(240):
        Hi = H if H.ndim == 2 else H[i]
        ref = reference(Hi, f[i], A[i], lo[i], hi[i])
        if ref is None and kind[i] != "infeasible":
            quadprog_failed.append(kind[i])
        if ref is not None:
            obj = 0.5 * ref[0] @ Hi @ ref[0] + f[i] @ ref[0]
            assert abs(mine.objective[i] - obj) <= OBJECTIVE * max(1.0, abs(obj)), (i, kind[i])
    # quadprog calls some degenerate vertices (five tight rows) inconsistent, never
    # anything else; the KKT check above certifies those solutions
    assert set(quadprog_failed) <= {"vertex"} and len(quadprog_failed) <= 3


@pytest.mark.parametrize("n, m", [(3, 46), (3, 8), (3, 60)])
def test_random_dense_batches_match_both(n, m):
    rng = np.random.default_rng(7 * m)
    H, f, A, lo, hi = random_batch(rng, 200, n, m)
    mine = solve_batch3(H, f, A, lo, hi)
    assert np.all(mine.status == SOLVED)
    assert_same_answers(H, f, A, lo, hi, mine, solve_batch(H, f, A, lo, hi))
    assert_kkt(H, f, A, lo, hi, mine)


def test_contradictory_rows_are_infeasible():
    H, f, A, lo, hi = contradictory_batch(np.random.default_rng(11))
    result = solve_batch3(H, f, A, lo, hi)
    assert np.all(result.status == INFEASIBLE)
    assert np.all(np.isnan(result.x)) and np.all(np.isnan(result.multipliers))


def test_a_row_that_contradicts_itself():
    """x1 >= lo and x1 <= hi = 1 with lo - hi = 1e-6 > tol: infeasible. With lo - hi =
    tol / 2 the row holds within the tolerance: min |x - (5, 0, 0)|^2 stops on the upper
    bound, x1 = 1, which misses lo by tol / 2 only."""
    H, f, a = 2.0 * np.eye(3), np.array([[-10.0, 0.0, 0.0]]), np.array([[[1.0, 0.0, 0.0]]])
    assert solve_batch3(H, f, a, [[1.0 + 1e-6]], [[1.0]]).status[0] == INFEASIBLE
    result = solve_batch3(H, f, a, [[1.0 + 0.5e-9]], [[1.0]])
    assert result.status[0] == SOLVED
    np.testing.assert_allclose(result.x[0], [1.0, 0.0, 0.0], atol=2e-9)


@pytest.mark.parametrize("theta", [1e-1, 1e-3, 1e-4])
def test_thin_sliver_vertex_by_hand(theta):
    """1.492777 <= x1 and cos(theta) x1 + sin(theta) x2 <= 1.494785, reference (0, 1e3, 0):
    the vertex x1 = 1.492777, x2 = (1.494785 - x1 cos) / sin, multipliers by hand
    (see test_active_set)."""
    H, f, A, lo, hi = sliver(theta, 1.492777, 1.494785)
    result = solve_batch3(H, f[None], A[None], lo[None], hi[None])
    x1 = 1.492777
    x2 = (1.494785 - x1 * np.cos(theta)) / np.sin(theta)
    np.testing.assert_allclose(result.x[0], [x1, x2, 0.0], rtol=1e-12, atol=1e-12)
    y2 = 2.0 * (x2 - 1.0e3) / np.sin(theta)
    np.testing.assert_allclose(result.multipliers[0], [2.0 * x1 - y2 * np.cos(theta), y2], rtol=1e-8)
    assert list(result.active[0]) == [1, -1]


def test_more_than_three_rows_at_a_vertex_by_hand():
    """Six planes through (1, 1, 1), all active there, reference 0: the vertex."""
    A = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0], [1.0, 1.0, 1.0], [0, 1.0, 1.0]])
    lo = np.array([1.0, 1.0, 1.0, 2.0, 3.0, 2.0])
    result = solve_batch3(2.0 * np.eye(3), np.zeros((1, 3)), A[None], lo[None], np.full((1, 6), NO_BOUND))
    np.testing.assert_allclose(result.x[0], [1.0, 1.0, 1.0], atol=1e-14)
    assert result.status[0] == SOLVED and np.sum(result.active != 0) <= 3


def test_equality_rows_by_hand():
    """x1 + x2 + x3 = 1 and x1 - x2 = 0.5, min |x|^2: x = A'(AA')^{-1} b with AA' = diag(3,
    2), multipliers 2 (AA')^{-1} b = (2/3, 1/2); then the first alone, pulled from above by
    f = -10: x = (1/3, 1/3, 1/3) with a negative multiplier (the upper side)."""
    A = np.array([[[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]]])
    b = np.array([[1.0, 0.5]])
    result = solve_batch3(2.0 * np.eye(3), np.zeros((1, 3)), A, b, b)
    np.testing.assert_allclose(result.x[0], [1 / 3 + 1 / 4, 1 / 3 - 1 / 4, 1 / 3], atol=1e-14)
    np.testing.assert_allclose(result.multipliers[0], [2 / 3, 1 / 2], atol=1e-14)
    result = solve_batch3(2.0 * np.eye(3), np.full((1, 3), -10.0), A[:, :1], b[:, :1], b[:, :1])
    np.testing.assert_allclose(result.x[0], [1 / 3] * 3, atol=1e-14)
    assert result.multipliers[0, 0] < 0 and result.active[0, 0] == -1


def test_no_rows_and_absent_rows_give_the_unconstrained_minimiser():
    rng = np.random.default_rng(5)
    H = metrics("dense", rng)
    f = rng.normal(size=(6, 3))
    expected = -np.linalg.solve(H, f.T).T
    for m in (0, 4):
        lo = np.where(rng.random((6, m)) < 0.5, -np.inf, -NO_BOUND)
        hi = np.where(rng.random((6, m)) < 0.5, np.inf, 2 * NO_BOUND)
        result = solve_batch3(H, f, rng.normal(size=(6, m, 3)), lo, hi)
        assert np.all(result.status == SOLVED) and np.all(result.iterations == 0)
        np.testing.assert_allclose(result.x, expected, rtol=1e-12, atol=1e-12)
        assert result.multipliers.shape == (6, m) and np.all(result.multipliers == 0)


def test_a_batch_gives_each_problem_its_own_answer():
    rng = np.random.default_rng(13)
    H = metrics("diagonal", rng)
    f, A, lo, hi, _ = shield_like_batch(rng, 64, 46, H)
    batch = solve_batch3(H, f, A, lo, hi)
    for i in range(64):
        alone = solve_batch3(H, f[i:i + 1], A[i:i + 1], lo[i:i + 1], hi[i:i + 1])
        assert alone.status[0] == batch.status[i] and alone.iterations[0] == batch.iterations[i]
        np.testing.assert_allclose(alone.x[0], batch.x[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(alone.multipliers[0], batch.multipliers[i], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(alone.active[0], batch.active[i])


def test_iteration_limit_is_reported():
    rng = np.random.default_rng(17)
    H, f, A, lo, hi = random_batch(rng, 40, 3, 46)
    full = solve_batch3(H, f, A, lo, hi)
    limited = solve_batch3(H, f, A, lo, hi, max_iter=2)
    needs_more = full.iterations > 2
    assert needs_more.any() and (~needs_more).any()
    assert np.all(limited.status[needs_more] == MAX_ITER) and np.all(np.isnan(limited.x[needs_more]))
    np.testing.assert_array_equal(limited.x[~needs_more], full.x[~needs_more])


def torch_run(device, H, f, A, lo, hi):
    """solve_batch3 on torch tensors on ``device``; the result's fields back in numpy."""
    result = solve_batch3(*(torch.as_tensor(v, device=device) for v in (H, f, A, lo, hi)))
    assert all(isinstance(v, torch.Tensor) and v.device.type == device for v in vars(result).values())
    return {k: v.cpu().numpy() for k, v in vars(result).items()}


def assert_backends_agree(device, same_path):
    """Status, x, objective (1e-12 relative) and, where the multipliers are unique (no
    duplicate rows, at most three tight rows), multipliers and active sets agree with the
    numpy path; with ``same_path`` the iteration counts of the solved problems too."""
    rng = np.random.default_rng(23)
    for metric in ("2I", "dense", "per problem"):
        H = metrics(metric, rng)
        f, A, lo, hi, kind = shield_like_batch(rng, 240, 46, H)
        expected = solve_batch3(H, f, A, lo, hi)
        got = torch_run(device, H, f, A, lo, hi)
        np.testing.assert_array_equal(got["status"], expected.status)
        assert got["status"].dtype == np.int8 and got["active"].dtype == np.int8
        ok = expected.status == SOLVED
        if same_path:
            np.testing.assert_array_equal(got["iterations"][ok], expected.iterations[ok])
        np.testing.assert_allclose(got["x"], expected.x, rtol=0, atol=1e-12)
        scale = np.maximum(1.0, np.abs(expected.objective[ok]))
        assert np.all(np.abs(got["objective"][ok] - expected.objective[ok]) <= 1e-12 * scale)
        unique = ok & (kind != "vertex") & (kind != "duplicates")
        y, y_expected = got["multipliers"][unique], expected.multipliers[unique]
        scale = np.maximum(1.0, np.abs(y_expected).max(axis=1, keepdims=True))
        assert np.all(np.abs(y - y_expected) <= 1e-12 * scale)
        np.testing.assert_array_equal(got["active"][unique], expected.active[unique])


def test_torch_cpu_gives_the_numpy_answers():
    assert_backends_agree("cpu", same_path=True)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_gives_the_numpy_answers():
    assert_backends_agree("cuda", same_path=False)


@pytest.mark.parametrize("change, message", [
    (dict(H=-np.eye(3)), "H must be positive definite"),
    (dict(H=np.eye(4)), r"H must have shape \(3, 3\) or \(N, 3, 3\)"),
    (dict(H=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "H must be symmetric"),
    (dict(f=np.zeros(3)), r"f must have shape \(N, 3\)"),
    (dict(f=np.zeros((2, 4))), r"f must have shape \(N, 3\)"),
    (dict(A=np.zeros((2, 5, 2))), r"A must have shape \(N, m, 3\) = \(2, m, 3\)"),
    (dict(lo=np.full((2, 4), 0.0)), r"lo must have shape \(N, m\) = \(2, 5\)"),
    (dict(hi=np.full((2, 5), np.nan)), "hi must not contain NaN"),
    (dict(A=np.full((2, 5, 3), np.inf)), "A must be finite"),
    (dict(f=np.array([[0.0, np.nan, 0.0]] * 2)), "f must be finite"),
    (dict(f="fast"), "f must be a numeric array"),
    (dict(tol=0.0), "tol must be a finite number > 0"),
    (dict(max_iter=0), "max_iter must be an integer >= 1"),
])
def test_bad_input_is_named(change, message):
    with pytest.raises(ValueError, match=message):
        solve_with_a_bad_argument(solve_batch3, change)


@pytest.mark.parametrize("metric", ["2I", "diagonal", "dense", "per problem"])
@pytest.mark.parametrize("m", [0, 8, 46])
def test_compiled_kernel_gives_the_array_codes_answers(metric, m):
    rng = np.random.default_rng(100 + m + len(metric))
    H = metrics(metric, rng)
    if m:
        f, A, lo, hi, kind = shield_like_batch(rng, 240, m, H)
    else:
        f, A, lo, hi, kind = rng.normal(size=(240, 3)), np.zeros((240, 0, 3)), np.zeros((240, 0)), np.zeros((240, 0)), None
    result = assert_paths_agree(H, f, A, lo, hi, kind)
    if m:
        assert np.any(result.iterations >= 3)
        assert np.all(result.status[kind == "infeasible"] == INFEASIBLE)
    else:  # no rows: the unconstrained minimiser -H^{-1} f, by hand
        z = -np.linalg.solve(H, f[..., None])[..., 0] if H.ndim == 3 else -np.linalg.solve(H, f.T).T
        np.testing.assert_allclose(result.x, z, rtol=1e-12, atol=1e-12)
        assert np.all(result.status == SOLVED) and np.all(result.iterations == 0)


def test_compiled_kernel_on_the_shields_own_qps_matches_the_array_code_and_quadprog(monkeypatch):
    """The plain QPs the vector env's shield poses on the random station under random
    actions (every robot, 12 steps): both paths agree, and their objectives equal
    quadprog's to 1e-6 relative wherever it solved."""
    from shield_capture import record_plain_rungs

    from stlcbf_gym import CONFIG_DIR
    from stlcbf_gym.envs.vector import StationVectorEnv

    posed = record_plain_rungs(monkeypatch)
    venv = StationVectorEnv(16, CONFIG_DIR / "train_station_random.yaml", shield="adaptive")
    venv.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(12):
        venv.step(rng.uniform(-1.0, 1.0, (16, 3)))
    monkeypatch.undo()
    H, f, A, lo, hi = (np.concatenate([np.broadcast_to(q[i], (len(q[1]), *q[i].shape)) if i == 0 else q[i]
                                       for q in posed]) for i in range(5))
    assert len(f) > 16  # every step's plain rung, bar the robots whose reference was feasible
    result = assert_paths_agree(H, f, A, lo, hi)
    assert np.all(result.status == SOLVED) and np.any(result.iterations >= 2)
    compared = 0
    for i in range(len(f)):
        ref = reference(H[i], f[i], A[i], lo[i], hi[i])
        if ref is not None:
            obj = 0.5 * ref[0] @ H[i] @ ref[0] + f[i] @ ref[0]
            assert abs(result.objective[i] - obj) <= 1e-6 * max(1.0, abs(obj)), i
            compared += 1
    assert compared >= 0.9 * len(f)


@pytest.mark.parametrize("metric", ["2I", "dense", "per problem"])
def test_a_metric_factored_once_gives_solve_batch3s_answers(metric):
    """solve_factored3 (the shield's entry, no input checks) is solve_batch3's compiled path."""
    rng = np.random.default_rng(7)
    H = metrics(metric, rng)
    f, A, lo, hi, _ = shield_like_batch(rng, 240, 46, H)
    mine, checked = solve_factored3(factor3(H), f, A, lo, hi), solve_batch3(H, f, A, lo, hi)
    for field in ("x", "status", "iterations", "objective", "multipliers", "active"):
        np.testing.assert_array_equal(getattr(mine, field), getattr(checked, field))


@pytest.mark.parametrize("H, message", [(np.diag([1.0, -1.0, 1.0]), "positive definite"),
                                        (np.array([[2.0, 1.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]), "symmetric"),
                                        (np.eye(2), r"H must have shape \(3, 3\)")])
def test_factor3_refuses_a_bad_metric(H, message):
    with pytest.raises(ValueError, match=message):
        factor3(H)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_row_repeated_against_a_nearly_opposite_pair(compiled):
    """a z >= 1, (-a + delta e) z = -1 (e a unit vector orthogonal to a: the pair is
    delta ~ 1e-9 rad from opposite, independent for the solver) and a z <= hi, min |z|^2.
    With hi = 0.5 the first and third rows (the same row) contradict: infeasible, by hand.
    With hi = 1.5 the minimiser is z = a (|z| >= a z >= 1, and z = a meets all three).
    Rounding in the cross product of the nearly opposite normals must not make the third
    row look independent of them (a singular basis: status SOLVED with NaNs)."""
    rng = np.random.default_rng(1)
    for _ in range(40):
        a = unit(rng)
        e = np.cross(a, unit(rng))
        e /= np.linalg.norm(e)
        A = np.array([[a, -a + 10.0 ** rng.uniform(-9.5, -8) * e, a]])
        for hi, status in ((0.5, INFEASIBLE), (1.5, SOLVED)):
            with warnings.catch_warnings():
                warnings.simplefilter("error", RuntimeWarning)
                result = solve_batch3(np.eye(3), np.zeros((1, 3)), A, [[1.0, -1.0, -np.inf]],
                                      [[np.inf, -1.0, hi]], compiled=compiled)
            assert result.status[0] == status
            if status == SOLVED:
                np.testing.assert_allclose(result.x[0], a, atol=1e-6)
