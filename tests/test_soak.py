"""The CI soak: 200 shielded episodes of the randomised train station.

Same code as ``benchmarks/soak.py --episodes 10000`` but smaller and coarser so that CI
stays near a minute: 200 episodes, the full 60 s mission, at dt = 0.1 s (passes the
dt-vs-margin validation, limit 0.25 s; a coarser step is the *harsher* discrete-time
case), 2 worker processes, seeds 2 000 000.. (disjoint from every other test and from
the long soak's 1 000 000..). Policies round-robin: random and the four adversarial ones.

Targets: 0 collisions, 0 speed violations, 0 exceptions, 0 uncovered ``b < 0`` steps.
The last guards the STL row's discrete-time margin (it failed before it): see
``tests/regressions/test_stl_barrier_discrete_time_drift.py``.
"""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from stlcbf_gym import stress

ROOT = Path(__file__).resolve().parents[1]

EPISODES, DT, SEED_START = 200, 0.1, 2_000_000


@pytest.fixture(scope="module")
def result():
    return stress.soak(EPISODES, workers=2, dt=DT, seed_start=SEED_START)


def test_soak_no_collision_no_speeding_no_exception(result):
    assert result["episodes"] == EPISODES
    assert result["exceptions"] == 0, result["exception_list"]
    assert result["collisions"] == 0
    assert result["speed_violations"] == 0
    for name, p in result["per_policy"].items():
        assert p["episodes"] == EPISODES // len(stress.DEFAULT_POLICIES)
        assert p["min_clearance"] > 0.0 and p["min_wall_clearance"] >= 0.0, name
        assert p["max_speed_ratio"] <= 1.0 + 1e-9, name
    # the counts add up: every step is on exactly one rung
    assert sum(result["ladder_counts"].values()) == result["steps"]


def test_soak_no_uncovered_negative_barrier(result):
    assert result["uncovered_negative_b_steps"] == 0


def test_soak_cli_last_line_is_the_json_summary():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--episodes", "3", "--workers", "1",
                          "--dt", "0.2", "--seed-start", str(SEED_START + 10_000)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert "Traceback" not in out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"episodes", "collisions", "speed_violations", "uncovered_negative_b_steps", "ladder_counts",
            "exceptions", "wall_s"} <= set(summary)
    assert summary["episodes"] == 3 and set(summary["ladder_counts"]) == {"0", "1", "2", "3"}
    clean = not (summary["collisions"] or summary["speed_violations"] or summary["exceptions"]
                 or summary["uncovered_negative_b_steps"])
    assert out.returncode == (0 if clean else 1)


@pytest.mark.parametrize("args,message", [(["--episodes", "0"], "--episodes must be >= 1, got 0"),
                                          (["--workers", "0"], "--workers must be >= 1, got 0"),
                                          (["--dt", "-1"], "--dt must be > 0 s, got -1"),
                                          (["--policies", "ram,nope"], "unknown ['nope']"),
                                          (["--report"], "--report needs --journal")])
def test_soak_cli_rejects_bad_arguments(args, message):
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "soak.py"), *args], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2 and message in out.stderr
