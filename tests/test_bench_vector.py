"""``benchmarks/bench_vector.py``'s measurements run on the code as it is (a few robots,
one block): a figure is only a figure if its script still drives the shield it measures
(its array-code twin of the plain rung takes the compiled rung's arguments)."""
import copy
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.core import rungs as core_rungs
from stlcbf_gym.envs.vector import robot_bytes

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_vector.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_vector", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(SCRIPT.parent))  # its shared benchmarks/_arguments.py, as when run as a script
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(SCRIPT.parent))
    return module


def test_the_array_code_twin_replaces_the_compiled_plain_rung_and_is_put_back(bench):
    compiled = core_rungs._plain_rung
    ratio = bench.compiled_over_array_code(16, 3, 1)
    assert np.isfinite(ratio) and ratio > 0.0
    assert core_rungs._plain_rung is compiled


def test_the_fallback_figure_puts_one_robot_in_a_hundred_on_the_last_rung(bench):
    result = bench.fallback_cost(300, 1)
    assert result["rungs_1pct"][3] == 3 and sum(result["rungs_1pct"]) == 300
    assert result["ms_none"] > 0.0 and result["ratio"] > 0.0


def test_the_rates_are_positive(bench):
    rates = bench.batch_rates(4, {"numpy": ("adaptive", None), "unshielded": (None, None)}, 3, 1)
    assert set(rates) == {"numpy", "unshielded"} and min(rates.values()) > 0.0
    assert bench.single_rate("exact", 3, 1) > 0.0


def test_the_memory_figure_is_the_peak_slope_between_the_two_sizes(bench):
    assert bench.MEMORY_SIZES == (8192, 65_536)  # the published bytes_per_robot's sizes, by default
    result = bench.memory(4, 16)
    assert set(result) == set(bench.MEMORY_KEYS) and result["memory_sizes"] == [4, 16]
    low, high = result["peak_bytes"][4], result["peak_bytes"][16]
    assert low > 0 and result["bytes_per_robot"] == pytest.approx((high - low) / 12)
    with pytest.raises(ValueError, match="small < large"):
        bench.memory(16, 4)


def test_the_memory_sizes_flag_takes_two_counts_or_none(bench):
    assert bench.memory_sizes(["none"]) is None and bench.memory_sizes(["0"]) is None
    assert bench.memory_sizes(["8", "64"]) == (8, 64)
    for bad in (["64", "8"], ["0", "8"], ["8"], ["8", "64", "128"], ["eight", "64"]):
        with pytest.raises(ValueError):
            bench.memory_sizes(bad)


@pytest.mark.parametrize("change", [{}, {"filter": {"polygon_sides": 96}}])
def test_the_vector_envs_memory_model_follows_the_traced_peak(bench, change):
    """``envs.vector.robot_bytes``, the model behind the vector env's MemoryError, against
    the bench's measure (the traced peak's slope, here between 512 and 2048 robots): within
    10 % below and 15 % above it (above: a refusal errs on the safe side)."""
    config = yaml.safe_load((CONFIG_DIR / "train_station_random.yaml").read_text())
    for section, values in change.items():
        config[section].update(values)
    bench.peak_bytes(256, copy.deepcopy(config))  # imports and one-off caches are no robot's
    slope = (bench.peak_bytes(2048, copy.deepcopy(config)) - bench.peak_bytes(512, copy.deepcopy(config))) / 1536
    model = robot_bytes(config["filter"]["polygon_sides"], 6, False)  # 3 static + 3 moving
    assert 0.9 * slope <= model <= 1.15 * slope, (model, slope)
