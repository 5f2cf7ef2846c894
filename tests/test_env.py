"""The Gymnasium environment and the ShieldWrapper: API contract, seeding, costs."""
import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import stlcbf_gym
from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv, load_scenario

INFO_KEYS = {"u_ref", "u_safe", "intervened", "intervention_norm", "b", "b_tasks", "h_obstacles", "v_max", "speed",
             "mode", "t_star", "P_c", "at_risk", "solver_status", "solver_iterations", "solve_time_s", "ladder",
             "stl_slack"}


@pytest.mark.parametrize("shielded", [False, True])
def test_env_checkers(shielded):
    """Both checkers pass, bare and shielded. The shield reports no wall-clock times here
    (``timing=False``): Gymnasium's checker compares two infos for determinism."""
    env = StationEnv(CONFIG_DIR / "train_station.yaml", render_mode="rgb_array")
    if shielded:
        env = ShieldWrapper(env, timing=False)
    gym_check_env(env)
    sb3_check_env(env, warn=True)


@pytest.mark.parametrize("env_id", sorted(stlcbf_gym.ENV_IDS))
@pytest.mark.parametrize("shielded", [False, True])
def test_checkers_pass_on_every_id_with_default_arguments(env_id, shielded):
    """Gymnasium's and SB3's checkers on gym.make(id), bare and under ShieldWrapper with its
    defaults: the default info is deterministic (no wall-clock times)."""
    env = gym.make(env_id)
    if shielded:
        env = ShieldWrapper(env)
    gym_check_env(env)
    sb3_check_env(env, warn=True)


def test_make_with_config_keyword():
    env = gym.make("stlcbf_gym/TrainStation-v0", config=str(CONFIG_DIR / "example1.yaml"))
    assert env.unwrapped.scenario.name == "example1"


def test_make_with_a_dict_config_validates_it_as_a_file():
    data = yaml.safe_load((CONFIG_DIR / "example1.yaml").read_text())
    env = gym.make("stlcbf_gym/TrainStation-v0", config=data)
    assert env.unwrapped.scenario == load_scenario(CONFIG_DIR / "example1.yaml")
    data["dt"] = -1.0
    with pytest.raises(stlcbf_gym.ScenarioError, match=r"(?s)given as a dict.*field 'dt' = -1\.0: .*greater than 0"):
        gym.make("stlcbf_gym/TrainStation-v0", config=data)


def test_info_contract_every_step():
    env = ShieldWrapper(gym.make("stlcbf_gym/TrainStation-v0"), mode="adaptive")
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(env.action_space.sample())
        sf = info["safety_filter"]
        assert INFO_KEYS <= set(sf)
        assert sf["mode"] == "adaptive" and sf["ladder"] in (0, 1, 2, 3)
        assert np.all(np.isfinite(sf["u_safe"])) and sf["u_safe"].shape == (3,)
        assert info["cost"] in (0.0, 1.0)


def test_same_seed_same_trajectory():
    def rollout():
        env = ShieldWrapper(StationEnv(CONFIG_DIR / "train_station.yaml"))
        env.action_space.seed(3)
        obs, _ = env.reset(seed=11)
        out = [obs]
        for _ in range(300):
            obs, *_ = env.step(env.action_space.sample())
            out.append(obs)
        return np.array(out)

    assert np.array_equal(rollout(), rollout())


def test_bad_actions():
    env = StationEnv(CONFIG_DIR / "train_station.yaml")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    # Out of bounds is clipped: [5, 0, 0] moves exactly like [1, 0, 0].
    a, b = StationEnv(CONFIG_DIR / "train_station.yaml"), StationEnv(CONFIG_DIR / "train_station.yaml")
    a.reset(seed=0), b.reset(seed=0)
    a.step(np.array([5.0, 0.0, 0.0])), b.step(np.array([1.0, 0.0, 0.0]))
    assert np.array_equal(a.state, b.state)


