"""Per-task reports belong to their own tasks: the train station with its first two tasks
swapped, and a ``U`` task beside an ``F`` task. Each task is reported once, by name, in
written order, in ``info["tasks"]``, the evaluation's metrics, summary.json and Table I,
with the values that the definition gives on the logged trajectory."""
import json

import gymnasium as gym
import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.evaluation import episode_metrics, format_table_one, run_episode, summarize, write_json
from task_reports_reference import assert_rows_match, expected, text

STATION = yaml.safe_load((CONFIG_DIR / "train_station.yaml").read_text())


def reach(place):
    return [(place, "<=", 0.2, False)]


SWAPPED = [{"kind": "F", "a": 10.0, "b": 40.0, "psi": reach("platform_1")},
           {"kind": "F", "a": 0.0, "b": 10.0, "psi": reach("home_pose")},
           {"kind": "F", "a": 40.0, "b": 50.0, "psi": reach("corridor")},
           {"kind": "F", "a": 50.0, "b": 60.0, "psi": reach("charge_pose")}]
UNTIL_AND_F = [{"kind": "U", "a": 0.0, "b": 10.0, "left": [("corridor", ">=", 1.0, False)], "right": reach("home_pose")},
               {"kind": "F", "a": 10.0, "b": 40.0, "psi": reach("platform_1")}]


class LastInfo(gym.Wrapper):
    def step(self, action):
        out = self.env.step(action)
        self.info = out[4]
        return out


def run(tasks, tmp_path):
    env = LastInfo(ShieldWrapper(StationEnv({**STATION, "formula": text(tasks)}), mode="adaptive"))
    record = run_episode(env, lambda obs: np.zeros(3, dtype=np.float32), seed=0)
    metrics = episode_metrics(record, env.unwrapped)
    write_json(summarize([metrics], "station", "nominal", "adaptive", record.filter_time), tmp_path / "summary.json")
    summary = json.loads((tmp_path / "summary.json").read_text())
    places = {k: np.asarray(v, dtype=float) for k, v in STATION["places"].items()}
    return env.info, record, metrics, summary, expected(tasks, record.times, record.states[:, :2], places)


@pytest.fixture(scope="module")
def swapped(tmp_path_factory):
    return run(SWAPPED, tmp_path_factory.mktemp("swapped"))


@pytest.fixture(scope="module")
def until_and_f(tmp_path_factory):
    return run(UNTIL_AND_F, tmp_path_factory.mktemp("until"))


def test_swapped_station_tasks_keep_their_names_windows_and_times(swapped):
    info, record, metrics, summary, ref = swapped
    for rows in (info["tasks"], metrics["tasks"], summary["per_episode"][0]["tasks"]):
        assert_rows_match(rows, ref["rows"])
        assert [r["window"] for r in rows] == [[10.0, 40.0], [0.0, 10.0], [40.0, 50.0], [50.0, 60.0]]
        phi_1, phi_2 = rows[0], rows[1]
        assert "platform_1" in phi_1["formula"] and "home_pose" in phi_2["formula"]
        # home first (earliest deadline), activated at 0; platform_1 at the later of that and 10 s
        assert phi_2["activated_at"] == 0.0 and phi_2["satisfied_at"] < 10.0
        assert phi_1["activated_at"] == pytest.approx(max(phi_2["satisfied_at"], 10.0))
        assert all(r["duration"] > 0.0 for r in rows)
    assert metrics["total_time"] == pytest.approx(sum(r["duration"] for r in ref["rows"].values()))
    assert summary["mean_total_time"] == pytest.approx(metrics["total_time"])
    table = format_table_one(metrics, STATION["horizon"]).splitlines()
    assert table[0].split() == ["phi_1", "phi_2", "phi_3", "phi_4", "total"]
    assert table[1].split()[2:] == ["[10,40]", "[0,10]", "[40,50]", "[50,60]"]
    assert info["mission_satisfied"] == metrics["satisfied"] == (ref["robustness"] > 0.0)


def test_until_beside_an_eventually_reports_both_and_totals_both(until_and_f):
    info, record, metrics, summary, ref = until_and_f
    for rows in (info["tasks"], metrics["tasks"], summary["per_episode"][0]["tasks"]):
        assert_rows_match(rows, ref["rows"])
        until, eventually = rows
        assert (until["kind"], until["window"], eventually["kind"], eventually["window"]) == \
            ("U", [0.0, 10.0], "F", [10.0, 40.0])
        assert until["right_met_at"] < 10.0 and until["left_held"]
        assert until["duration"] == until["right_met_at"] - until["activated_at"]
        assert eventually["satisfied_at"] > 10.0
    # the total is the sum of both phases, not the F task's satisfaction time
    total = ref["rows"]["phi_1"]["duration"] + ref["rows"]["phi_2"]["duration"]
    assert metrics["total_time"] == pytest.approx(total)
    assert ref["rows"]["phi_2"]["satisfied_at"] != pytest.approx(total)
    table = format_table_one(metrics, STATION["horizon"]).splitlines()
    assert table[0].split() == ["phi_1", "phi_2", "total"]
    assert table[5].split()[-1] == f"{total:.2f}"
