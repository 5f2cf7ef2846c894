"""``stlcbf_gym.atomic.StagedFolder``: the checks made before a run, the lock, and the
swap at the end (the process-level cases are in tests/regressions/)."""
import os

import pytest

from stlcbf_gym.atomic import OutputError, StagedFolder

OUTPUTS = ("summary.json", "figure.png")


def _stage(target, **kw):
    return StagedFolder(target, "--out", OUTPUTS, **kw)


def test_commit_replaces_the_folder_whole(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "summary.json").write_text("old")
    (target / "figure.png").write_text("old figure")
    with _stage(target, overwrite=True) as folder:
        (folder.path / "summary.json").write_text("new")
        assert (target / "summary.json").read_text() == "old"  # untouched until the commit
        folder.commit()
    assert sorted(os.listdir(target)) == ["summary.json"] and (target / "summary.json").read_text() == "new"
    assert sorted(os.listdir(tmp_path)) == ["run"]


def test_a_second_writer_is_refused_until_the_first_is_done(tmp_path):
    target = tmp_path / "run"
    with _stage(target):
        with pytest.raises(OutputError, match=rf"another run \(process {os.getpid()}\) is writing it"):
            _stage(target)
    with _stage(target) as again:  # released
        assert again.path.is_dir()
    assert not target.exists() and os.listdir(tmp_path) == []  # uncommitted: nothing left


def test_files_a_run_does_not_write_are_refused_not_deleted(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="holds notes.txt, which a run does not write"):
        _stage(target, overwrite=True)
    assert (target / "notes.txt").read_text() == "mine"


def test_a_planted_link_as_the_lock_file_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / ".run.lock").symlink_to(victim)
    with pytest.raises(OutputError, match="cannot write there"):
        _stage(tmp_path / "run")
    assert victim.read_text() == "precious"


def test_a_linked_output_folder_is_replaced_not_followed(tmp_path):
    real = tmp_path / "elsewhere"
    real.mkdir()
    (real / "summary.json").write_text("theirs")
    (tmp_path / "run").symlink_to(real)
    with _stage(tmp_path / "run", overwrite=True) as folder:
        (folder.path / "summary.json").write_text("new")
        folder.commit()
    assert not (tmp_path / "run").is_symlink() and (tmp_path / "run" / "summary.json").read_text() == "new"
    assert (real / "summary.json").read_text() == "theirs"


KILLED_BETWEEN_THE_RENAMES = """
import os, sys
from stlcbf_gym import atomic
folder = atomic.StagedFolder(sys.argv[1], "--out", ["summary.json"], overwrite=True)
(folder.path / "summary.json").write_text("new")
rename = os.rename
def rename_then_die(src, dst):
    rename(src, dst)
    os._exit(9)  # killed after the old folder went aside, before the new one came in
atomic.os.rename = rename_then_die
folder.commit()
"""


def test_a_kill_between_the_commits_renames_keeps_the_old_outputs(tmp_path):
    import subprocess
    import sys

    target = tmp_path / "run"
    target.mkdir()
    (target / "summary.json").write_text("old")
    child = subprocess.run([sys.executable, "-c", KILLED_BETWEEN_THE_RENAMES, str(target)])
    assert child.returncode == 9 and not target.exists()  # the instant the fix is for: the old aside
    assert [e.split("-")[0] for e in sorted(os.listdir(tmp_path))] == [".run.lock", ".run.old", ".run.staging"]
    with pytest.raises(OutputError, match="already holds summary.json"):  # put back, so refused
        _stage(target)
    assert (target / "summary.json").read_text() == "old"
    with _stage(target, overwrite=True) as folder:  # and a new run replaces it as usual
        (folder.path / "summary.json").write_text("newer")
        folder.commit()
    assert (target / "summary.json").read_text() == "newer"
    assert os.listdir(tmp_path) == ["run"]  # the killed run's staging folder gone too
