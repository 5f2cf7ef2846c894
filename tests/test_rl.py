"""RL tools: evaluation metrics (Wilson CI, jerk, people), the RL reward, seeds, vec envs,
the training config, the evaluate CLI (controllers, shield flags, parallel episodes, errors),
and the shipped model."""
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import write_train_config

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.cli import evaluate
from stlcbf_gym.core.observation import GOAL_OFFSET
from stlcbf_gym.evaluation import episode_metrics, mean_jerk, run_episode, summarize, wilson_interval
from stlcbf_gym.rl import (HELD_OUT_SEEDS, ConfigError, RewardSpec, RLRewardWrapper, TrainingSeeds,
                           env_factory, load_train_config)

ROOT = Path(__file__).resolve().parent.parent
RANDOM = CONFIG_DIR / "train_station_random.yaml"
MODEL = ROOT / "models" / "ppo_train_station.zip"


# ------------------------------------------------------------------ metrics
@pytest.mark.parametrize("k, n", [(0, 200), (198, 200), (5, 20), (20, 20), (1, 1)])
def test_wilson_matches_the_textbook_formula(k, n):
    z = 1.959963984540054  # the 97.5% normal quantile
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low, high = wilson_interval(k, n)
    assert low == pytest.approx(max(centre - half, 0.0), abs=1e-12)
    assert high == pytest.approx(min(centre + half, 1.0), abs=1e-12)


def test_wilson_literal_values():
    assert wilson_interval(0, 200) == pytest.approx([0.0, 0.0188453264], abs=1e-9)
    assert wilson_interval(5, 20) == pytest.approx([0.1118617014, 0.4687008776], abs=1e-9)
    assert wilson_interval(0, 0) is None


@pytest.mark.parametrize("k, n, conf, match", [(3, 2, 0.95, "successes"), (-1, 5, 0.95, "successes"),
                                                (1, -1, 0.95, "trials"), (1, 5, 1.0, "confidence")])
def test_wilson_bad_arguments(k, n, conf, match):
    with pytest.raises(ValueError, match=match):
        wilson_interval(k, n, conf)


def test_mean_jerk_of_known_curves():
    dt = 0.05
    t = np.arange(0, 2.0 + dt / 2, dt)
    line = np.column_stack([1.5 * t, -0.5 * t])       # constant velocity: no jerk
    assert mean_jerk(line, dt) == pytest.approx(0.0, abs=1e-9)
    parabola = np.column_stack([t**2, 0 * t])         # constant acceleration: no jerk
    assert mean_jerk(parabola, dt) == pytest.approx(0.0, abs=1e-6)
    cubic = np.column_stack([t**3, 2 * t**3])         # d3/dt3 = (6, 12): |j| = 6 sqrt(5)
    assert mean_jerk(cubic, dt) == pytest.approx(6 * math.sqrt(5), rel=1e-6)
    assert mean_jerk(line[:3], dt) is None
    with pytest.raises(ValueError, match="dt"):
        mean_jerk(line, 0.0)


@pytest.fixture(scope="module")
def nominal_random_episode():
    env = ShieldWrapper(StationEnv(load_scenario(RANDOM)))
    record = run_episode(env, lambda obs: np.zeros(3, dtype=np.float32), seed=HELD_OUT_SEEDS[0])
    return record, episode_metrics(record, env.unwrapped), env.unwrapped


def test_new_episode_metrics(nominal_random_episode):
    record, m, base = nominal_random_episode
    assert m["steps"] == len(record.speed)
    assert m["intervention_fraction"] == pytest.approx(np.mean(record.intervened))
    assert 0.0 < m["intervention_fraction"] <= 1.0  # u_ref = 0: the filter moves the robot
    assert m["mean_jerk"] == pytest.approx(mean_jerk(record.states[:, :2], base.dt))
    # people: the moving obstacles only, and never closer than the closest obstacle of all
    assert m["min_distance_to_people"] is not None and m["min_distance_to_people"] >= m["min_clearance"]
    people = np.inf
    for t, q in zip(record.times, record.states[:, :2]):
        pos, _, radii = base.world.obstacles(t)
        people = min(people, np.min(np.linalg.norm(pos[3:] - q, axis=1) - radii[3:] - base.robot.body_radius))
    assert m["min_distance_to_people"] == pytest.approx(people)
    # the randomised station is safe under the shield at its dt (0.05 s)
    assert m["satisfied"] and not m["collision"] and not m["speed_violation"]


