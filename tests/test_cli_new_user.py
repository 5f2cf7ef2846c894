"""Defects a new-user trial found in the command lines, each refused or fixed by name:

* ``--config configs/NAME.yaml`` or ``NAME.yaml`` outside a checkout falls back to the
  shipped config (``stlcbf_gym.CONFIG_DIR``), in every command that takes ``--config``;
  neither found: both places named;
* ``train --resume --config OTHER`` is refused (it used to train the saved config silently);
* ``--total-timesteps`` below a rollout says what will really be trained;
* a flag that makes the config invalid is blamed, not the config file;
* NaN and infinity in a training config are "not a finite number";
* an unreachable Ray ``--address`` is refused at once, naming it (it used to hang);
* ``evaluate --help`` states ``--out``'s default.
"""
import json
import socket
import time

import pytest
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.cli import ConfigNotFound, bench, evaluate, resolve_config
from stlcbf_gym.cli import soak as soak_cli
from stlcbf_gym.cli import sweep as sweep_cli
from stlcbf_gym.cli import train as train_cli
from stlcbf_gym.rl import ConfigError, load_train_config


def _tiny_config(folder, name="tiny", **changes):
    """A training config of one 16-step rollout on one in-process env."""
    data = {"name": name, "scenario": str(CONFIG_DIR / "train_station_random.yaml"), "total_timesteps": 16,
            "n_envs": 1, "vec_env": "dummy", "checkpoint_every": 16,
            "ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 1, "net_arch": [8]}}
    data.update(changes)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


# ------------------------------------------------------------------ 1. --config outside a checkout
@pytest.mark.parametrize("given", ["configs/example1.yaml", "example1.yaml"])
def test_a_config_not_here_is_the_shipped_one(tmp_path, monkeypatch, capsys, given):
    monkeypatch.chdir(tmp_path)
    assert resolve_config(given) == CONFIG_DIR / "example1.yaml"
    assert f"--config {given}: not in {tmp_path}, using the shipped {CONFIG_DIR / 'example1.yaml'}" \
        in capsys.readouterr().err


def test_a_config_here_wins_and_other_paths_are_left_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "example1.yaml").write_text("mine: 1\n")
    assert str(resolve_config("configs/example1.yaml")) == "configs/example1.yaml"
    for other in ("elsewhere/example1.yaml", str(tmp_path / "example2.yaml"), "../example1.yaml"):
        assert str(resolve_config(other)) == other  # for the loader's own "does not exist"


def test_a_config_in_neither_place_names_both(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigNotFound) as err:
        resolve_config("configs/nope.yaml")
    message = str(err.value)
    assert message.startswith("--config configs/nope.yaml does not exist: tried")
    assert str(tmp_path / "configs" / "nope.yaml") in message and str(CONFIG_DIR / "nope.yaml") in message
    assert "example1.yaml" in message  # the shipped ones are listed


def test_every_config_command_resolves_from_another_folder(tmp_path, monkeypatch, capsys):
    """train, evaluate, bench and sweep all use the resolver (cwd: a folder without configs/)."""
    monkeypatch.chdir(tmp_path)
    missing = str(CONFIG_DIR / "nope.yaml")
    assert train_cli.main(["--config", "configs/nope.yaml", "--no-progress"]) == 2
    assert missing in capsys.readouterr().err
    assert evaluate.main(["--config", "nope.yaml", "--no-progress"]) == 2
    assert missing in capsys.readouterr().err
    assert sweep_cli.main(["--config", "configs/nope.yaml"]) == 2
    assert missing in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        bench.main(["--config", "configs/nope.yaml"])
    assert exc.value.code == 2 and missing in capsys.readouterr().err
    # found: the shipped ppo.yaml was read (its name finds runs/ppo_train_station/)
    assert train_cli.main(["--resume", "--config", "ppo.yaml", "--no-progress"]) == 2
    assert "runs/ppo_train_station holds no config.yaml" in capsys.readouterr().err


