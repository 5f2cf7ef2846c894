"""``stlcbf_gym.sweep``'s config: every bad key or value is one error naming it (no Ray needed)."""
import sys
from pathlib import Path

import pytest

from stlcbf_gym.sweep import SweepError, build_scenario, load_sweep

ROOT = Path(__file__).resolve().parent.parent


def _write(tmp_path, search: str, extra: str = "") -> str:
    path = tmp_path / "sweep.yaml"
    path.write_text(f"name: s\nscenario: {ROOT / 'configs' / 'example1.yaml'}\n{extra}search:\n{search}")
    return str(path)


def test_the_shipped_sweep_loads_and_applies_its_parameters():
    config, settings = load_sweep(ROOT / "configs" / "sweep.yaml")
    assert set(config.search) == {"filter.P_i", "filter.b0", "dt"}
    scenario = build_scenario(settings, {"filter.P_i": 0.8, "filter.b0": 0.3, "dt": 0.02})
    assert (scenario.filter.P_i, scenario.filter.b0, scenario.dt) == (0.8, 0.3, 0.02)


@pytest.mark.parametrize("search, extra, message", [
    ("  filter.k_obstacle: {grid: [1.0]}\n", "", r"unknown key\(s\) \['filter.k_obstacle'\]"),
    ("  seed: {grid: [1]}\n", "", r"unknown key\(s\) \['seed'\] for controller 'nominal'"),
    ("  filter.P_i: {grid: [0.9, 1.2]}\n", "",
     r"field 'search.filter.P_i' value 1.2: (.|\n)*field 'filter.P_i' = 1.2: Input should be less than 1"),
    ("  filter.b0: {uniform: [0.5, 0.5]}\n", "", r"finite low < high"),
    ("  filter.eta: {grid: [1.0], choice: [2.0]}\n", "", r"exactly one of grid, choice"),
    ("  dt: {loguniform: [0.0, 0.1]}\n", "", r"loguniform needs low > 0"),
    ("  seed: {grid: [0]}\n", "controller: ppo\n", r"needs field 'ppo_config'"),
])
def test_bad_sweeps_are_named(tmp_path, search, extra, message):
    with pytest.raises(SweepError, match=message):
        load_sweep(_write(tmp_path, search, extra))


def test_the_command_line_needs_ray_only_to_run(tmp_path, monkeypatch, capsys):
    """``stlcbf-sweep --help`` and its checks work where Ray cannot be imported; a valid
    sweep then stops with the install hint (exit 2), before any work."""
    from stlcbf_gym.__main__ import main as module_main
    from stlcbf_gym.cli import sweep

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    monkeypatch.chdir(tmp_path)  # where the default --out, results/sweep/s, would go
    with pytest.raises(SystemExit) as exc:
        sweep.main(["--help"])
    assert exc.value.code == 0 and "--workers" in capsys.readouterr().out
    assert module_main(["sweep", "--config", _write(tmp_path, "  filter.b0: {grid: [0.3]}\n")]) == 2
    assert "pip install 'stlcbf_gym[ray]'" in capsys.readouterr().err
    assert not Path("results").exists()
