"""The vector env against N single envs: the same trajectories, rewards, costs, ends and rungs.

Sub-env i of ``StationVectorEnv(N, ...)`` reset with ``seed`` must be the single
``StationEnv`` reset with ``seed + i`` (and, after an episode ends, reset with
``seed=None``), shielded by ``ShieldWrapper`` with the exact solver (the batch's).
Actions come from policies driving the single envs, so both sides get the same ones.
"""
import functools

import gymnasium as gym
import numpy as np
import pytest
from helpers import exact_scenario, same_rows

import stlcbf_gym  # noqa: F401  (registers the ids)
from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.shield.active_set import SOLVED
from stlcbf_gym.policies import make_policy
from stlcbf_gym.rl import RewardSpec, RLRewardWrapper, TrainingSeeds, training_seed


def singles(config, n, shield, reward, train_seeds=None):
    envs = []
    for i in range(n):
        env = StationEnv(config)
        if shield:
            env = ShieldWrapper(env, mode=shield, timing=False)
        if reward is not None:
            env = RLRewardWrapper(env, reward)
        if train_seeds is not None:
            env = TrainingSeeds(env, *train_seeds, rank=i, n_envs=n, offset=5)
        envs.append(env)
    return envs


def step_both(venv, envs, actions):
    """Step the batch and each single env with ``actions``; assert the same ends, rung
    and input (bit for bit) per sub-env. Returns the batch's info and the singles' steps
    ``(obs, terminated, truncated, info)``."""
    _, _, term_v, trunc_v, info_v = venv.step(actions)
    stepped = []
    for i, env in enumerate(envs):
        o, _, term, trunc, info = env.step(actions[i])
        sf = info["safety_filter"]
        assert (term_v[i], trunc_v[i]) == (term, trunc)
        assert info_v["safety_filter"]["ladder"][i] == sf["ladder"]
        assert info_v["safety_filter"]["solver_iterations"][i] == sf["solver_iterations"]
        np.testing.assert_array_equal(info_v["safety_filter"]["u_safe"][i], sf["u_safe"])
        stepped.append((o, term, trunc, info))
    return info_v, stepped


CASES = [
    ("train_station_random.yaml", 0.05, "adaptive", "random"),
    ("train_station_random.yaml", 0.05, "fixed", "chase_person"),
    ("train_station_random.yaml", 0.05, None, "ram"),
    ("train_station.yaml", 0.05, "adaptive", None),
    ("example1.yaml", None, "fixed", None),
    ("example1.yaml", None, "adaptive", "flip"),
]


@pytest.mark.parametrize("name, dt, shield, policy_name", CASES)
def test_each_sub_env_follows_its_single_env(name, dt, shield, policy_name):
    n, seed, steps = 4, 7, 700
    config = exact_scenario(name, dt, short=name == "train_station_random.yaml")
    reward = RewardSpec() if policy_name == "random" else None
    train_seeds = (0, 1000) if policy_name == "ram" else None  # TrainingSeeds' schedule, as in training
    schedule = None if train_seeds is None else functools.partial(training_seed, *train_seeds, n, 5)
    venv = StationVectorEnv(n, config, shield=shield, reward=reward, episode_seeds=schedule)
    envs = singles(config, n, shield, reward, train_seeds)
    obs_v, _ = venv.reset(seed=seed)
    obs_s = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    policies = [make_policy(policy_name, env, seed + i) if policy_name else None for i, env in enumerate(envs)]
    episodes = 0
    for _ in range(steps):
        np.testing.assert_array_equal(obs_v, np.array(obs_s))
        actions = np.array([p(o) if p else np.zeros(3) for p, o in zip(policies, obs_s)], dtype=float)
        obs_v, reward_v, term_v, trunc_v, info_v = venv.step(actions)
        for i, env in enumerate(envs):
            o, r, term, trunc, info = env.step(actions[i])
            base = env.unwrapped
            assert (term_v[i], trunc_v[i]) == (term, trunc)
            assert reward_v[i] == r
            for key in ("cost", "collision", "speed_violation", "mission_satisfied", "mission_failed"):
                assert info_v[key][i] == info[key], key
            assert info_v["clearance"][i] == info["clearance"]
            if shield:
                sf = info["safety_filter"]
                assert info_v["safety_filter"]["ladder"][i] == sf["ladder"]
                assert info_v["safety_filter"]["P_c"][i] == sf["P_c"]
                assert info_v["safety_filter"]["solver_iterations"][i] == sf["solver_iterations"]
                np.testing.assert_array_equal(info_v["safety_filter"]["u_safe"][i], sf["u_safe"])
            if term or trunc:
                episodes += 1
                assert info_v["_final_obs"][i]
                np.testing.assert_array_equal(info_v["final_obs"][i], o)
                assert same_rows(info_v["tasks"][i], info["tasks"])
                o, _ = env.reset()
                if policies[i] is not None:
                    policies[i].reset(seed + i + 1000 * episodes)
            else:
                np.testing.assert_array_equal(venv.state[i], base.state)
            obs_s[i] = o
    if name == "train_station_random.yaml":
        assert episodes >= n  # autoreset was exercised


