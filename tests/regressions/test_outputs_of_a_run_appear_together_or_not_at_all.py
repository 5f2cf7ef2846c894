"""A run killed while it writes its outputs leaves the previous run's folder exactly as it
was: never the new ``summary.json`` beside the old figures. The next run replaces the
folder whole and leaves no staging folder behind. Real processes, a real SIGKILL in the
middle of the write phase (between the summary and the second figure)."""
import subprocess
import sys
import textwrap
from pathlib import Path

import stlcbf_gym

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported

KILLED_WHILE_WRITING = textwrap.dedent("""
    import os, signal, sys
    from stlcbf_gym.cli import evaluate
    evaluate.plot_speed = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)  # after summary.json, trajectory.png
    sys.exit(evaluate.main(sys.argv[1:]))
""")


def _evaluate(out: Path, seed: int, killed: bool = False) -> subprocess.CompletedProcess:
    args = ["--config", str(ROOT / "configs" / "example1.yaml"), "--controller", "zero", "--no-shield",
            "--episodes", "1", "--workers", "1", "--seed-start", str(seed), "--no-progress", "--overwrite",
            "--out", str(out)]
    cmd = ([sys.executable, "-c", KILLED_WHILE_WRITING, *args] if killed
           else [sys.executable, str(ROOT / "agents" / "evaluate.py"), *args])
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_kill_during_the_write_phase_leaves_the_old_outputs_whole(tmp_path):
    out = tmp_path / "run"
    assert _evaluate(out, seed=3).returncode == 0
    before = _snapshot(out)
    assert set(before) == {"summary.json", "trajectory.png", "speed.png"}

    killed = _evaluate(out, seed=4, killed=True)
    assert killed.returncode == -9, killed.stderr  # it died in the write phase
    assert _snapshot(out) == before

    assert _evaluate(out, seed=5).returncode == 0
    after = _snapshot(out)
    assert set(after) == set(before) and after["summary.json"] != before["summary.json"]
    assert b'"seed_start": 5' in after["summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging folder, no lock file left
