"""``G`` tasks appear in ``info["tasks"]``, summary.json and Table I, with whether they held
over their window and their minimum robustness there."""
import json

import gymnasium as gym
import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.evaluation import episode_metrics, format_table_one, run_episode, summarize, write_json

STATION = yaml.safe_load((CONFIG_DIR / "train_station.yaml").read_text())
PLACES = {k: np.asarray(v, dtype=float) for k, v in STATION["places"].items()}


class LastInfo(gym.Wrapper):
    def step(self, action):
        out = self.env.step(action)
        self.info = out[4]
        return out


def run(formula, tmp_path):
    env = LastInfo(ShieldWrapper(StationEnv({**STATION, "formula": formula}), mode="adaptive"))
    record = run_episode(env, lambda obs: np.zeros(3, dtype=np.float32), seed=0)
    metrics = episode_metrics(record, env.unwrapped)
    write_json(summarize([metrics], "station", "nominal", "adaptive", record.filter_time), tmp_path / "summary.json")
    summary = json.loads((tmp_path / "summary.json").read_text())
    return env.info, record, metrics, summary


def g_rows(info, metrics, summary):
    return [rows[1] for rows in (info["tasks"], metrics["tasks"], summary["per_episode"][0]["tasks"])]


def test_a_g_task_that_held(tmp_path):
    info, record, metrics, summary = run("F[0,10](dist(home_pose) <= 0.2) & G[0,20](dist(corridor) >= 1)", tmp_path)
    window = record.times <= 20.0 + 1e-9
    lowest = float(np.min(np.linalg.norm(record.states[window, :2] - PLACES["corridor"], axis=1) - 1.0))
    assert lowest > 0.0
    for row in g_rows(info, metrics, summary):
        assert (row["name"], row["kind"], row["window"]) == ("phi_2", "G", [0.0, 20.0])
        assert row["held"] is True and row["satisfied"] is True
        assert row["min_robustness"] == pytest.approx(lowest, abs=1e-12)
    table = format_table_one(metrics, STATION["horizon"]).splitlines()
    assert table[0].split() == ["phi_1", "phi_2", "total"]
    held = next(line for line in table if line.startswith("held"))
    assert held.split()[-2:] == ["-", "yes"]
    low = next(line for line in table if line.startswith("min robustness"))
    assert low.split()[-1] == f"{lowest:.2f}"


def test_a_g_task_broken_at_the_start(tmp_path):
    # the robot starts on charge_pose: dist = 0, so the G's robustness at t = 0 is 0 - 0.5
    info, record, metrics, summary = run("G[0,5](dist(charge_pose) >= 0.5) & F[0,10](dist(home_pose) <= 0.2)",
                                         tmp_path)
    assert np.array_equal(record.states[0, :2], PLACES["charge_pose"])
    rows = [rows[0] for rows in (info["tasks"], metrics["tasks"], summary["per_episode"][0]["tasks"])]
    for row in rows:
        assert (row["name"], row["kind"], row["window"]) == ("phi_1", "G", [0.0, 5.0])
        assert row["held"] is False and row["satisfied"] is False
        assert row["min_robustness"] == -0.5
    assert info["mission_failed"] and not info["mission_satisfied"] and not metrics["satisfied"]
    held = next(line for line in format_table_one(metrics, STATION["horizon"]).splitlines() if line.startswith("held"))
    assert held.split()[-2:] == ["no", "-"]
