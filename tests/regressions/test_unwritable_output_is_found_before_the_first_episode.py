"""An ``--out`` that cannot take the results is refused before the first episode runs
(``/proc/self``, a folder named ``summary.json`` inside it, a read-only folder, a full
disk); and when the final write still fails, the finished episodes are saved to a named
fallback file instead of being lost."""
import errno
import json
import os
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

import stlcbf_gym
from stlcbf_gym.cli import evaluate

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported

ARGS = ["--config", str(ROOT / "configs" / "example1.yaml"), "--controller", "zero", "--no-shield",
        "--episodes", "2", "--workers", "1", "--no-progress"]


@pytest.fixture
def episodes_run(monkeypatch):
    """Counts the calls of evaluate.run_episodes (each still runs)."""
    calls = []
    real = evaluate.run_episodes

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(evaluate, "run_episodes", counted)
    return calls


def _refused_before_any_episode(capsys, episodes_run, out, message):
    assert evaluate.main([*ARGS, "--overwrite", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert episodes_run == []


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_proc_self(capsys, episodes_run):
    _refused_before_any_episode(capsys, episodes_run, "/proc/self", "--out /proc/self: cannot write there")


def test_a_folder_named_summary_json_inside_out(tmp_path, capsys, episodes_run):
    (tmp_path / "run" / "summary.json").mkdir(parents=True)
    _refused_before_any_episode(capsys, episodes_run, tmp_path / "run", "summary.json (a folder)")
    assert (tmp_path / "run" / "summary.json").is_dir()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder(tmp_path, capsys, episodes_run):
    out = tmp_path / "run"
    out.mkdir()
    out.chmod(0o555)
    try:
        _refused_before_any_episode(capsys, episodes_run, out, "the folder is read-only")
    finally:
        out.chmod(0o755)


def test_a_full_disk(tmp_path, capsys, episodes_run, monkeypatch):
    monkeypatch.setattr(shutil, "disk_usage", lambda path: SimpleNamespace(total=10**9, used=10**9 - 4096, free=4096))
    _refused_before_any_episode(capsys, episodes_run, tmp_path / "run", "0.0 MiB free on its disk")


def test_a_failing_final_write_saves_the_episodes_to_a_named_file(tmp_path, capsys, monkeypatch):
    def disk_full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "run" / "trajectory.png"))

    monkeypatch.setattr(evaluate, "plot_trajectory", disk_full)
    fallback_dir = tmp_path / "tmp"
    fallback_dir.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(fallback_dir))
    assert evaluate.main([*ARGS, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err
    saved = re.search(r"saved in (\S+\.json)", err)
    assert saved, err
    path = Path(saved.group(1))
    assert path.parent == fallback_dir
    summary = json.loads(path.read_text())
    assert summary["episodes"] == 2 and summary["seeds"] == [0, 1]
    assert not (tmp_path / "run").exists()  # nothing half-written where the results were asked for