def test_summary_has_the_issue_columns(nominal_random_episode):
    _, m, _ = nominal_random_episode
    other = dict(m, satisfied=False, collision=True, steps=100, intervention_fraction=0.0, mean_jerk=1.0)
    s = summarize([m, other], "x", "nominal", "adaptive", np.array([1e-4, np.nan]))
    assert s["satisfaction_rate"] == 0.5 and s["satisfaction_ci"] == pytest.approx(wilson_interval(1, 2))
    assert s["collision_ci"] == pytest.approx(wilson_interval(1, 2))
    assert s["speed_violation_ci"] == pytest.approx(wilson_interval(0, 2))
    pooled = (m["intervention_fraction"] * m["steps"]) / (m["steps"] + 100)
    assert s["intervention_fraction"] == pytest.approx(pooled)
    assert s["mean_jerk"] == pytest.approx((m["mean_jerk"] + 1.0) / 2)
    assert s["shield"] is True and s["mean_mission_time"] == s["mean_total_time"]
    assert list(s)[-1] == "per_episode"


# ------------------------------------------------------------------- reward
def _person_scenario(make_scenario):
    return make_scenario(obstacles={"moving": [{"center": [3.2, 5.0], "amplitude": 0.0, "petals": 1.0,
                                                "angular_speed": 0.0, "radius": 0.3}]})


def test_reward_terms_sum_to_the_reward_and_zero_weights_give_the_env_reward(make_scenario):
    sc = _person_scenario(make_scenario)
    zero = RewardSpec(holding=0, time=0, intervention=0, jerk=0, comfort=0, cost=0)
    plain, wrapped = ShieldWrapper(StationEnv(sc)), RLRewardWrapper(ShieldWrapper(StationEnv(sc)), zero)
    full = RLRewardWrapper(ShieldWrapper(StationEnv(sc)), RewardSpec())
    rng = np.random.default_rng(0)
    for env in (plain, wrapped, full):
        env.reset(seed=1)
    for _ in range(40):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        _, r0, *_ = plain.step(a)
        _, r1, *_ = wrapped.step(a)
        _, r2, _, _, info = full.step(a)
        assert r1 == pytest.approx(r0)
        assert r2 == pytest.approx(sum(info["reward_terms"].values()))
        assert info["reward_terms"]["env"] == pytest.approx(r0)
    # random actions near a person: the shield intervenes, the penalties bite
    assert full.step(np.ones(3, dtype=np.float32))[4]["reward_terms"]["intervention"] < 0.0


def test_intervention_and_comfort_terms_are_exact(make_scenario):
    sc = _person_scenario(make_scenario)
    w = RewardSpec(intervention=2.0, comfort=3.0, comfort_distance=1.0)
    env = RLRewardWrapper(ShieldWrapper(StationEnv(sc)), w)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    base = env.unwrapped
    terms, sf = info["reward_terms"], info["safety_filter"]
    assert terms["intervention"] == pytest.approx(-2.0 * sc.dt * sf["intervention_norm"] * base.robot.wheel_radius)
    gap = np.linalg.norm(base.state[:2] - np.array([3.2, 5.0])) - 0.3 - 0.2 - sc.filter.obstacle_margin
    assert terms["comfort"] == pytest.approx(-3.0 * sc.dt * max(0.0, 1.0 - gap))
    assert terms["comfort"] < 0.0
    # unshielded: no intervention term, and standing still far from people costs no comfort
    bare = RLRewardWrapper(StationEnv(make_scenario()), w)
    bare.reset(seed=0)
    t = bare.step(np.zeros(3, dtype=np.float32))[4]["reward_terms"]
    assert t["intervention"] == 0.0 and t["comfort"] == 0.0 and t["jerk"] == 0.0


def test_jerk_term_matches_the_positions(make_scenario):
    sc = make_scenario()
    w = RewardSpec(jerk=1.0)
    env = RLRewardWrapper(StationEnv(sc), w)
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    positions, terms = [env.unwrapped.state[:2].copy()], []
    for _ in range(6):
        _, _, _, _, info = env.step(rng.uniform(-0.4, 0.4, 3).astype(np.float32))
        positions.append(env.unwrapped.state[:2].copy())
        terms.append(info["reward_terms"]["jerk"])
    p = np.array(positions)
    jerk = np.linalg.norm(np.diff(p, n=3, axis=0), axis=1) / sc.dt**3
    assert terms[:2] == [0.0, 0.0]
    assert terms[2:] == pytest.approx(list(-sc.dt * jerk))


def test_cost_term_without_the_shield(make_scenario):
    env = RLRewardWrapper(StationEnv(make_scenario()), RewardSpec(cost=5.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))  # 3 m/s > 1.5 m/s
    assert info["cost"] == 1.0 and info["reward_terms"]["cost"] == -5.0


def _toward_goal(obs, speed=1.0):
    """Head for the observation's current goal at ``speed`` m/s (twist scale 3 m/s)."""
    g = obs[GOAL_OFFSET]
    d = float(np.linalg.norm(g))
    return np.zeros(3, np.float32) if d < 1e-9 else np.array([*(g / d * speed / 3.0), 0.0], np.float32)


