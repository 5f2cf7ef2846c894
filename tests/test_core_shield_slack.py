"""The batched shield's slack rungs: their QP rows and their acceptance check, formed by
compiled loops, against the definitions written as array expressions (SlackQP's docstring:
``l <= A z + S s <= u``, ``s >= 0``)."""
import numpy as np

from stlcbf_gym.core.shield import _slack_row_violation, _with_slacks
from stlcbf_gym.shield.constraints import NO_BOUND


def slack_case(rng):
    k, m, n_s = rng.integers(1, 12), rng.integers(9, 50), rng.integers(1, 9)
    Az = rng.normal(size=(k, m, 3))
    lo = rng.normal(size=(k, m))
    hi = lo + rng.uniform(0.0, 2.0, (k, m))
    lo[rng.random((k, m)) < 0.2] = -NO_BOUND
    hi[rng.random((k, m)) < 0.5] = NO_BOUND
    S_rows = np.zeros((m, n_s))  # each slack loosens one row, a lower (+1) or an upper (-1) bound
    S_rows[rng.choice(m, n_s, replace=False), np.arange(n_s)] = rng.choice([-1.0, 1.0], n_s)
    return Az, lo, hi, S_rows


def test_slack_rows_are_the_block_matrix():
    rng = np.random.default_rng(0)
    for _ in range(30):
        Az, lo, hi, S_rows = slack_case(rng)
        (k, m, _), n_s = Az.shape, S_rows.shape[1]
        A, lo_full, hi_full = np.empty((k, m + n_s, 3 + n_s)), np.empty((k, m + n_s)), np.empty((k, m + n_s))
        _with_slacks(Az, lo, hi, S_rows, A, lo_full, hi_full)
        top = np.concatenate([Az, np.broadcast_to(S_rows, (k, m, n_s))], axis=2)
        bottom = np.broadcast_to(np.hstack([np.zeros((n_s, 3)), np.eye(n_s)]), (k, n_s, 3 + n_s))
        np.testing.assert_array_equal(A, np.concatenate([top, bottom], axis=1))
        np.testing.assert_array_equal(lo_full, np.hstack([lo, np.zeros((k, n_s))]))
        np.testing.assert_array_equal(hi_full, np.hstack([hi, np.full((k, n_s), NO_BOUND)]))


def test_slack_row_violation_is_the_definition():
    """Largest violation, per row divided by its scale, of the rows widened by the
    tightening and of s >= 0 folded into the rows the slacks enter; 0 when all hold."""
    rng = np.random.default_rng(1)
    for _ in range(30):
        Az, lo, hi, S_rows = slack_case(rng)
        k, m, n_s = Az.shape[0], Az.shape[1], S_rows.shape[1]
        x = rng.normal(size=(k, 3 + n_s))
        tight, scale = 1e-3, rng.uniform(0.5, 2.0, m)
        out = np.empty(k)
        _slack_row_violation(Az, lo, hi, S_rows, x, tight, scale, out)
        z, s = x[:, :3], x[:, 3:]
        rows = np.einsum("kmc,kc->km", Az, z) + s @ S_rows.T
        below, above = lo - tight * scale - rows, rows - hi - tight * scale
        negative = np.maximum(-s, 0.0) @ np.abs(S_rows).T
        expected = (np.maximum.reduce([below, above, negative, np.zeros_like(rows)]) / scale).max(axis=1)
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
    inside = np.zeros((1, 4))  # z = 0, s = 0 inside 0 in [-1, 1]
    out = np.empty(1)
    _slack_row_violation(np.ones((1, 1, 3)), -np.ones((1, 1)), np.ones((1, 1)), np.ones((1, 1)), inside, 0.0,
                         np.ones(1), out)
    assert out[0] == 0.0
