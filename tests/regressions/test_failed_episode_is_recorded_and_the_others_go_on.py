"""An episode whose reset fails (random placement finds no free spot for an obstacle)
is recorded in summary.json with its error, the other episodes run, and the exit
status is non-zero with the count printed; with a worker pool as well (no
``BrokenProcessPool``). Which seeds fail is found independently, by resetting the env."""
import json

import pytest
import yaml

from stlcbf_gym import StationEnv, load_scenario
from stlcbf_gym.cli import evaluate


# Two discs of radius 0.3-0.9 m in a 1 m x 1 m box, far from the places: whether the
# second one fits depends on the first one's draw.
CROWDED = {
    "name": "crowded_box", "dt": 0.05, "horizon": 2.0,
    "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
    "robot": {"start_place": "start"},
    "places": {"start": [2.0, 5.0], "goal": [7.0, 5.0]},
    "formula": "F[0,2](dist(goal) <= 0.2)",
    "zones": {"default_limit": 1.5},
    "obstacles": {"placement": "random", "random": {
        "region": {"x": [15.0, 16.0], "y": [7.0, 8.0]}, "n_static": 2, "n_moving": 0,
        "radius": [0.3, 0.9], "clearance": 0.0}},
}
SEEDS = range(8)


@pytest.mark.parametrize("workers", [1, 2])
def test_failed_resets_are_recorded_and_counted(tmp_path, capsys, workers):
    config = tmp_path / "crowded.yaml"
    config.write_text(yaml.safe_dump(CROWDED))
    env = StationEnv(load_scenario(config))
    fails = set()
    for seed in SEEDS:
        try:
            env.reset(seed=seed)
        except RuntimeError:
            fails.add(seed)
    assert 0 < len(fails) < len(SEEDS), "the scenario must fail some seeds and not others"

    out = tmp_path / "run"
    status = evaluate.main(["--config", str(config), "--controller", "zero", "--no-shield", "--no-progress",
                            "--episodes", str(len(SEEDS)), "--workers", str(workers), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 1
    assert f"{len(fails)} of {len(SEEDS)} episode(s) failed" in err
    summary = json.loads((out / "summary.json").read_text())
    assert [f["seed"] for f in summary["failed_episodes"]] == sorted(fails)
    assert all("no free spot" in f["error"] for f in summary["failed_episodes"])
    assert summary["seeds"] == [s for s in SEEDS if s not in fails]
    assert summary["episodes"] == len(SEEDS) - len(fails) == len(summary["per_episode"])
    assert "partial" not in summary
