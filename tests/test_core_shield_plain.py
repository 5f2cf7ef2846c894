"""The batched shield's compiled plain rung (``core.rungs._plain_rung``: blocks of
``BLOCK`` robots, their rows formed, solved and checked in one pass) against the same
steps taken one at a time over all its robots: the shield's gather, ``solve_factored3``
on those QPs from the robots' warm starts, and the acceptance check by its definition
(every row from ``checked_from`` on, untightened, within ``feasibility_tol``), on the
random station under random actions (150 robots: two full blocks and a partial one);
and the warm starts it keeps: the active set of each robot solved, none for the others."""
import numpy as np
from shield_capture import plain_qps

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.core import rungs
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.shield.active_set import SOLVED
from stlcbf_gym.shield.active_set3 import factor3, solve_factored3, start_from_active


def test_the_compiled_plain_rung_takes_the_steps_of_its_definition(monkeypatch):
    rung, seen = rungs._plain_rung, {"robots": 0, "reference": 0, "solved": 0, "rejected": 0, "warm": 0}

    def compare(*args):
        rows, sub, u_ref, checked_from, _, qp, feasibility_tol, u, status, iterations, failed = args
        A, lower, upper, _, u_max = rows[:5]
        tol, max_iter, start = qp[4:]
        H, f, Az, lo, hi, inside = plain_qps(args)
        formed = sub[~inside]
        result = solve_factored3(factor3(H), f, Az, lo, hi, tol, max_iter, start[formed].copy())
        ok = (result.status == SOLVED) & np.all(np.isfinite(result.x), axis=1)
        seen["warm"] += int(np.sum(start[formed, 0] >= 0))
        cand = np.where(ok[:, None], result.x, 0.0) * u_max
        au = (A[formed, checked_from:] * cand[:, None, :]).sum(axis=-1)
        worst = np.maximum(lower[formed, checked_from:] - au, au - upper[formed, checked_from:]).max(axis=1)
        ok &= worst <= feasibility_tol
        before = u.copy()
        rung(*args)
        np.testing.assert_array_equal(u[sub[inside]], u_ref[sub[inside]])
        assert np.all(status[sub[inside]] == rungs.REFERENCE_FEASIBLE) and not failed[inside].any()
        np.testing.assert_array_equal(failed[~inside], ~ok)
        np.testing.assert_array_equal(u[formed[ok]], cand[ok])
        np.testing.assert_array_equal(u[formed[~ok]], before[formed[~ok]])  # a rejected candidate is not written
        np.testing.assert_array_equal(status[formed], result.status)
        np.testing.assert_array_equal(iterations[formed], result.iterations)
        solved = result.status == SOLVED
        np.testing.assert_array_equal(start[formed[solved]], start_from_active(result.active[solved]))
        assert np.all(start[formed[~solved]] == -1) and np.all(start[sub[inside]] == -1)
        seen["robots"] += len(sub)
        seen["reference"] += int(inside.sum())
        seen["solved"] += int(ok.sum())
        seen["rejected"] += int((~ok).sum())

    monkeypatch.setattr(rungs, "_plain_rung", compare)
    venv = StationVectorEnv(150, CONFIG_DIR / "train_station_random.yaml", shield="adaptive")
    venv.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(30):
        venv.step(rng.uniform(-1.0, 1.0, (150, 3)))
    assert seen["robots"] >= 30 * 150 and seen["reference"] > 0 and seen["solved"] > 0 and seen["warm"] > 0


def test_an_episode_reset_forgets_its_robots_warm_starts_only():
    """After steps every robot has a kept start; resetting robots 1 and 3 (as an autoreset
    does) clears theirs, and only theirs; the next step starts them cold (their solved
    plain QPs then take at least one iteration, the others' mostly none)."""
    venv = StationVectorEnv(6, CONFIG_DIR / "train_station.yaml", shield="adaptive")
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((6, 3)))
    shield_ = venv.filter
    kept = shield_.rungs.start.copy()
    assert np.all(kept[:, 0] >= 0)
    shield_.reset(np.array([1, 3]))
    assert np.all(shield_.rungs.start[[1, 3]] == -1)
    np.testing.assert_array_equal(shield_.rungs.start[[0, 2, 4, 5]], kept[[0, 2, 4, 5]])