def test_holding_progress_counts_only_between_tasks():
    env = RLRewardWrapper(ShieldWrapper(StationEnv(load_scenario(RANDOM))), RewardSpec())
    obs, _ = env.reset(seed=0)
    mission = env.unwrapped.mission
    holding_terms, active_terms = [], []
    for _ in range(400):  # the first task is met before 10 s; then the robot holds until t = 10 s
        was_holding = mission.current is not None and not mission.current.active
        d0 = float(np.linalg.norm(obs[GOAL_OFFSET]))
        obs, _, _, _, info = env.step(_toward_goal(obs))
        still = was_holding and mission.current is not None and not mission.current.active
        if still:
            assert info["reward_terms"]["holding"] == pytest.approx(d0 - np.linalg.norm(obs[GOAL_OFFSET]), abs=1e-5)
            assert info["reward_terms"]["time"] == 0.0
            holding_terms.append(info["reward_terms"]["holding"])
        elif not was_holding:
            assert info["reward_terms"]["holding"] == 0.0 and info["reward_terms"]["time"] < 0.0
            active_terms.append(info)
    assert holding_terms and active_terms
    assert sum(holding_terms) > 0.5  # it headed for the platform while waiting for the window


# -------------------------------------------------------------------- seeds
def test_training_seeds_are_disjoint_across_ranks_and_from_the_held_out_range():
    seen = []
    for rank in range(3):
        env = TrainingSeeds(StationEnv(load_scenario(RANDOM)), 0, HELD_OUT_SEEDS[0], rank=rank, n_envs=3, offset=17)
        for _ in range(4):
            _, info = env.reset(seed=HELD_OUT_SEEDS[0] + 5)  # a passed seed is replaced
            seen.append(info["seed"])
    assert len(set(seen)) == len(seen)
    assert all(0 <= s < HELD_OUT_SEEDS[0] for s in seen)
    with pytest.raises(ValueError, match="rank"):
        TrainingSeeds(StationEnv(load_scenario(RANDOM)), 0, 10, rank=3, n_envs=3)


def test_random_station_draws_are_reproducible_and_vary():
    env = StationEnv(load_scenario(RANDOM))
    a = env.reset(seed=100000)[0]
    b = env.reset(seed=100001)[0]
    c = env.reset(seed=100000)[0]
    assert np.array_equal(a, c) and not np.array_equal(a, b)
    start = env.places["charge_pose"]
    assert np.all(np.abs(env.state[:2] - start) <= 0.3) and not np.array_equal(env.state[:2], start)


# ---------------------------------------------------------------- vec envs
def test_shielded_env_under_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    fns = [env_factory(RANDOM, reward=RewardSpec(), train_seeds=(0, 1000), rank=i, n_envs=2, compact_info=True)
           for i in range(2)]
    venv = SubprocVecEnv(fns)
    try:
        obs = venv.reset()
        assert obs.shape == (2, 29)
        for _ in range(5):
            obs, reward, done, infos = venv.step(np.zeros((2, 3), dtype=np.float32))
        assert all(info["safety_filter"]["ladder"] in (0, 1, 2, 3) for info in infos)
        assert all("reward_terms" in info for info in infos)
        assert not np.array_equal(obs[0], obs[1])  # different seeds, different layouts
    finally:
        venv.close()


def test_shielded_env_under_gymnasium_make_vec():
    from functools import partial

    venv = gym.make_vec("stlcbf_gym/TrainStation-v0", num_envs=2, vectorization_mode="async", config=str(RANDOM),
                        wrappers=[partial(ShieldWrapper, mode="adaptive"), RLRewardWrapper])
    try:
        obs, _ = venv.reset(seed=[1, 2])
        for _ in range(5):
            obs, reward, terminated, truncated, infos = venv.step(np.zeros((2, 3), dtype=np.float32))
        assert obs.shape == (2, 29) and np.all(np.isfinite(reward))
        assert "safety_filter" in infos and infos["safety_filter"]["ladder"].shape == (2,)
    finally:
        venv.close()


# ------------------------------------------------------------------ config
def test_shipped_training_config_is_valid():
    config, scenario = load_train_config(CONFIG_DIR / "ppo.yaml")
    assert scenario == RANDOM.resolve() and config.shield and config.mode == "adaptive"
    lo, hi = config.train_seeds
    assert hi <= HELD_OUT_SEEDS[0] or lo >= HELD_OUT_SEEDS[1]


