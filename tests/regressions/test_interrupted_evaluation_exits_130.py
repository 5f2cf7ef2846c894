"""Ctrl-C (a real SIGINT) during ``agents/evaluate.py`` writes the finished episodes as a
partial summary and then exits with status 130, as train_ppo.py and soak.py do."""
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import stlcbf_gym

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported


@pytest.mark.parametrize("workers", [1, 2])
def test_sigint_writes_the_partial_summary_then_exits_130(tmp_path, workers):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "agents" / "evaluate.py"), "--config", str(ROOT / "configs" / "example1.yaml"),
           "--controller", "zero", "--no-shield", "--episodes", "400", "--workers", str(workers), "--out", str(out)]
    log = tmp_path / "stderr.txt"
    with open(log, "w") as stderr:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
        deadline = time.monotonic() + 60
        while not re.search(r"\b[1-9]\d*/400\b", log.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)  # until the progress bar shows a finished episode
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        status = proc.wait(timeout=60)
    assert status == 130, log.read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and 1 <= summary["episodes"] < 400
