"""A PPO model trained without VecNormalize is evaluated with --no-vecnormalize; an empty
--vecnormalize is a named error, not the current folder."""
import json

import pytest
from stable_baselines3 import PPO

from stlcbf_gym import CONFIG_DIR, StationEnv
from stlcbf_gym.cli import evaluate


CONFIG = CONFIG_DIR / "example1.yaml"


@pytest.fixture(scope="module")
def raw_model(tmp_path_factory):
    """A PPO zip trained (a few steps) on raw observations, with no statistics beside it."""
    path = tmp_path_factory.mktemp("model") / "raw.zip"
    model = PPO("MlpPolicy", StationEnv(CONFIG), n_steps=16, batch_size=16, n_epochs=1, device="cpu", seed=0)
    model.learn(16)
    model.save(path)
    return path


def test_a_model_without_statistics_runs_with_no_vecnormalize(raw_model, tmp_path):
    out = tmp_path / "out"
    code = evaluate.main(["--config", str(CONFIG), "--controller", "ppo", "--model", str(raw_model),
                          "--no-vecnormalize", "--episodes", "1", "--workers", "1", "--out", str(out), "--no-progress"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 1 and summary["per_episode"][0]["steps"] > 0


def test_without_the_flag_the_missing_statistics_are_named_with_the_flag(raw_model, tmp_path, capsys):
    code = evaluate.main(["--config", str(CONFIG), "--controller", "ppo", "--model", str(raw_model),
                          "--episodes", "1", "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 2 and "--no-vecnormalize" in capsys.readouterr().err


def test_an_empty_vecnormalize_is_a_named_error(raw_model, capsys):
    with pytest.raises(SystemExit) as exit_info:
        evaluate.parse_args(["--controller", "ppo", "--model", str(raw_model), "--vecnormalize", ""])
    assert exit_info.value.code == 2
    assert "--vecnormalize: must be a file path, got an empty string" in capsys.readouterr().err


def test_no_vecnormalize_warns_when_statistics_sit_beside_the_model(raw_model, tmp_path, capsys):
    """The statistics are there but ignored: the run goes on, with a warning naming the file."""
    model = tmp_path / "m.zip"
    model.write_bytes(raw_model.read_bytes())
    beside = tmp_path / "m_vecnormalize.pkl"
    beside.write_bytes(b"statistics")
    code = evaluate.main(["--config", str(CONFIG), "--controller", "ppo", "--model", str(model),
                          "--no-vecnormalize", "--episodes", "1", "--workers", "1", "--out", str(tmp_path / "out"),
                          "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0 and "warning" in err and str(beside) in err
