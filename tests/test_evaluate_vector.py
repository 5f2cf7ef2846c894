"""``agents/evaluate.py --num-envs N``: the vector engine gives the single path's episodes.

The reference is the single path (one ``ShieldWrapper(StationEnv)`` per episode) with
``filter.solver: exact``, the vector env's solver. Per seed, the recorded trajectories
and filter reports agree to 1e-9 and the counts exactly, on the random and the fixed
station, for the nominal and random controllers, shielded and not. Short missions at
dt = 0.05 s keep it fast; more seeds than sub-envs, so sub-envs take new seeds as their
episodes end.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, Scenario, ShieldWrapper, StationEnv
from stlcbf_gym.cli import evaluate
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.evaluation import RandomBatchPolicy, run_batched, run_episode, zero_policy


SHORT = "F[0,6](dist(home_pose) <= 0.2) & F[3,10](dist(platform_1) <= 0.2)"


def config(name: str, solver: str = "exact") -> dict:
    data = yaml.safe_load((CONFIG_DIR / name).read_text())
    data.setdefault("filter", {})["solver"] = solver
    data["dt"], data["formula"], data["horizon"] = 0.05, SHORT, 10.0
    return data


def close(a, b, path="") -> None:
    """Equal JSON values: floats to 1e-9 (absolute), everything else exactly."""
    if isinstance(a, float) and isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=0, abs=1e-9), path
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for key in a:
            close(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            close(x, y, f"{path}[{i}]")
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


@pytest.mark.parametrize("name, shield, controller", [
    ("train_station_random.yaml", "adaptive", "random"),
    ("train_station_random.yaml", None, "random"),
    ("train_station.yaml", "fixed", "zero"),
])
def test_batched_records_follow_the_single_path(name, shield, controller):
    scenario = Scenario.from_dict(config(name), source=name)
    seeds = [11, 12, 13, 14, 15]
    venv = StationVectorEnv(3, scenario, shield=shield)
    policy = RandomBatchPolicy(3, venv.n_steps) if controller == "random" else zero_policy(3)
    records = dict(run_batched(venv, policy, seeds))
    assert sorted(records) == seeds
    env = StationEnv(scenario)
    env = ShieldWrapper(env, mode=shield, timing=False) if shield else env
    for seed in seeds:
        rng = np.random.default_rng(seed)
        act = (lambda obs: rng.uniform(-1.0, 1.0, size=3).astype(np.float32)) if controller == "random" \
            else (lambda obs: np.zeros(3, dtype=np.float32))
        ref, got = run_episode(env, act, seed), records[seed]
        assert got.mode == ref.mode and len(got.speed) == len(ref.speed)
        np.testing.assert_array_equal(got.times, ref.times)
        for key in ("states", "speed", "v_max_filter", "b", "intervention", "cost"):
            np.testing.assert_allclose(getattr(got, key), getattr(ref, key), rtol=0, atol=1e-9, err_msg=key)
        np.testing.assert_array_equal(got.ladder, ref.ladder)
        np.testing.assert_array_equal(got.intervened, ref.intervened)
        assert np.isnan(got.filter_time).all()  # the vector shield keeps no wall-clock times
        close(got.tasks, ref.tasks)


def evaluate_run(tmp_path, name, controller, shield, num_envs, workers=1, episodes=5, tag="", extra=()):
    path = tmp_path / f"{Path(name).stem}.yaml"
    path.write_text(yaml.safe_dump(config(name)))
    out = tmp_path / f"run_{controller}_{shield}_{num_envs}_{workers}{tag}"
    argv = ["--config", str(path), "--controller", controller, "--episodes", str(episodes), "--seed-start", "3",
            "--workers", str(workers), "--num-envs", str(num_envs), "--no-progress", "--out", str(out), *extra]
    assert evaluate.main(argv + ([] if shield else ["--no-shield"])) == 0
    return json.loads((out / "summary.json").read_text())


def episodes_without_timing(summary: dict) -> list[dict]:
    return [{k: v for k, v in e.items() if k != "filter_time_us"} for e in summary["per_episode"]]


@pytest.mark.parametrize("name, controller, shield", [
    ("train_station_random.yaml", "nominal", True),
    ("train_station_random.yaml", "random", False),
    ("train_station.yaml", "random", True),
])
def test_vector_engine_gives_the_single_paths_metrics(tmp_path, name, controller, shield):
    single = evaluate_run(tmp_path, name, controller, shield, num_envs=1)
    vector = evaluate_run(tmp_path, name, controller, shield, num_envs=3)
    assert (single["engine"], vector["engine"]) == ("single", "vector")
    assert (single["solver"], vector["solver"]) == (("exact", "exact") if shield else (None, None))
    assert vector["num_envs"] == 3 and vector["seeds"] == single["seeds"] == [3, 4, 5, 6, 7]
    close(episodes_without_timing(vector), episodes_without_timing(single))
    for key in ("satisfaction_rate", "collision_rate", "speed_violation_rate", "ladder_counts", "steps"):
        assert vector[key] == single[key], key
    assert vector["filter_time_us"] == {"median": None, "p99": None}  # not measured, not a false 0


def test_vector_results_do_not_depend_on_the_worker_count(tmp_path):
    one = evaluate_run(tmp_path, "train_station_random.yaml", "random", True, num_envs=2, workers=1, episodes=4)
    two = evaluate_run(tmp_path, "train_station_random.yaml", "random", True, num_envs=2, workers=2, episodes=4)
    assert episodes_without_timing(one) == episodes_without_timing(two)  # exactly: each seed on its own


def test_failed_resets_in_a_batch_are_recorded_and_the_others_go_on(tmp_path, capsys):
    # Two discs of radius 0.3-0.9 m in a 1 m x 1 m box: whether the second one fits depends on the first's draw.
    crowded = {
        "name": "crowded_box", "dt": 0.05, "horizon": 2.0, "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
        "robot": {"start_place": "start"}, "places": {"start": [2.0, 5.0], "goal": [7.0, 5.0]},
        "formula": "F[0,2](dist(goal) <= 0.2)", "zones": {"default_limit": 1.5},
        "obstacles": {"placement": "random", "random": {
            "region": {"x": [15.0, 16.0], "y": [7.0, 8.0]}, "n_static": 2, "n_moving": 0,
            "radius": [0.3, 0.9], "clearance": 0.0}},
    }
    path = tmp_path / "crowded.yaml"
    path.write_text(yaml.safe_dump(crowded))
    env = StationEnv(path)
    fails = set()
    for seed in range(8):
        try:
            env.reset(seed=seed)
        except RuntimeError:
            fails.add(seed)
    assert 0 < len(fails) < 8
    out = tmp_path / "run"
    status = evaluate.main(["--config", str(path), "--controller", "zero", "--episodes", "8", "--workers", "1",
                            "--num-envs", "3", "--no-progress", "--out", str(out)])
    assert status == 1
    assert f"{len(fails)} of 8 episode(s) failed" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert [f["seed"] for f in summary["failed_episodes"]] == sorted(fails)
    assert summary["seeds"] == [s for s in range(8) if s not in fails]


def columns(line: str) -> dict:
    """The cells of one --compare line by column name (fixed widths, one space apart)."""
    cells, start = {}, evaluate.SCENARIO_WIDTH + 1
    for name, width in evaluate.COLUMNS:
        cells[name] = line[start:start + width].strip()
        start += width + 1
    return cells


def test_compare_shows_engine_and_solver(tmp_path, capsys):
    summary = evaluate_run(tmp_path, "train_station.yaml", "nominal", True, num_envs=2, episodes=2)
    path = tmp_path / "vector.json"
    path.write_text(json.dumps(summary))
    old = tmp_path / "old.json"  # a summary from before engines were recorded
    old.write_text(json.dumps({k: v for k, v in summary.items() if k not in ("engine", "solver")}))
    capsys.readouterr()
    assert evaluate.main(["--compare", str(path), str(old)]) == 0
    header, new_row, old_row = (columns(line) for line in capsys.readouterr().out.splitlines()[:3])
    assert (header["engine"], header["solver"]) == ("engine", "solver")
    assert (new_row["engine"], new_row["solver"]) == ("vector", "exact")
    assert (old_row["engine"], old_row["solver"]) == ("-", "-")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(summary, engine="warp")))
    assert evaluate.main(["--compare", str(bad)]) == 2
    assert "engine" in capsys.readouterr().err


def test_num_envs_out_of_range_is_named(capsys):
    with pytest.raises(SystemExit):
        evaluate.parse_args(["--config", "x.yaml", "--num-envs", "0"])
    assert "--num-envs must lie in [1," in capsys.readouterr().err


def test_shield_device_torch_gives_the_numpy_episodes_and_is_recorded(tmp_path):
    """``--shield-device cpu`` solves the vector shield's plain QPs with torch: the same
    episodes as the compiled numpy kernel (to 1e-9), and the summary says which."""
    numpy_run = evaluate_run(tmp_path, "train_station_random.yaml", "random", True, num_envs=3, tag="numpy")
    torch_run = evaluate_run(tmp_path, "train_station_random.yaml", "random", True, num_envs=3, tag="torch",
                             extra=["--shield-device", "cpu"])
    single = evaluate_run(tmp_path, "train_station_random.yaml", "random", True, num_envs=1, episodes=1)
    assert (numpy_run["shield_device"], torch_run["shield_device"], single["shield_device"]) == ("numpy", "cpu", None)
    close(episodes_without_timing(torch_run), episodes_without_timing(numpy_run))
    assert torch_run["ladder_counts"] == numpy_run["ladder_counts"]


@pytest.mark.parametrize("argv, message", [
    (["--num-envs", "1", "--shield-device", "cpu"], "--shield-device cpu is the vector shield's"),
    (["--num-envs", "4", "--no-shield", "--controller", "random", "--shield-device", "cpu"], "with --no-shield"),
    (["--num-envs", "4", "--shield-device", "gpu"], "invalid choice: 'gpu'"),
])
def test_bad_shield_device_is_named(capsys, argv, message):
    with pytest.raises(SystemExit):
        evaluate.parse_args(["--config", "x.yaml", *argv])
    assert message in capsys.readouterr().err


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="a CUDA device is present")
def test_shield_device_cuda_without_a_gpu_is_refused(capsys):
    with pytest.raises(SystemExit):
        evaluate.parse_args(["--config", "x.yaml", "--num-envs", "4", "--shield-device", "cuda"])
    assert "--shield-device cuda needs a CUDA GPU" in capsys.readouterr().err
