"""The batched shield's slack rungs: their QP rows and their acceptance check, formed by
compiled loops, against the definitions written as array expressions (SlackQP's docstring:
``l <= A z + S s <= u``, ``s >= 0``)."""
import numpy as np

from stlcbf_gym.core.rungs import _slack_row_violation, _slack_rung, _with_slacks
from stlcbf_gym.shield.active_set import SOLVED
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


def test_slack_rungs_from_each_robots_last_set_give_the_answer_from_the_slack_bounds():
    """The shield's slack rungs start from each robot's active set of its last solve of
    that QP (its fallback the slacks' bounds, as the single filter starts). On the
    randomised station, nominal, rung 2's answers of a step taken from those sets are the
    ones solved afresh from the slacks' bounds (to rounding), and that step's iterations
    are fewer; solved again from the sets the step left, no iteration is needed. The
    emergency rung likewise, on robots put inside an obstacle."""
    from stlcbf_gym import CONFIG_DIR
    from stlcbf_gym.envs.vector import StationVectorEnv

    n = 256
    venv = StationVectorEnv(n, CONFIG_DIR / "train_station_random.yaml", shield="adaptive")
    venv.reset(seed=0)
    shield = venv.filter
    relaxed = shield.template.qp_stl_relaxed
    hard = shield.rows.speed.start
    had_start = np.zeros(n, dtype=bool)
    for _ in range(400):
        had_start = np.any(shield.rungs.slack_start[relaxed] >= 0, axis=1)
        report = venv.step(np.zeros((n, 3)))[4]["safety_filter"]
        warm = np.nonzero((report["ladder"] == 2) & ~report["escaping"] & had_start)[0]
        if warm.size >= 3:
            break
    assert warm.size >= 3, "no robot stayed on rung 2 for two steps"
    u_ref, iterations = report["u_ref"], report["solver_iterations"][warm]
    for from_sets in (False, True):
        if not from_sets:
            shield.rungs.slack_start[relaxed][warm] = -1
        u, status, its = np.zeros((n, 3)), np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.int64)
        failed = np.ones(len(warm), dtype=bool)
        _slack_rung(shield.rungs.rows_args(shield.params.tightening), warm, np.ascontiguousarray(u_ref), hard, False,
                    shield.rungs.slack_args(relaxed),
                    shield.params.feasibility_tol, u, status, its, failed)
        assert not failed.any()
        np.testing.assert_allclose(u[warm], report["u_safe"][warm], rtol=0, atol=1e-9)
        if from_sets:
            assert np.all(its[warm] == 0)
        else:
            assert iterations.sum() < its[warm].sum()

    emergency = shield.template.qp_emergency
    state, t = venv.state.copy(), venv.time
    pos, _, radii = venv.world.obstacles(t)
    some = np.arange(0, n, 50)
    state[some, :2] = pos[some, 0] + 0.5 * radii[some, 0, None] * np.array([1.0, 0.0])  # half way out from a centre
    shield.rungs.slack_start[emergency][:] = -1
    answers = []
    for _ in range(2):
        u, report = shield(state, t, np.zeros((n, 3)), np.zeros_like(venv._activated))
        assert np.all(report["ladder"][some] == 3) and np.all(report["solver_status"][some] == SOLVED)
        answers.append((u[some], report["solver_iterations"][some]))
    # rad/s: the rounding of two paths to one minimiser, through the heavy slack weights
    np.testing.assert_allclose(answers[1][0], answers[0][0], rtol=0, atol=1e-9)
    assert np.all(answers[0][1] > 0) and np.all(answers[1][1] == 0)
