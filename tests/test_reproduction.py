"""The paper's results, reproduced as tests (the same runs as `make reproduce`).

Everything is judged from the recorded trajectory by the evaluation's independent
metrics (STL monitor, recomputed clearances and zone limits), not by the barrier.
"""
import numpy as np
import pytest

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.evaluation import episode_metrics, run_episode


def nominal(obs):
    return np.zeros(3, dtype=np.float32)


def evaluate(config: str, mode: str):
    env = ShieldWrapper(StationEnv(load_scenario(CONFIG_DIR / config)), mode=mode)
    record = run_episode(env, nominal, seed=0)
    return record, episode_metrics(record, env.unwrapped)


@pytest.fixture(scope="module")
def station_adaptive():
    return evaluate("train_station.yaml", "adaptive")


def test_train_station_adaptive_satisfies_every_task_in_its_window(station_adaptive):
    _, m = station_adaptive
    assert m["satisfied"] and m["robustness"] > 0.0
    assert len(m["tasks"]) == 4
    for task in m["tasks"]:
        a, b = task["window"]
        assert task["satisfied_at"] is not None and a <= task["satisfied_at"] <= b, task
        assert task["duration"] > 0.0
    # the phases follow the activation rule of METHOD.md §3
    acts = [t["activated_at"] for t in m["tasks"]]
    sats = [t["satisfied_at"] for t in m["tasks"]]
    assert acts[0] == 0.0
    for k in range(1, 4):
        assert acts[k] == pytest.approx(max(sats[k - 1], m["tasks"][k]["window"][0]))
    assert m["total_time"] == pytest.approx(sum(t["duration"] for t in m["tasks"]))
    assert m["total_time"] < 50.0  # well below the 60 s the formula allows


def test_train_station_adaptive_is_safe_at_every_step(station_adaptive):
    record, m = station_adaptive
    active = np.isfinite(record.b)
    assert active.any() and np.all(record.b[active] > 0.0)
    assert not m["speed_violation"] and m["max_speed_ratio"] <= 1.0
    assert not m["collision"] and m["min_clearance"] > 0.0
    assert np.all(np.isfinite(record.states))


def test_example1_fixed_fails_and_adaptive_succeeds():
    _, fixed = evaluate("example1.yaml", "fixed")
    _, adaptive = evaluate("example1.yaml", "adaptive")
    # Fixed (t* = 10 s): the QP turns infeasible in the slow stretch and the window is missed.
    assert not fixed["satisfied"] and fixed["tasks"][0]["satisfied_at"] is None
    assert fixed["first_fallback_at"] is not None and fixed["ladder_counts"]["2"] > 0
    assert adaptive["satisfied"] and adaptive["tasks"][0]["satisfied_at"] <= 10.0
    for m in (fixed, adaptive):  # the hard constraints hold either way
        assert not m["speed_violation"] and not m["collision"]


def test_example2_fixed_fails_and_adaptive_succeeds():
    _, fixed = evaluate("example2.yaml", "fixed")
    _, adaptive = evaluate("example2.yaml", "adaptive")
    assert not fixed["satisfied"] and fixed["first_fallback_at"] is not None
    assert adaptive["satisfied"]
    for m in (fixed, adaptive):
        assert not m["speed_violation"] and not m["collision"]
