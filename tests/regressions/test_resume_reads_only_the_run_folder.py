"""Regression: ``train_ppo.py --resume`` loaded whatever ``checkpoints/latest.json`` named.

An absolute path, a ``../`` path or a symlink out of the run folder made it unpickle a
file from anywhere (a planted pickle ran); ``num_timesteps: -1000`` was accepted; a torn
``latest.json``, ``[]``, a missing key or a garbage/truncated ``.pkl`` gave raw
tracebacks. Now only regular files inside ``runs/<name>/`` are read (paths resolved),
every field of ``latest.json`` is validated, and each damage is a named error (exit 2).
"""
import pickle
import shutil
from pathlib import Path

import pytest
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.cli import train as train_cli


SCENARIO = CONFIG_DIR / "train_station_random.yaml"


class _Planted:
    """Unpickling this creates ``marker``: proof that the file was loaded."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def _run_folder(tmp_path: Path) -> Path:
    """A run folder that --resume accepts up to its checkpoint: config, scenario, checkpoints/."""
    run = tmp_path / "runs" / "r"
    (run / "checkpoints").mkdir(parents=True)
    config = yaml.safe_load((CONFIG_DIR / "ppo.yaml").read_text())
    config.update(name="r", scenario="scenario.yaml", n_envs=1, vec_env="dummy", total_timesteps=4096,
                  ppo={**config["ppo"], "n_steps": 256, "batch_size": 128})
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    shutil.copyfile(SCENARIO, run / "scenario.yaml")
    (run / "checkpoints" / "ckpt.zip").write_bytes(b"PK not really")
    return run


def _resume(tmp_path: Path, capsys) -> tuple[int, str]:
    rc = train_cli.main(["--runs-dir", str(tmp_path / "runs"), "--no-progress", "--resume", "--name", "r"])
    return rc, capsys.readouterr().err


def _point(run: Path, text: str) -> None:
    (run / "checkpoints" / "latest.json").write_text(text)


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_a_pickle_outside_the_run_folder_is_never_loaded(tmp_path, capsys, how):
    run = _run_folder(tmp_path)
    marker = tmp_path / "the_planted_pickle_ran"
    planted = tmp_path / "runs" / "evil.pkl"  # beside the run folder, not inside it
    planted.write_bytes(pickle.dumps(_Planted(marker)))
    name = {"absolute": str(planted), "dotdot": "../../evil.pkl", "symlink": "evil.pkl"}[how]
    if how == "symlink":
        (run / "checkpoints" / "evil.pkl").symlink_to(planted)
    _point(run, f'{{"model": "ckpt.zip", "num_timesteps": 1024, "vecnormalize": "{name}"}}')
    rc, err = _resume(tmp_path, capsys)
    assert not marker.exists(), "the planted pickle was loaded"
    assert rc == 2 and "field 'vecnormalize'" in err
    assert ("outside the run folder" if how == "symlink" else "file name inside the checkpoints folder") in err


@pytest.mark.parametrize("text, match", [
    ('{"model": "ckpt.zip", "num_ti', "not valid JSON"),
    ("", "not valid JSON"),
    ("[]", "must hold a JSON object"),
    ("{}", "field 'model' is required but missing"),
    ('{"model": "ckpt.zip"}', "field 'num_timesteps' is required but missing"),
    ('{"model": "ckpt.zip", "num_timesteps": -1000}', "field 'num_timesteps' = -1000"),
    ('{"model": "ckpt.zip", "num_timesteps": "1024"}', "field 'num_timesteps' = '1024'"),
    ('{"model": "ckpt.zip", "num_timesteps": true}', "field 'num_timesteps' = True"),
    ('{"model": 7, "num_timesteps": 1024}', "field 'model' = 7"),
    ('{"model": "ckpt.zip", "num_timesteps": 1024, "extra": 1}', "field 'extra'"),
    ('{"model": "gone.zip", "num_timesteps": 1024}', "gone.zip is missing"),
])
def test_a_damaged_latest_json_is_a_named_error(tmp_path, capsys, text, match):
    run = _run_folder(tmp_path)
    _point(run, text)
    rc, err = _resume(tmp_path, capsys)
    assert rc == 2 and "latest.json" in err and match in err, err


@pytest.mark.parametrize("content", [
    b"garbage, not a pickle",
    pickle.dumps({"obs_rms": list(range(100))})[:25],  # truncated
    pickle.dumps(5),  # a pickle, but not VecNormalize statistics
], ids=["garbage", "truncated", "not_vecnormalize"])
def test_a_damaged_statistics_pickle_is_a_named_error(tmp_path, capsys, content):
    run = _run_folder(tmp_path)
    (run / "checkpoints" / "ckpt_vecnormalize.pkl").write_bytes(content)
    _point(run, '{"model": "ckpt.zip", "num_timesteps": 1024, "vecnormalize": "ckpt_vecnormalize.pkl"}')
    rc, err = _resume(tmp_path, capsys)
    assert rc == 2 and "cannot load the VecNormalize statistics" in err and "ckpt_vecnormalize.pkl" in err, err
