"""``agents/evaluate.py --compare`` validates each summary before printing: wrong shapes
and types, NaN, deep nesting and endless or huge files are named errors (status 2, no
traceback, bounded memory); text from the file is escaped before it reaches the terminal;
partial runs and failed episodes are marked."""
import copy
import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

import stlcbf_gym
from stlcbf_gym.cli import evaluate

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported

TASK = {"name": "phi_1", "formula": "F[0,10](dist(goal) <= 0.2)", "window": [0, 10], "activated_at": 0.0,
        "satisfied_at": None, "duration": None}
EPISODE = {"seed": 0, "robustness": -1.0, "satisfied": False, "tasks": [TASK], "first_fallback_at": None}
VALID = {
    "scenario": "example1", "controller": "zero", "mode": None, "shield": False, "episodes": 1,
    "satisfaction_rate": 0.0, "satisfaction_ci": [0.0, 0.79], "collision_rate": 0.0, "speed_violation_rate": 0.0,
    "mean_total_time": None, "min_barrier": None, "ladder_counts": {"0": 0, "1": 0, "2": 0, "3": 0},
    "per_episode": [EPISODE],
}


def _compare(tmp_path, capsys, summary) -> tuple[int, str, str]:
    path = tmp_path / "summary.json"
    path.write_text(summary if isinstance(summary, str) else json.dumps(summary))
    status = evaluate.main(["--compare", str(path)])
    out, err = capsys.readouterr()
    return status, out, err


def _with(**changes) -> dict:
    summary = copy.deepcopy(VALID)
    summary.update(changes)
    return summary


@pytest.mark.parametrize("summary, message", [
    (_with(per_episode={"0": EPISODE}), "per_episode: Input should be a valid array"),
    (_with(ladder_counts={}), "ladder_counts.0: Field required"),
    (_with(episodes=3), "'episodes' is 3 but 'per_episode' lists 1"),
    (json.dumps(VALID).replace('"collision_rate": 0.0', '"collision_rate": NaN'), "collision_rate"),
    (_with(satisfaction_rate=1.5), "satisfaction_rate: Input should be less than or equal to 1"),
    ("[" * 100_000 + "]" * 100_000, "cannot read summary"),
])
def test_bad_summaries_are_named_errors(tmp_path, capsys, summary, message):
    status, out, err = _compare(tmp_path, capsys, summary)
    assert status == 2 and out == ""
    assert err.startswith("error: ") and message in err, err


def test_a_rate_of_null_prints_as_a_dash(tmp_path, capsys):
    """0 finished episodes give null rates (summarize): shown, not a TypeError."""
    status, out, _ = _compare(tmp_path, capsys, _with(satisfaction_rate=None, satisfaction_ci=None))
    assert status == 0
    row = out.splitlines()[1].split()
    assert row[:6] == ["example1", "zero", "off", "-", "1", "-"]


def test_text_from_the_file_is_escaped(tmp_path, capsys):
    status, out, _ = _compare(tmp_path, capsys, _with(scenario="\x1b[31mred\x1b]0;title\x07"))
    assert status == 0
    assert "\x1b" not in out and "\x07" not in out
    assert "\\x1b[31mred" in out


def test_partial_runs_and_failed_episodes_are_marked(tmp_path, capsys):
    failed = [{"seed": 1, "error": "RuntimeError: no free spot"}, {"seed": 2, "error": "RuntimeError: no free spot"}]
    status, out, _ = _compare(tmp_path, capsys, _with(partial=True, failed_episodes=failed))
    assert status == 0
    head, row = out.splitlines()[:2]
    assert "failed" in head and "status" in head
    cells = row.split()
    ladder = cells.index("0/0/0/0")
    assert cells[ladder + 1:ladder + 3] == ["2", "partial"]


def test_a_file_over_the_size_limit_is_not_read(tmp_path, capsys):
    path = tmp_path / "summary.json"
    with open(path, "wb") as fh:
        fh.truncate(64 * 2**20 + 1)  # sparse: no disk used
    assert evaluate.main(["--compare", str(path)]) == 2
    assert "larger than 64 MiB" in capsys.readouterr().err


def test_dev_zero_is_refused_within_bounded_memory():
    limit = 2**30  # an unbounded read dies of MemoryError under this limit

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    done = subprocess.run([sys.executable, str(ROOT / "agents" / "evaluate.py"), "--compare", "/dev/zero"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, preexec_fn=cap)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "larger than 64 MiB" in done.stderr
