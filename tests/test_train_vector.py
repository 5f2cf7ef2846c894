"""PPO on the batched vector env (``vec_env: vector``): the SB3 stream it gives equals the
process path's (DummyVecEnv of the single-env chain) step for step, seeds included; PPO
learns on it under VecNormalize; train_ppo.py's ``--num-envs`` trains, checkpoints and resumes."""
import json

import numpy as np
import pytest
from helpers import exact_scenario, same_rows, write_train_config

from stlcbf_gym.rl import ConfigError, MissionStatsCallback, TrainConfig, load_train_config, make_vec
from stlcbf_gym.scenario import Scenario
from stlcbf_gym.cli import train as train_cli


SEEDS = (0, 1000)
OFFSET = 5


def config(vec_env: str, n_envs: int, **ppo) -> TrainConfig:
    return TrainConfig(name="t", scenario="unused.yaml", total_timesteps=1, n_envs=n_envs, vec_env=vec_env,
                       train_seeds=SEEDS, ppo={"n_steps": 32, "batch_size": 32, "n_epochs": 1, "net_arch": [16, 16],
                                               **ppo})


def test_vector_path_gives_the_process_paths_stream_and_seeds():
    """Same obs, rewards, dones, terminal observations, Monitor episode records; the seed of
    env ``rank``'s ``k``-th episode is ``low + (offset + rank + n_envs k) mod (high - low)``."""
    n, steps = 3, 320  # the short mission's horizon is 300 steps: every env ends at least once
    sc = Scenario.from_dict(exact_scenario("train_station_random.yaml", short=True))
    vector = make_vec(config("vector", n), sc, seed_offset=OFFSET)
    dummy = make_vec(config("dummy", n), sc, seed_offset=OFFSET)
    obs_v, obs_d = vector.reset(), dummy.reset()
    assert [info["seed"] for info in dummy.reset_infos] == [5, 6, 7]
    seeds = [[5], [6], [7]]
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        np.testing.assert_allclose(obs_v, obs_d, rtol=0, atol=1e-5)
        actions = rng.uniform(-1, 1, (n, 3))
        obs_v, rew_v, done_v, infos_v = vector.step(actions)
        obs_d, rew_d, done_d, infos_d = dummy.step(actions)
        np.testing.assert_array_equal(done_v, done_d)
        np.testing.assert_allclose(rew_v, rew_d, rtol=0, atol=1e-5)
        for i in np.flatnonzero(done_d):
            ends += 1
            v, d = infos_v[i], infos_d[i]
            np.testing.assert_allclose(v["terminal_observation"], d["terminal_observation"], rtol=0, atol=1e-5)
            assert v["TimeLimit.truncated"] == d["TimeLimit.truncated"]
            assert v["episode"]["l"] == d["episode"]["l"]
            assert v["episode"]["r"] == pytest.approx(d["episode"]["r"], rel=1e-4, abs=1e-3)  # float32 sums
            assert v["episode"]["mission_satisfied"] == d["episode"]["mission_satisfied"]
            assert same_rows(v["tasks"], d["tasks"])
            seeds[i].append(dummy.reset_infos[i]["seed"])
    assert ends >= n
    # hand-derived: rank i's episodes k = 0, 1, ... have seeds 5 + i + 3 k
    assert all(s == [OFFSET + i + n * k for k in range(len(s))] for i, s in enumerate(seeds))


def test_tiny_ppo_learns_on_the_vector_env_under_vecnormalize():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    sc = Scenario.from_dict(exact_scenario("train_station_random.yaml", dt=0.1, short=True))  # 150-step episodes
    cfg = config("vector", 2, n_steps=64, batch_size=64)
    venv = VecNormalize(make_vec(cfg, sc), gamma=cfg.ppo.gamma, clip_obs=cfg.normalize.clip_obs)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16, 16]})
    stats = MissionStatsCallback()
    model.learn(total_timesteps=384, callback=stats)
    assert model.num_timesteps == 384
    assert venv.obs_rms.count > 384  # the running statistics saw every step
    assert np.all(np.abs(venv.reset()) <= cfg.normalize.clip_obs)
    assert stats._episodes >= 1  # 192 steps per env: an episode ended in the last rollout


def test_num_envs_trains_checkpoints_and_resumes(tmp_path):
    path = write_train_config(tmp_path, name="vec", total_timesteps=256, checkpoint_every=128, **{
        "ppo.n_steps": 32, "ppo.batch_size": 64, "ppo.n_epochs": 1, "ppo.net_arch": [8]})
    runs = tmp_path / "runs"
    argv = ["--runs-dir", str(runs), "--no-progress"]
    assert train_cli.main([*argv, "--config", str(path), "--num-envs", "4"]) == 0
    run = runs / "vec"
    saved, _ = load_train_config(run / "config.yaml")
    assert (saved.vec_env, saved.n_envs) == ("vector", 4)
    assert json.loads((run / "checkpoints" / "latest.json").read_text())["num_timesteps"] == 256
    assert train_cli.main([*argv, "--config", str(path), "--resume", "--total-timesteps", "384"]) == 0
    stats = json.loads((run / "train_stats.json").read_text())
    assert (stats["vec_env"], stats["n_envs"], stats["num_timesteps"]) == ("vector", 4, 384)
    assert [s["end_steps"] for s in stats["segments"]] == [256, 384]


@pytest.mark.parametrize("flags, message", [
    (["--num-envs", "0"], "--num-envs must lie in [1, 8192]"),
    (["--num-envs", "8193"], "--num-envs must lie in [1, 8192]"),
    (["--num-envs", "4", "--n-envs", "4"], "not allowed with argument"),
    (["--resume", "--name", "x", "--num-envs", "4"], "--num-envs"),
])
def test_num_envs_argument_errors(flags, message, capsys):
    with pytest.raises(SystemExit):
        train_cli.parse_args(["--config", "c.yaml", *flags])
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("vec_env, n_envs, message", [
    ("subproc", 65, "field 'n_envs' = 65 must be <= 64 with vec_env 'subproc'"),
    ("dummy", 100, "field 'n_envs' = 100 must be <= 64 with vec_env 'dummy'"),
    ("vector", 8193, "less than or equal to 8192"),
])
def test_n_envs_bounds_per_engine(vec_env, n_envs, message, tmp_path):
    path = write_train_config(tmp_path, vec_env=vec_env, n_envs=n_envs)
    with pytest.raises(ConfigError, match="n_envs") as err:
        load_train_config(path)
    assert message in str(err.value)