def test_evaluate_runs_the_shipped_scenario_from_another_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(["--config", "configs/example1.yaml", "--episodes", "1", "--workers", "1",
                          "--no-progress", "--out", "out"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scenario"] == "example1" and summary["episodes"] == 1


# ------------------------------------------------------------------ 2, 3. --resume --config, the real step count
def test_train_prints_the_steps_it_will_train_and_resume_refuses_another_config(tmp_path, capsys):
    runs = ["--runs-dir", str(tmp_path / "runs"), "--no-progress"]
    config = _tiny_config(tmp_path, total_timesteps=10)
    assert train_cli.main([*runs, "--config", str(config), "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "0 -> 16 steps (total_timesteps 10 rounded up to whole rollouts of ppo.n_steps * n_envs " \
           "= 16 * 1 = 16 steps)" in out
    assert json.loads((tmp_path / "runs" / "tiny" / "train_stats.json").read_text())["num_timesteps"] == 16

    other = _tiny_config(tmp_path, name="other", ppo={"n_steps": 32, "batch_size": 16, "n_epochs": 1, "net_arch": [8]})
    assert train_cli.main([*runs, "--resume", "--name", "tiny", "--config", str(other),
                           "--total-timesteps", "48"]) == 2
    err = capsys.readouterr().err
    assert "--resume continues the run's saved config" in err and f"--config {other} is not that config" in err
    assert "ppo.n_steps (32 there, 16 saved)" in err and "name (" not in err
    assert "--resume --name tiny" in err
    assert json.loads((tmp_path / "runs" / "tiny" / "train_stats.json").read_text())["num_timesteps"] == 16

    # the config it was started from (its --seed 2 recorded in source.json) resumes: a whole rollout, 16 -> 32
    assert train_cli.main([*runs, "--resume", "--config", str(config), "--total-timesteps", "20"]) == 0
    assert "16 -> 32 steps (total_timesteps 20 rounded up" in capsys.readouterr().out
    config.write_text(config.read_text().replace("checkpoint_every: 16", "checkpoint_every: 32"))  # edited in place
    assert train_cli.main([*runs, "--resume", "--config", str(config), "--total-timesteps", "48"]) == 2
    assert "checkpoint_every (32 there, 16 saved)" in capsys.readouterr().err


def test_no_rounding_note_when_the_target_is_whole_rollouts(tmp_path, capsys):
    assert train_cli.main(["--runs-dir", str(tmp_path / "runs"), "--no-progress", "--config",
                           str(_tiny_config(tmp_path, total_timesteps=16))]) == 0
    out = capsys.readouterr().out
    assert "0 -> 16 steps; output" in out and "rounded up" not in out


# ------------------------------------------------------------------ 4. a flag's value blamed on the flag
def test_a_flag_that_breaks_the_config_is_named(tmp_path, capsys):
    config = _tiny_config(tmp_path, vec_env="vector", n_envs=64, ppo={"n_steps": 32, "batch_size": 256})
    assert train_cli.main(["--runs-dir", str(tmp_path / "runs"), "--config", str(config), "--n-envs", "1"]) == 2
    err = capsys.readouterr().err
    assert f"training config '{config}' with the command line's --n-envs 1 (replacing its n_envs: 64)" in err
    assert "field 'ppo.batch_size' = 256 must be <= ppo.n_steps * n_envs = 32" in err
    # a config wrong by itself: its own error, with no flag blamed
    bad = _tiny_config(tmp_path, name="bad", ppo={"n_steps": 16, "batch_size": 64})
    assert train_cli.main(["--runs-dir", str(tmp_path / "runs"), "--config", str(bad), "--seed", "1"]) == 2
    err = capsys.readouterr().err
    assert "field 'ppo.batch_size' = 64" in err and "command line" not in err
    assert not (tmp_path / "runs").exists()


# ------------------------------------------------------------------ 5. NaN and infinity
@pytest.mark.parametrize("field, text", [("log_std_init", ".nan"), ("ent_coef", ".inf"), ("learning_rate", "-.inf")])
def test_training_floats_must_be_finite(tmp_path, field, text):
    path = _tiny_config(tmp_path)
    path.write_text(path.read_text().replace("  n_epochs: 1", f"  n_epochs: 1\n  {field}: {text}"))
    with pytest.raises(ConfigError) as err:
        load_train_config(path)
    assert f"field 'ppo.{field}' = " in str(err.value) and "Input should be a finite number" in str(err.value)


# ------------------------------------------------------------------ 6. an unreachable Ray address
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", ["evaluate", "soak"])
def test_an_unreachable_ray_address_is_refused_at_once(capsys, command):
    pytest.importorskip("ray")
    address = f"127.0.0.1:{_closed_port()}"
    tic = time.perf_counter()
    with pytest.raises(SystemExit) as exc:
        if command == "evaluate":
            evaluate.parse_args(["--config", str(CONFIG_DIR / "example1.yaml"), "--backend", "ray",
                                 "--address", address])
        else:
            soak_cli.main(["--episodes", "1", "--backend", "ray", "--address", address])
    assert time.perf_counter() - tic < 15
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"--address {address}: no Ray cluster answers there" in err
    assert "Connection refused" in err


def test_sweep_refuses_an_unreachable_address(tmp_path, monkeypatch, capsys):
    pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)
    address = f"127.0.0.1:{_closed_port()}"
    assert sweep_cli.main(["--config", "configs/sweep.yaml", "--address", address]) == 2
    assert f"--address {address}: no Ray cluster answers there" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


def test_the_ray_backend_checks_its_address_before_ray_init():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("Ray is already connected in this process")
    from stlcbf_gym.backends import make_backend

    address = f"127.0.0.1:{_closed_port()}"
    with pytest.raises(ValueError, match=f"address {address}: no Ray cluster answers there"):
        next(make_backend("ray", address).run_unordered(abs, [1], 1))
    assert not ray.is_initialized()


@pytest.mark.parametrize("address", ["myhost", "myhost:port", "ray://myhost:0", ":6379"])
def test_a_malformed_address_is_named(address):
    from stlcbf_gym.backends import address_endpoint

    with pytest.raises(ValueError, match=f"--address {address} must be auto, HOST:PORT"):
        address_endpoint(address, "--address")


def test_address_forms():
    from stlcbf_gym.backends import address_endpoint

    assert address_endpoint("auto") is None and address_endpoint("local") is None
    assert address_endpoint("ray://head") == ("head", 10001)
    assert address_endpoint("[::1]:6379") == ("::1", 6379)


# ------------------------------------------------------------------ 7. --help
def test_evaluate_help_states_the_out_default(capsys):
    with pytest.raises(SystemExit):
        evaluate.parse_args(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "output folder (default results/<scenario>_<controller>_<mode>" in help_text