def dense_station() -> dict:
    """The randomised station with 60 obstacles (15 of them people, up to 1.5 * 0.8 * 3 =
    3.6 m/s: faster than the robot near them, a ScenarioWarning the tests that use it
    expect) drawn afresh per episode and deadlines that press."""
    config = exact_scenario("train_station_random.yaml", 0.05)
    config["obstacles"]["random"].update(region={"x": [1.0, 33.0], "y": [1.0, 17.0]}, n_static=45, n_moving=15,
                                         radius=[0.2, 0.4], amplitude=[0.5, 1.5], angular_speed=[0.3, 0.8],
                                         clearance=0.1)
    config["formula"] = ("F[0,6](dist(home_pose) <= 0.2) & F[6,16](dist(platform_1) <= 0.2) & "
                         "F[16,22](dist(corridor) <= 0.2) & F[22,28](dist(charge_pose) <= 0.2)")
    return config


@pytest.mark.filterwarnings("ignore::stlcbf_gym.ScenarioWarning")  # dense_station's people
def test_on_a_dense_station_each_step_solves_the_single_envs_qps():
    """60 obstacles (15 of them people) drawn afresh per episode and deadlines that press,
    so most steps go to rung 2 (the slack QPs, from each robot's last active set) and some
    end on rung 1 (P_c raised and the STL row re-formed alone), free-running: on long
    rung-2 stretches the closed loop amplifies any rounding difference (two single envs
    1e-13 m apart part), so the batch and the single filter must take the same numbers;
    every step's input, rung, barrier and pose agree bit for bit."""
    n, seed, steps = 6, 7, 250
    config = dense_station()
    config["horizon"] = 30.0
    venv = StationVectorEnv(n, config, shield="adaptive")
    envs = singles(config, n, "adaptive", None)
    venv.reset(seed=seed)
    obs_s = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    policies = [make_policy(("random", "ram", "chase_person")[i % 3], env, seed + i) for i, env in enumerate(envs)]
    rungs = np.zeros(4, dtype=int)
    for _ in range(steps):
        actions = np.array([p(o) for p, o in zip(policies, obs_s)], dtype=float)
        info_v, stepped = step_both(venv, envs, actions)
        for i, (env, (o, term, trunc, info)) in enumerate(zip(envs, stepped)):
            sf = info["safety_filter"]
            assert info_v["safety_filter"]["P_c"][i] == sf["P_c"]  # rung 1's P_c rule
            assert info_v["safety_filter"]["b"][i] == sf["b"]
            rungs[sf["ladder"]] += 1
            if term or trunc:
                o, _ = env.reset()
            else:
                np.testing.assert_array_equal(venv.state[i], env.unwrapped.state)
            obs_s[i] = o
    assert rungs[2] > 0.3 * n * steps and rungs[1] > 0.02 * n * steps, rungs  # the slack rungs and rung 1 were exercised


@pytest.mark.filterwarnings("ignore::stlcbf_gym.ScenarioWarning")  # dense_station's people
def test_float32_poses_are_filtered_as_their_float64_values():
    """The shield's compiled passes read the poses as given; float32 ones are taken as
    their float64 values (rung 1 re-forms the STL row from theta, and single-precision
    cos and sin would move it by 3e-8 relative). Two twins of the dense station of the
    test above, one shield handed the poses in float32, the other the same values in
    float64, take the same rungs and inputs at every step."""
    n = 6
    config = dense_station()

    class Rounded:
        """The shield, handed the poses rounded to float32 (kept as ``dtype``)."""

        def __init__(self, shield, dtype):
            self.shield, self.dtype = shield, dtype

        def __call__(self, state, *args):
            return self.shield(state.astype(np.float32).astype(self.dtype), *args)

        def __getattr__(self, name):
            return getattr(self.shield, name)

    twins = [StationVectorEnv(n, config, shield="adaptive") for _ in range(2)]
    for venv, dtype in zip(twins, (np.float32, np.float64)):
        venv.reset(seed=7)
        venv.filter = Rounded(venv.filter, dtype)
    rng, rungs = np.random.default_rng(7), np.zeros(4, dtype=int)
    for _ in range(150):
        actions = rng.uniform(-1.0, 1.0, (n, 3))
        (*_, info32), (*_, info64) = (venv.step(actions) for venv in twins)
        np.testing.assert_array_equal(info32["safety_filter"]["u_safe"], info64["safety_filter"]["u_safe"])
        np.testing.assert_array_equal(twins[0].state, twins[1].state)
        rungs += np.bincount(info64["safety_filter"]["ladder"], minlength=4)
    assert rungs[1] > 0 and rungs[2] > 0, rungs


