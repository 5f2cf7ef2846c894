"""agents/train_ppo.py end to end: a few thousand steps with 2 envs, checkpoints, the config
copy, a loadable model, --resume, seeding, atomic checkpoints and argument errors."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.rl import AtomicCheckpointCallback, latest_checkpoint, read_scalars
from stlcbf_gym.cli import train as train_cli


SMALL = {"n_envs": 2, "total_timesteps": 2048, "checkpoint_every": 1024,
         "ppo": {"n_steps": 256, "batch_size": 128, "n_epochs": 2, "net_arch": [16, 16]}}


def _config(tmp_path, name="smoke", **changes) -> Path:
    data = yaml.safe_load((CONFIG_DIR / "ppo.yaml").read_text())
    data.update(name=name, scenario=str(CONFIG_DIR / "train_station_random.yaml"))
    for key, value in {**SMALL, **changes}.items():
        if isinstance(value, dict):
            data[key].update(value)
        else:
            data[key] = value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _train(tmp_path, *argv):
    return train_cli.main(["--runs-dir", str(tmp_path / "runs"), "--no-progress", *argv])


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("train")
    assert _train(tmp, "--config", str(_config(tmp))) == 0
    return tmp, tmp / "runs" / "smoke"


def test_smoke_run_writes_checkpoints_config_and_a_loadable_model(smoke_run):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from stlcbf_gym import StationEnv, load_scenario

    _, run = smoke_run
    ckpts = sorted(p.name for p in (run / "checkpoints").glob("ckpt_*_steps.zip"))
    assert ckpts == ["ckpt_1024_steps.zip", "ckpt_2048_steps.zip"]
    assert all((run / "checkpoints" / c.replace(".zip", "_vecnormalize.pkl")).is_file() for c in ckpts)
    latest = latest_checkpoint(run / "checkpoints")
    assert latest["num_timesteps"] == 2048 and latest["model"].name == "ckpt_2048_steps.zip"
    assert not list(run.rglob("*.tmp"))  # no temporary file left behind
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["total_timesteps"] == 2048 and saved["ppo"]["n_steps"] == 256 and saved["scenario"] == "scenario.yaml"
    assert (run / "scenario.yaml").read_text() == (CONFIG_DIR / "train_station_random.yaml").read_text()
    scenario = load_scenario(run / "scenario.yaml")
    model = PPO.load(run / "final_model.zip", device="cpu")
    assert model.num_timesteps == 2048
    norm = VecNormalize.load(str(run / "final_model_vecnormalize.pkl"), DummyVecEnv([lambda: StationEnv(scenario)]))
    obs, _ = StationEnv(scenario).reset(seed=100000)
    action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
    assert action.shape == (3,) and np.all(np.isfinite(action))
    stats = json.loads((run / "train_stats.json").read_text())
    assert stats["num_timesteps"] == 2048 and stats["segments"][0]["fps"] > 0
    assert (run / "training_curves.png").stat().st_size > 0


def test_smoke_run_logs_the_custom_scalars(smoke_run):
    _, run = smoke_run
    tags = ["shield/intervention_fraction", "safety/cost_rate", "shield/mean_intervention_norm", "reward/intervention"]
    curves = read_scalars(run / "tb", tags)
    for tag in tags:
        steps, values = curves[tag]
        assert len(values) >= 2, tag
    fraction = curves["shield/intervention_fraction"][1]
    assert np.all((fraction >= 0) & (fraction <= 1))
    assert np.all(curves["safety/cost_rate"][1] == 0.0)  # shielded: no collision, no speed violation


def test_resume_continues_the_step_count(smoke_run):
    from stable_baselines3 import PPO

    tmp, run = smoke_run
    assert _train(tmp, "--resume", "--name", "smoke", "--total-timesteps", "3072") == 0
    assert PPO.load(run / "final_model.zip", device="cpu").num_timesteps == 3072
    assert latest_checkpoint(run / "checkpoints")["num_timesteps"] == 3072
    stats = json.loads((run / "train_stats.json").read_text())
    assert [(s["start_steps"], s["end_steps"]) for s in stats["segments"]] == [(0, 2048), (2048, 3072)]
    steps, _ = read_scalars(run / "tb", ["shield/intervention_fraction"])["shield/intervention_fraction"]
    assert steps.max() > 2048
    # nothing left to do: a clear error, not a silent no-op
    assert _train(tmp, "--resume", "--name", "smoke") == 2


def test_same_seed_same_run(tmp_path):
    from stable_baselines3 import PPO

    params = []
    for name in ("a", "b"):
        config = _config(tmp_path, name=name, vec_env="dummy", total_timesteps=512, checkpoint_every=512,
                         ppo={"n_steps": 256, "batch_size": 128, "n_epochs": 1, "net_arch": [8]})
        assert _train(tmp_path, "--config", str(config), "--seed", "7") == 0
        model = PPO.load(tmp_path / "runs" / name / "final_model.zip", device="cpu")
        params.append(np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()]))
    assert np.array_equal(params[0], params[1])


def test_checkpoint_is_whole_or_absent(tmp_path, monkeypatch):
    """A crash in the middle of writing a checkpoint leaves the previous one as the latest."""

    class Model:
        num_timesteps = 100

        def save(self, fh):
            fh.write(b"PK partial")
            if Model.crash:
                raise OSError("disk full")
            fh.write(b" rest")

        def get_vec_normalize_env(self):
            return None

    callback = AtomicCheckpointCallback(1, str(tmp_path), name_prefix="ckpt")
    callback.model = Model()
    callback._init_callback()
    Model.crash = False
    callback.save_now()
    Model.num_timesteps, Model.crash = 200, True
    with pytest.raises(OSError, match="disk full"):
        callback.save_now()
    latest = latest_checkpoint(tmp_path)
    assert latest["num_timesteps"] == 100 and latest["model"].read_bytes() == b"PK partial rest"
    assert not (tmp_path / "ckpt_200_steps.zip").exists()
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "--seed must be >= 0, got -1"),
    (["--total-timesteps", "0"], "--total-timesteps must be >= 1, got 0"),
    (["--n-envs", "0"], "--n-envs must be >= 1, got 0"),
    (["--resume", "--overwrite"], "exclude each other"),
    (["--resume", "--seed", "3"], "cannot change"),
])
def test_bad_training_arguments(tmp_path, capsys, argv, match):
    with pytest.raises(SystemExit) as exc:
        train_cli.parse_args(["--config", str(_config(tmp_path)), *argv])
    assert exc.value.code == 2 and match in capsys.readouterr().err


def test_bad_training_input_fails_before_training(tmp_path, capsys):
    assert _train(tmp_path, "--config", str(tmp_path / "none.yaml")) == 2
    assert "does not exist" in capsys.readouterr().err
    assert _train(tmp_path, "--config", str(_config(tmp_path, ppo={"batch_size": 1}))) == 2
    assert "field 'ppo.batch_size' = 1" in capsys.readouterr().err
    assert _train(tmp_path, "--resume", "--name", "nothing") == 2
    assert "no config.yaml" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").rglob("*.zip"))


def test_existing_run_needs_resume_or_overwrite(smoke_run, capsys):
    tmp, _ = smoke_run
    assert _train(tmp, "--config", str(_config(tmp))) == 2
    assert "pass --resume" in capsys.readouterr().err
