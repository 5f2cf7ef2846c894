"""Pool workers die with their parent: after ``kill -9`` of the process that owns the pool
(``agents/evaluate.py --workers 2``, or any user of ``run_unordered`` such as the soak),
no worker lives on as an orphan blocked on the dead parent's pipe.

Real processes and a real SIGKILL; the workers are found and watched through ``/proc``."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import stlcbf_gym

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc/<id>/stat)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:  # gone meanwhile
            continue
        if int(stat[stat.rindex(")") + 2:].split()[1]) == pid:
            found.append(int(entry))
    return found


def _running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (a dead child its reaper has not collected)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def _kill_parent_and_check_workers(proc: subprocess.Popen, n_workers: int) -> None:
    assert _wait_for(lambda: len(_children(proc.pid)) >= n_workers, 60), "the workers never started"
    workers = _children(proc.pid)
    time.sleep(1.0)  # the workers have run their initializer and wait for (or run) jobs
    assert proc.poll() is None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    try:
        assert _wait_for(lambda: not any(_running(w) for w in workers), 5.0), \
            f"workers {[w for w in workers if _running(w)]} outlived their parent"
    finally:
        for w in workers:  # our own orphans, by id, if the fix failed
            if _running(w):
                os.kill(w, signal.SIGKILL)


def test_evaluate_workers_die_when_evaluate_is_killed(tmp_path):
    cmd = [sys.executable, str(ROOT / "agents" / "evaluate.py"), "--config", str(ROOT / "configs" / "example1.yaml"),
           "--controller", "zero", "--no-shield", "--episodes", "400", "--workers", "2", "--no-progress",
           "--out", str(tmp_path / "run")]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _kill_parent_and_check_workers(proc, 2)


def test_run_unordered_workers_die_when_their_owner_is_killed(tmp_path):
    """The library mechanism itself, as the soak (no initializer of its own) uses it."""
    script = textwrap.dedent("""
        import time
        from stlcbf_gym.parallel import run_unordered
        for _ in run_unordered(time.sleep, [30.0] * 8, 2):
            pass
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    _kill_parent_and_check_workers(proc, 2)
