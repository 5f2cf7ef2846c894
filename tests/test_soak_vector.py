"""``benchmarks/soak.py --num-envs N``: the vector env gives the single path's episode records.

The reference is the single path with the exact solver (``--solver exact``), the vector
env's. Every policy of the round-robin acts on its own sub-env; the records agree per
seed (counts exactly, minima and ratios to 1e-9); a vector journal resumes with another
``--num-envs`` to the same records, bit for bit, and is refused by the single engine.
Tiny, coarse episodes (an 18 s mission at dt = 0.2 s) keep this fast.
"""
import math

import numpy as np
import pytest

from stlcbf_gym import stress
from stlcbf_gym.cli import soak as soak_cli

ARGS = dict(dt=0.2, horizon_scale=0.3, seed_start=4_000_000)
EPISODES = 10  # every default policy twice


def same_record(got: dict, ref: dict) -> None:
    assert got.keys() == ref.keys()
    for key, value in ref.items():
        if isinstance(value, float):
            assert got[key] == pytest.approx(value, rel=0, abs=1e-9) or (math.isinf(value) and got[key] == value), key
        else:
            assert got[key] == value, key


@pytest.fixture(scope="module")
def vector():
    return stress.soak(EPISODES, workers=1, num_envs=3, **ARGS)


def test_vector_records_equal_the_single_path_with_the_exact_solver(vector):
    single = stress.soak(EPISODES, workers=1, solver="exact", **ARGS)
    assert [r["seed"] for r in vector["episode_results"]] == [r["seed"] for r in single["episode_results"]]
    assert {r["policy"] for r in vector["episode_results"]} == set(stress.DEFAULT_POLICIES)
    for got, ref in zip(vector["episode_results"], single["episode_results"]):
        same_record(got, ref)
    assert vector["exceptions"] == 0 and sum(vector["ladder_counts"].values()) == vector["steps"]


def test_vector_journal_resumes_with_another_num_envs(tmp_path, vector):
    journal = tmp_path / "soak.jsonl"
    first = stress.soak(4, workers=1, num_envs=4, journal=journal, **ARGS)
    assert first["episodes"] == 4
    resumed = stress.soak(EPISODES, workers=2, num_envs=2, journal=journal, **ARGS)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("run", "run_elapsed_s")} for r in rs]  # noqa: E731
    assert strip(resumed["episode_results"]) == vector["episode_results"]  # bit for bit
    with pytest.raises(ValueError, match="written with settings.*use a new journal file"):
        stress.soak(EPISODES, workers=1, journal=journal, solver="exact", **ARGS)  # the single engine


def test_replay_on_the_vector_engine_finds_identical_episodes(vector):
    assert stress.replay(vector["episode_results"], 5, dt=ARGS["dt"], horizon_scale=ARGS["horizon_scale"],
                       num_envs=2) == []
    changed = [dict(r) for r in vector["episode_results"]]
    changed[0]["min_clearance"] += 1e-12  # exact comparison: any change is caught
    assert changed[0]["seed"] in stress.replay(changed, EPISODES, dt=ARGS["dt"], horizon_scale=ARGS["horizon_scale"],
                                             num_envs=4)


def test_counts_rows_are_independent_and_follow_the_coverage_rule():
    """Hand-derived: row 0's b < 0 steps follow a rung-2 step (covered until b >= 0 on rung
    0/1); row 1's do not; b = inf (no active task) counts in neither."""
    scenario = stress.randomised_station(0.2, 0.3)
    counts = stress.Counts(2, scenario)
    m, L = scenario.map, scenario.robot.body_radius
    xy = np.array([[m.x.low + L + 0.5, 5.0], [10.0, m.y.high - L - 0.25]])
    steps = [([0, 0], [1.0, -1.0]), ([2, 0], [-1.0, 1.0]), ([0, 0], [-0.5, -1.0]), ([0, 1], [np.inf, np.inf])]
    for ladder, b in steps:
        counts.step(np.array(ladder), np.array(b), np.array([False, True]), np.array([False, False]),
                    np.array([2.0, 0.5]), xy, np.array([1.0, 0.0]), np.array([0.5, 0.3]), np.array([False, True]))
    row0, row1 = counts.result(0, "random", 1, True, None), counts.result(1, "ram", 2, False, None)
    assert (row0["negative_b_steps"], row0["uncovered_negative_b_steps"]) == (2, 0)
    assert (row1["negative_b_steps"], row1["uncovered_negative_b_steps"]) == (2, 2)
    assert row0["ladder_counts"] == [3, 0, 1, 0] and row1["ladder_counts"] == [3, 1, 0, 0]
    assert (row0["collisions"], row1["collisions"], row0["solver_faults"], row1["solver_faults"]) == (0, 4, 0, 4)
    assert row0["min_b"] == -1.0 and row1["min_b"] == -1.0
    assert row0["min_wall_clearance"] == pytest.approx(0.5) and row1["min_wall_clearance"] == pytest.approx(0.25)
    assert row0["max_speed_ratio"] == 0.5 and row1["max_speed_ratio"] == 0.0  # no limit where v_max_here is 0
    counts.start(np.array([1]))
    assert counts.result(1, "ram", 3, False, None)["steps"] == 0 and counts.result(0, "random", 1, True, None) == row0


@pytest.mark.parametrize("argv, message", [
    (["--num-envs", "0"], "--num-envs must lie in [1,"),
    (["--num-envs", "4", "--solver", "osqp"], "--solver osqp needs --num-envs 1"),
])
def test_cli_refuses_bad_engine_arguments(capsys, argv, message):
    with pytest.raises(SystemExit):
        soak_cli.main(["--episodes", "1"] + argv)
    assert message in capsys.readouterr().err


def test_solver_of_names_the_argument():
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        stress.solver_of(0, None)
    with pytest.raises(ValueError, match="solver must be 'osqp' or 'exact'"):
        stress.solver_of(1, "qp")
    assert (stress.solver_of(1, None), stress.solver_of(8, None), stress.solver_of(1, "exact")) == ("osqp", "exact", "exact")