def test_a_reset_mask_restarts_the_masked_sub_envs_and_leaves_the_others_running():
    """``reset(options={"reset_mask": mask})``: the masked sub-envs start the single env's
    episode of their seed, the others go on as if nothing happened (SyncVectorEnv's option)."""
    n, seed = 3, 11
    config = exact_scenario("train_station_random.yaml", 0.05)
    venv = StationVectorEnv(n, config, shield="adaptive")
    envs = singles(config, n, "adaptive", None)
    venv.reset(seed=seed)
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    rng = np.random.default_rng(0)
    for k in range(60):
        if k == 30:
            mask = np.array([True, False, True])
            obs_v, _ = venv.reset(seed=[100, 200, 300], options={"reset_mask": mask})
            for i in np.flatnonzero(mask):
                obs, _ = envs[i].reset(seed=(100, 200, 300)[i])
                np.testing.assert_array_equal(obs_v[i], obs)
            assert venv.time.tolist() == [0.0, 30 * venv.dt, 0.0]
        actions = rng.uniform(-1.0, 1.0, (n, 3))
        obs_v, _, _, _, info_v = venv.step(actions)
        for i, env in enumerate(envs):
            obs, *_, info = env.step(actions[i])
            np.testing.assert_array_equal(obs_v[i], obs)
            np.testing.assert_array_equal(venv.state[i], env.unwrapped.state)
            assert info_v["safety_filter"]["ladder"][i] == info["safety_filter"]["ladder"]


