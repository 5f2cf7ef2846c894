"""A second ``agents/evaluate.py`` run into an ``--out`` that a run is writing is refused,
by the folder and the holder's process id, even with ``--overwrite``; the first run's
results are the ones that land there. Two real processes."""
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import stlcbf_gym

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported


def _cmd(out: Path, episodes: int, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "agents" / "evaluate.py"), "--config", str(ROOT / "configs" / "example1.yaml"),
            "--controller", "zero", "--no-shield", "--episodes", str(episodes), "--workers", "1",
            "--out", str(out), *extra]


def test_second_run_into_a_folder_being_written_is_refused(tmp_path):
    out = tmp_path / "run"
    log = tmp_path / "first.txt"
    with open(log, "w") as stderr:
        first = subprocess.Popen(_cmd(out, 400), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
        try:
            deadline = time.monotonic() + 60
            while not re.search(r"\b[1-9]\d*/400\b", log.read_text()) and time.monotonic() < deadline:
                time.sleep(0.05)  # the first run is under way
            assert first.poll() is None, log.read_text()
            second = subprocess.run(_cmd(out, 1, "--no-progress", "--overwrite", "--seed-start", "1000"), cwd=ROOT,
                                    capture_output=True, text=True, timeout=60)
            assert second.returncode == 2, second.stderr
            assert f"--out {out}: another run (process {first.pid}) is writing it" in second.stderr
            assert "Traceback" not in second.stderr
        finally:
            first.send_signal(signal.SIGINT)
            first.wait(timeout=60)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["seeds"][0] == 0  # the first run's, not the refused one's
    assert 1000 not in summary["seeds"]