def test_unshielded_collision_costs_and_terminates():
    """Driving straight at the kiosk without the shield collides; with it, it does not."""
    sc = load_scenario(CONFIG_DIR / "train_station.yaml")
    kiosk = np.array(sc.obstacles.static[0].center)
    for shielded in (False, True):
        env = StationEnv(sc)
        env = ShieldWrapper(env) if shielded else env
        env.reset(seed=0)
        base = env.unwrapped
        collided = False
        for _ in range(2000):
            direction = kiosk - base.state[:2]
            action = np.append(direction / np.linalg.norm(direction) * 0.5, 0.0)  # 1.5 m/s at the kiosk
            _, _, terminated, truncated, info = env.step(action)
            collided |= info["collision"]
            if collided:
                assert info["cost"] == 1.0 and terminated
            if terminated or truncated:
                break
        assert collided is (not shielded)


def test_speed_violation_costs_without_shield():
    env = StationEnv(CONFIG_DIR / "train_station.yaml")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0]))  # 3 m/s in the 1.5 m/s zone
    assert info["speed_violation"] and info["cost"] == 1.0
    assert info["speed"] == pytest.approx(3.0)


def test_observation_layout():
    env = StationEnv(CONFIG_DIR / "train_station.yaml")
    obs, _ = env.reset(seed=0)
    sc = env.scenario
    start, home = sc.place("charge_pose"), sc.place("home_pose")
    assert obs.shape == env.observation_space.shape and env.observation_space.contains(obs)
    assert np.allclose(obs[0:2], start) and np.allclose(obs[2:4], [1.0, 0.0])
    assert np.allclose(obs[5:7], home - start, atol=1e-6)  # the first goal, relative
    assert obs[7] == pytest.approx(10.0) and obs[8] == 0.0 and obs[10] == 1.0
    assert obs[9] == pytest.approx(1.5)
    # nearest obstacle first, present flag set
    pos, _, _ = env.world.obstacles(0.0)
    d = np.linalg.norm(pos - start, axis=1)
    assert np.allclose(obs[11:13], pos[np.argmin(d)] - start, atol=1e-5) and obs[16] == 1.0


def test_render_rgb_array():
    env = gym.make("stlcbf_gym/TrainStation-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0  # not a blank image


def test_truncated_at_horizon():
    """A G task that keeps holding is decided only at its end; the episode then terminates,
    and an episode whose formula is decided later than the horizon is truncated."""
    sc = load_scenario(CONFIG_DIR / "example1.yaml")
    data = sc.model_dump()
    data["formula"] = "G[0,2](dist(goal) >= 1)"
    data["horizon"] = 1.0
    with pytest.raises(stlcbf_gym.ScenarioError, match="horizon"):
        stlcbf_gym.Scenario.from_dict(data)
    data["horizon"] = 2.0
    env = StationEnv(stlcbf_gym.Scenario.from_dict(data))
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(3))
        steps += 1
        if terminated or truncated:
            break
    assert steps == 200 and terminated and info["mission_satisfied"]


def test_render_fps_matches_dt_so_that_video_time_is_simulated_time():
    for name in ("train_station.yaml", "train_station_random.yaml"):
        env = StationEnv(CONFIG_DIR / name, render_mode="rgb_array")
        assert env.metadata["render_fps"] == pytest.approx(1.0 / env.dt)
    assert StationEnv.metadata["render_fps"] == 20  # the class default is left alone


def _non_interactive_backend() -> bool:
    import matplotlib.pyplot as plt
    from matplotlib.backends import BackendFilter, backend_registry
    return plt.get_backend().lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE)


@pytest.mark.skipif(not _non_interactive_backend(), reason="a display is available here")
def test_human_rendering_without_a_display_warns():
    env = StationEnv(CONFIG_DIR / "example1.yaml", render_mode="human")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode='human' shows nothing here"):
        env.render()
    env.close()