def test_the_final_info_is_masked_as_gymnasiums():
    """Gymnasium's SAME_STEP keys: ``final_obs`` / ``_final_obs`` and ``final_info`` /
    ``_final_info``, the masks the sub-envs whose episode ended."""
    venv = gym.make_vec("stlcbf_gym/TrainStationRandom-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        shield=None)
    venv.reset(seed=0)
    for _ in range(10_000):
        _, _, term, trunc, info = venv.step(np.zeros((2, 3)))
        if (term | trunc).any():
            break
    done = term | trunc
    assert done.any()
    np.testing.assert_array_equal(info["_final_info"], done)
    np.testing.assert_array_equal(info["_final_obs"], done)
    for i in np.flatnonzero(done):
        assert info["final_info"]["time"][i] == info["time"][i] > 0.0  # the last step's, as the top level's


def test_make_vec_builds_it_for_every_registered_id():
    for env_id in stlcbf_gym.ENV_IDS:
        for shield in ("adaptive", "fixed", None):
            venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", shield=shield)
            obs, _ = venv.reset(seed=0)
            assert obs.shape == (3, *venv.single_observation_space.shape)
            obs, reward, term, trunc, info = venv.step(np.zeros((3, 3)))
            assert reward.shape == (3,) and term.dtype == bool
            assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
            venv.close()


def test_reset_with_a_seed_seeds_the_vector_envs_own_np_random():
    """As Gymnasium's VectorEnv.reset: an int seed gives ``np_random`` the generator of
    ``seeding.np_random(seed)`` (the same draws again for the same seed, others for
    another); the sub-envs still start from seed + i (their first observations as the
    single envs'); a list of seeds leaves ``np_random`` where it was."""
    config = CONFIG_DIR / "example1.yaml"
    venv = StationVectorEnv(2, config, shield=None)
    draws = {}
    for seed in (3, 3, 4):
        obs, _ = venv.reset(seed=seed)
        draws.setdefault(seed, []).append(venv.np_random.random(5))
        assert venv.np_random_seed == seed
        np.testing.assert_array_equal(obs, [StationEnv(config).reset(seed=seed + i)[0] for i in range(2)])
    np.testing.assert_array_equal(draws[3][0], draws[3][1])
    np.testing.assert_array_equal(draws[3][0], gym.utils.seeding.np_random(3)[0].random(5))
    assert not np.array_equal(draws[3][0], draws[4][0])
    state = venv.np_random.bit_generator.state
    venv.reset(seed=[5, 6])
    assert venv.np_random.bit_generator.state == state

def test_bad_arguments_are_named():
    config = CONFIG_DIR / "example1.yaml"
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        StationVectorEnv(0, config)
    with pytest.raises(ValueError, match="shield must be one of"):
        StationVectorEnv(2, config, shield="always")
    venv = StationVectorEnv(2, config)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 3)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        venv.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((2, 3), np.nan))


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not __import__("torch").cuda.is_available(), reason="no CUDA device here"))])
def test_the_shield_on_torch_follows_the_numpy_shield(device):
    """The same solver on torch tensors (CPU, or CUDA where present) gives the numpy path's
    trajectories, rungs, warm starts kept (the plain rungs' active sets) and iterations
    of the solved plain QPs."""
    config = exact_scenario("train_station_random.yaml", 0.05, short=True)
    paths = []
    for dev in (None, device):
        venv = StationVectorEnv(4, config, shield="adaptive", device=dev)
        venv.reset(seed=3)
        rng = np.random.default_rng(0)
        states, rungs, starts, iterations = [], [], [], []
        for _ in range(150):
            _, _, _, _, info = venv.step(rng.uniform(-1, 1, (4, 3)))
            report = info["safety_filter"]
            states.append(venv.state.copy())
            rungs.append(report["ladder"].copy())
            starts.append(venv.filter.rungs.start.copy())
            plain = (report["ladder"] == 0) & (report["solver_status"] == SOLVED)
            iterations.append(np.where(plain, report["solver_iterations"], -1))
        paths.append(tuple(np.array(v) for v in (states, rungs, starts, iterations)))
    np.testing.assert_allclose(paths[1][0], paths[0][0], rtol=0, atol=1e-9)
    for mine, numpy_path in zip(paths[1][1:], paths[0][1:]):
        np.testing.assert_array_equal(mine, numpy_path)
    assert np.mean(paths[0][2][:, :, 0] >= 0) > 0.5  # most steps start warm


def test_render_draws_the_chosen_sub_env():
    venv = StationVectorEnv(3, CONFIG_DIR / "example1.yaml", render_mode="rgb_array", render_index=2)
    venv.reset(seed=0)
    venv.step(np.zeros((3, 3)))
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    venv.close()


def test_at_and_near_obstacle_centres_the_batch_takes_the_single_envs_rungs():
    """Robots put, every 10 steps, on or within 1 cm of one of their obstacles' centres
    (static or moving, at the step's start: the obstacle row's degenerate point, the row
    divided by 2 max(d, 1 mm)), with random
    references: the batch and the single envs take the same rungs and inputs (earlier,
    rounding of a ~1e11 m/s bound decided there, and the two paths split)."""
    n, steps = 4, 120
    config = exact_scenario("train_station_random.yaml", 0.05)
    venv = StationVectorEnv(n, config, shield="adaptive")
    envs = singles(config, n, "adaptive", None)
    venv.reset(seed=3)
    for i, env in enumerate(envs):
        env.reset(seed=3 + i)
    rng, rungs = np.random.default_rng(0), np.zeros(4, dtype=int)
    for step in range(steps):
        for i, env in enumerate(envs):
            base = env.unwrapped
            if step % 10 == 0:
                centres = base.world.obstacles(base.time)[0].copy()
                angle, offset = rng.uniform(0.0, 2.0 * np.pi), rng.choice([0.0, 1e-9, 1e-6, 5e-4, 2e-3, 1e-2])
                base.state[:2] = centres[rng.integers(len(centres))] + offset * np.array([np.cos(angle), np.sin(angle)])
            venv.state[i] = base.state
        _, stepped = step_both(venv, envs, rng.uniform(-1.0, 1.0, (n, 3)))
        for env, (_, term, trunc, info) in zip(envs, stepped):
            assert "braking" not in info["safety_filter"]["solver_status"]  # the emergency rung solves, at the centre too
            rungs[info["safety_filter"]["ladder"]] += 1
            if term or trunc:
                env.reset()
    assert rungs[3] >= n * steps // 10, rungs  # every placement went to the emergency rung