@pytest.mark.parametrize("change, match", [
    ({"train_seeds": [99000, 100100]}, "overlaps the held-out"),
    ({"train_seeds": [10, 10]}, "low < high"),
    ({"ppo.batch_size": 100000}, "batch_size"),
    ({"reward.jerk": -1.0}, "reward.jerk"),
    ({"n_envs": 0}, "n_envs"),
    ({"total_timesteps": 0}, "total_timesteps"),
    ({"mode": "lazy"}, "mode"),
    ({"bogus": 1}, "bogus"),
    ({"scenario": "nowhere.yaml"}, "does not exist"),
    ({"name": "a/b"}, "name"),
])
def test_bad_training_config_is_a_clear_error(tmp_path, change, match):
    with pytest.raises(ConfigError, match=match):
        load_train_config(write_train_config(tmp_path, **change))


def test_missing_or_broken_training_config(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_train_config(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="YAML syntax error at line"):
        load_train_config(bad)


# ---------------------------------------------------------------- evaluate
def _eval(tmp_path, *argv):
    return evaluate.main(["--config", str(RANDOM), "--no-progress", "--out", str(tmp_path), "--overwrite", *argv])


@pytest.mark.parametrize("argv, match", [
    (["--controller", "ppo"], "--controller ppo needs --model"),
    (["--controller", "random", "--model", "x.zip"], "--model/--vecnormalize/--no-vecnormalize are for --controller ppo"),
    (["--controller", "nominal", "--no-shield"], "cannot run with --no-shield"),
    (["--controller", "zero", "--no-shield", "--mode", "fixed"], "no meaning with --no-shield"),
    (["--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["--workers", "0"], "--workers must be >= 1, got 0"),
    (["--seed-start", "-3"], "--seed-start must be >= 0"),
    (["--controller", "greedy"], "invalid choice"),
])
def test_evaluate_bad_arguments(capsys, argv, match):
    with pytest.raises(SystemExit) as exc:
        evaluate.parse_args(["--config", str(RANDOM), *argv])
    assert exc.value.code == 2 and match in capsys.readouterr().err


def test_evaluate_bad_model_files(tmp_path, capsys):
    assert _eval(tmp_path, "--controller", "ppo", "--model", str(tmp_path / "none.zip")) == 2
    assert "does not exist" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip")
    (tmp_path / "corrupt_vecnormalize.pkl").write_bytes(b"junk")
    assert _eval(tmp_path / "o", "--controller", "ppo", "--model", str(corrupt)) == 2
    assert "cannot load it as a PPO model" in capsys.readouterr().err
    lonely = tmp_path / "lonely.zip"
    lonely.write_bytes(MODEL.read_bytes())
    assert _eval(tmp_path / "o", "--controller", "ppo", "--model", str(lonely)) == 2
    assert "VecNormalize statistics" in capsys.readouterr().err


def test_parallel_episodes_equal_serial_ones(tmp_path):
    common = ["--controller", "random", "--episodes", "3", "--seed-start", str(HELD_OUT_SEEDS[0])]
    assert _eval(tmp_path / "serial", *common, "--workers", "1") == 0
    assert _eval(tmp_path / "parallel", *common, "--workers", "2") == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("serial", "parallel"))
    strip = lambda eps: [{k: v for k, v in e.items() if k != "filter_time_us"} for e in eps]  # noqa: E731
    assert strip(a["per_episode"]) == strip(b["per_episode"])
    assert a["seeds"] == list(range(HELD_OUT_SEEDS[0], HELD_OUT_SEEDS[0] + 3))
    assert a["collision_rate"] == 0.0 and a["speed_violation_rate"] == 0.0


def test_unshielded_zero_controller_stands_still_and_fails(tmp_path, capsys):
    assert _eval(tmp_path, "--controller", "zero", "--no-shield", "--episodes", "1", "--workers", "1") == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["shield"] is False and s["mode"] is None and s["satisfaction_rate"] == 0.0
    assert s["intervention_fraction"] == 0.0 and s["satisfaction_ci"][0] == 0.0
    assert not (tmp_path / "barrier.png").exists() and (tmp_path / "speed.png").exists()
    assert evaluate.main(["--compare", str(tmp_path / "summary.json")]) == 0
    out = capsys.readouterr().out
    assert "interv. frac." in out and "min d people" in out and " off " in out


# ------------------------------------------------------------ shipped model
def test_shipped_model_is_small_and_runs_safely_under_the_shield(tmp_path):
    assert MODEL.is_file() and MODEL.stat().st_size < 2_000_000
    stats = MODEL.with_name(MODEL.stem + "_vecnormalize.pkl")
    assert stats.is_file() and MODEL.stat().st_size + stats.stat().st_size < 2_000_000
    assert _eval(tmp_path, "--controller", "ppo", "--model", str(MODEL), "--episodes", "2",
                 "--seed-start", str(HELD_OUT_SEEDS[0]), "--workers", "2") == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["controller"] == "ppo" and s["shield"] is True
    assert s["collision_rate"] == 0.0 and s["speed_violation_rate"] == 0.0
    assert s["satisfaction_rate"] == 1.0
