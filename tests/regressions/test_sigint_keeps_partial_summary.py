"""Ctrl-C during an evaluation keeps the finished episodes in a summary marked
``"partial": true``.

Regression: with a worker pool (``--workers 2``) the interrupt handler read the pool's
process table after ``shutdown()`` had cleared it, crashed with an AttributeError, and
wrote nothing."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent.parent


@pytest.mark.parametrize("workers", [1, 2])
def test_sigint_keeps_finished_episodes_as_partial(tmp_path, workers):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "agents" / "evaluate.py"), "--config", str(ROOT / "configs" / "example1.yaml"),
           "--controller", "nominal", "--episodes", "400", "--workers", str(workers), "--out", str(out),
           ]
    log = tmp_path / "stderr.txt"
    with open(log, "w") as stderr:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr, text=True)
        deadline = time.monotonic() + 240
        while not re.search(r"\b[1-9]\d*/400\b", log.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)  # until the progress bar shows a finished episode
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    err = log.read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary.get("partial") is True, err
    assert 1 <= summary["episodes"] < 400
    assert len(summary["per_episode"]) == summary["episodes"]
    assert not [f for f in os.listdir(out) if f.startswith(".")]  # no temporary files left behind
