"""Command-line input found by an adversarial probe (issue 4, §1): each refused by name,
and nothing is deleted or half-written.

The worst was ``agents/train_ppo.py --name ..`` (or ``name: ..`` in the config) with
``--overwrite``: the run folder resolved to the runs folder's parent, which
``shutil.rmtree`` would have removed (regression test:
``tests/regressions/test_run_name_cannot_point_outside_the_runs_folder.py``).
"""
import json

import pytest

from stlcbf_gym import CONFIG_DIR, stress
from stlcbf_gym.__main__ import main as module_main
from stlcbf_gym.cli import COMMANDS, bench, evaluate
from stlcbf_gym.cli import soak as soak_cli
from stlcbf_gym.cli import train as train_cli

STATION = CONFIG_DIR / "train_station.yaml"


# ------------------------------------------------------------------ evaluate
def test_evaluate_out_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "results.txt"
    target.write_text("mine\n")
    assert evaluate.main(["--config", str(STATION), "--no-progress", "--out", str(target)]) == 2
    assert f"--out {target}: cannot create the output folder" in capsys.readouterr().err
    assert target.read_text() == "mine\n"


def test_evaluate_episodes_beyond_the_limit(capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate.parse_args(["--config", str(STATION), "--episodes", "99999999999999999999"])
    assert exc.value.code == 2 and "--episodes must be <= 10,000,000" in capsys.readouterr().err


@pytest.mark.parametrize("content,message", [
    (b"\xff\xfe junk", "cannot read summary"),
    (b"[1, 2, 3]", "is not a summary.json of stlcbf-evaluate"),
    (b'{"scenario": "x"}', "missing ['controller'"),
])
def test_compare_bad_summaries(tmp_path, capsys, content, message):
    path = tmp_path / "summary.json"
    path.write_bytes(content)
    assert evaluate.main(["--compare", str(path)]) == 2
    assert message in capsys.readouterr().err


# ------------------------------------------------------------------ train_ppo
@pytest.mark.parametrize("name", [".", "..", "../elsewhere", "a/b"])
def test_train_run_name_must_be_a_plain_folder_name(capsys, name):
    with pytest.raises(SystemExit) as exc:
        train_cli.parse_args(["--config", str(CONFIG_DIR / "ppo.yaml"), "--name", name])
    assert exc.value.code == 2 and "--name must name a folder inside the runs folder" in capsys.readouterr().err


def test_train_runs_dir_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "runs"
    target.write_text("mine\n")
    assert train_cli.main(["--config", str(CONFIG_DIR / "ppo.yaml"), "--runs-dir", str(target), "--no-progress"]) == 2
    assert "is not a folder" in capsys.readouterr().err and target.read_text() == "mine\n"


# ------------------------------------------------------------------ soak
def _soak_cli(capsys, *argv):
    with pytest.raises(SystemExit) as exc:
        soak_cli.main([*argv])
    return exc.value.code, capsys.readouterr().err


@pytest.mark.parametrize("argv,message", [
    (["--seed-start", "-5"], "--seed-start must be >= 0, got -5"),
    (["--horizon-scale", "inf"], "--horizon-scale must be a finite number > 0, got inf"),
    (["--dt", "1e-300"], "at most 1e+08 are allowed"),
    (["--plot", "/nonexistent-folder/soak.png"], "--plot /nonexistent-folder/soak.png: folder"),
])
def test_soak_arguments(capsys, argv, message):
    code, err = _soak_cli(capsys, "--episodes", "1", *argv)
    assert code == 2 and message in err


@pytest.mark.parametrize("kind", ["folder", "damaged"])
def test_soak_journal_that_cannot_be_used(tmp_path, capsys, kind):
    journal = tmp_path / "j"
    if kind == "folder":
        journal.mkdir()
        expected = "not a regular file"
    else:
        settings = {"dt": 0.2, "horizon_scale": 0.3, "policies": list(stress.DEFAULT_POLICIES), "mode": "adaptive",
                    "seed_start": 1_000_000, "fast_people": False, "engine": "single", "solver": "osqp"}
        header = {"soak_journal": 1, "settings": settings, "code": stress.code_fingerprint()}
        journal.write_text(json.dumps(header) + "\n{not json\n")
        expected = "line 2 is not an episode record"
    code = soak_cli.main(["--episodes", "1", "--dt", "0.2", "--horizon-scale", "0.3", "--journal", str(journal)])
    assert code == 2 and expected in capsys.readouterr().err


# ------------------------------------------------------------------ bench
@pytest.mark.parametrize("argv,message", [
    (["--repeats", "0"], "--repeats must be >= 1, got 0"),
    (["--config", "/nonexistent/station.yaml"], "--config: scenario file '/nonexistent/station.yaml' does not exist"),
])
def test_bench_arguments(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


# ------------------------------------------------------------------ python -m stlcbf_gym
def test_module_lists_and_dispatches_the_commands(capsys, monkeypatch):
    assert module_main(["--help"]) == 0
    listing = capsys.readouterr().out
    assert all(f"  {name} " in listing and f"stlcbf-{name}" in listing for name in COMMANDS)
    assert module_main([]) == 2 and "error: a command is required" in capsys.readouterr().err
    assert module_main(["nope"]) == 2 and "unknown command 'nope'; choose from evaluate" in capsys.readouterr().err
    monkeypatch.setattr("sys.argv", ["__main__.py"])
    with pytest.raises(SystemExit) as exc:  # the command's own checks, under the command's name
        module_main(["soak", "--episodes", "0"])
    assert exc.value.code == 2
    assert "python -m stlcbf_gym soak: error: --episodes must be >= 1, got 0" in capsys.readouterr().err
