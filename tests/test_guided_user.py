"""The guided user (METHOD.md §11): the model, the view and band rows, the env and the batch.

The rows are checked against finite differences of their barriers along the closed-loop
motion, with the barriers written independently in polar form (``h1 = d sin(alpha - beta)``,
``h2 = d sin(alpha + beta)`` for the user at distance d and bearing beta); the sector test
against a hand computation at +-alpha.
"""
import math

import numpy as np
import pytest
import yaml

import stlcbf_gym  # noqa: F401  (registers the ids)
from stlcbf_gym import CONFIG_DIR, ScenarioError, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.core.user import ROWS, GuidedUser, UserRows, user_report, user_rows
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.robot import OmniRobot
from stlcbf_gym.scenario import UserSpec
from stlcbf_gym.user_evaluation import user_band_robustness

ALPHA = math.radians(60.0)


def guided(dt: float = 0.01, **user) -> dict:
    """The guided station (exact solver, step ``dt`` s) with ``user`` fields changed."""
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided.yaml").read_text())
    data["filter"]["solver"], data["dt"] = "exact", dt
    data["user"].update(user)
    return data


def polar_barriers(spec: UserSpec, robot_state, q, body_radius, margin) -> np.ndarray:
    """The five barriers from their definitions: (h1, h2, h_far, h_near, h_personal)."""
    rel = q - robot_state[:2]
    d = math.hypot(*rel)
    beta = math.atan2(rel[1], rel[0]) - robot_state[2]
    a = math.radians(spec.fov_half_angle_deg)
    keep_out = body_radius + spec.personal_space + margin
    return np.array([d * math.sin(a - beta), d * math.sin(a + beta), spec.d_max**2 - d * d,
                     d * d - spec.d_min**2, d * d - keep_out**2])


def test_rows_match_finite_differences_of_the_barriers_along_the_motion():
    rng = np.random.default_rng(3)
    robot = OmniRobot()
    spec = UserSpec(k_fov=1.3, k_band=0.7)
    k_obstacle, margin = 2.0, 0.05
    dt, v_max = 0.05, 1.5
    rows = UserRows(spec, robot.body_radius, k_obstacle, margin, robot.g(0.0), 1e30, dt)
    gains = np.array([spec.k_fov, spec.k_fov, spec.k_band, spec.k_band, k_obstacle])
    for _ in range(20):
        state = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        q = state[:2] + rng.uniform(0.8, 2.5) * np.array([math.cos(phi := rng.uniform(-np.pi, np.pi)), math.sin(phi)])
        qdot = rng.uniform(-1.0, 1.0, 2)
        u = rng.uniform(-30, 30, 3)  # wheel speeds, rad/s
        A, lower, h = np.zeros((1, 5, 3)), np.zeros((1, 5)), np.zeros((1, 5))
        user_rows(rows, state[None, :2], state[None, 2], q[None], qdot[None], np.array([v_max]), A, lower, h)
        np.testing.assert_allclose(h[0], polar_barriers(spec, state, q, robot.body_radius, margin), atol=1e-12)
        tau = 1e-5
        ahead = polar_barriers(spec, robot.step(state, u, tau), q + qdot * tau, robot.body_radius, margin)
        behind = polar_barriers(spec, robot.step(state, -u, tau), q - qdot * tau, robot.body_radius, margin)
        hdot = (ahead - behind) / (2 * tau)
        d = math.hypot(*(q - state[:2]))
        scale = np.array([1.0, 1.0, 2 * d, 2 * d, 2 * d])  # band rows are divided by 2 d (m/s)
        # row: A u >= lower  <=>  hdot >= -k h (+ the far row's discrete-time margin, in m/s),
        # with A u - lower = (hdot + k h) / scale - margin
        step_margin = np.array([0.0, 0.0, (v_max + math.hypot(*qdot)) ** 2 * dt / (2 * d), 0.0, 0.0])
        np.testing.assert_allclose(scale * (A[0] @ u - lower[0] + step_margin) - gains * h[0], hdot,
                                   rtol=1e-6, atol=1e-6)


def test_sector_test_at_plus_and_minus_alpha_by_hand():
    spec = UserSpec(fov_half_angle_deg=60.0)
    robot = OmniRobot()
    rows = UserRows(spec, robot.body_radius, 2.0, 0.05, robot.g(0.0), 1e30, 0.01)
    # the user 2 m away at bearing +60 deg: r = (1, sqrt 3); h1 = sin60 - cos60 sqrt3 = 0, h2 = sqrt 3
    for sign in (1.0, -1.0):
        q = np.array([[1.0, sign * math.sqrt(3.0)]])
        A, lower, h = np.zeros((1, 5, 3)), np.zeros((1, 5)), np.zeros((1, 5))
        user_rows(rows, np.zeros((1, 2)), np.zeros(1), q, np.zeros((1, 2)), np.zeros(1), A, lower, h)
        on_edge, inside = (0, 1) if sign > 0 else (1, 0)
        assert h[0, on_edge] == pytest.approx(0.0, abs=1e-12)
        assert h[0, inside] == pytest.approx(math.sqrt(3.0), abs=1e-12)
        for eps, seen in ((-1e-6, True), (1e-6, False)):  # just inside and just outside the sector
            b = sign * (ALPHA + eps)
            report = user_report(spec, np.zeros((1, 2)), np.zeros(1), 2.0 * np.array([[math.cos(b), math.sin(b)]]),
                                 np.zeros((1, 2)), robot.body_radius)
            assert bool(report["in_view"][0]) is seen
            assert report["bearing"][0] == pytest.approx(b, abs=1e-12)


def test_user_behind_the_robot_makes_it_turn_to_face_them():
    """Outside the sector the view rows ask ``dh/dt >= -k_fov h > 0``: the robot turns
    towards the user and ``h`` climbs back towards 0 (exponentially, as a CBF outside its
    safe set does). Right behind the robot both view rows cannot rise at once, so the
    first steps are on the emergency rung, which the filter reports."""
    env = ShieldWrapper(StationEnv(guided(0.02, start=[-1.5, 0.2])))
    _, info = env.reset(seed=0)
    bearing0 = abs(info["user"]["bearing"])
    assert bearing0 > 2.9 and not info["user"]["in_view"]
    worst = []
    for k in range(150):  # 3 s
        _, _, term, trunc, info = env.step(np.zeros(3))
        sf = info["safety_filter"]
        assert not info["collision"]
        if k >= 75:  # after 1.5 s the user rows are feasible again, and the view only improves
            assert sf["ladder"] < 3
        worst.append(min(sf["h_user"]["view_left"], sf["h_user"]["view_right"]))
    assert abs(info["user"]["bearing"]) < ALPHA + 0.2  # turned from ~172 deg to within ~12 deg of the edge
    assert np.all(np.diff(worst[75:]) > 0.0)  # the view barrier climbs back monotonically
    assert worst[-1] > -0.15


def test_a_user_who_stops_makes_the_robot_wait():
    # rate 10/s: the first stop starts within a fraction of a second and lasts 30 s
    env = ShieldWrapper(StationEnv(guided(0.05, hesitation={"rate": 10.0, "duration": [30.0, 30.001]})))
    env.reset(seed=0)
    start = env.unwrapped.world.user_state()[0].copy()
    for _ in range(300):  # 15 s
        _, _, term, trunc, info = env.step(np.zeros(3))
        assert info["user"]["distance"] <= 2.5 + 1e-6
        assert info["user"]["in_view"]
    user = env.unwrapped.world.user_state()[0]
    assert info["user"]["hesitating"]
    assert np.linalg.norm(user - start) < 0.5  # the user stood still
    assert np.linalg.norm(env.unwrapped.state[:2] - user) <= 2.5 + 1e-6  # and the robot waited by them
    assert info["safety_filter"]["ladder"] == 2  # the STL row gave way, the band did not


def test_the_user_walks_round_a_static_obstacle_never_through_it():
    spec = UserSpec(start=(0.0, 0.0), reaction_time=0.2)
    user = GuidedUser(spec, 2, 0.05, 60.0, (-10.0, 10.0, -10.0, 10.0))
    user.set_obstacles(np.zeros((2, 1, 2)), np.full((2, 1), 0.5))
    robots = np.array([[4.0, 0.0], [4.0, 0.3]])  # behind the obstacle: head-on, and off the axis
    user.reset(np.arange(2), np.array([[-3.0, 0.0, 0.0], [-3.0, 0.0, 0.0]]), [None, None])
    for _ in range(400):
        user.step(robots, np.zeros(2))
        assert np.all(np.hypot(*user.position.T) >= 0.5 + spec.body_radius)
        assert np.all(np.hypot(*user.velocity.T) <= spec.speed_max + 1e-12)
    np.testing.assert_allclose(np.hypot(*(user.position - robots).T), spec.comfort_distance, atol=0.05)


def test_single_and_vector_envs_agree_step_for_step_with_a_user():
    n, seed = 2, 11
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided_random.yaml").read_text())
    data["filter"]["solver"] = "exact"
    data["user"]["hesitation"] = {"rate": 0.2, "duration": [1.0, 3.0]}
    data["formula"], data["horizon"] = "F[0,6](dist(platform_1) <= 0.2)", 6.0  # short: episodes end, autoreset runs
    venv = StationVectorEnv(n, data, shield="adaptive")
    envs = [ShieldWrapper(StationEnv(data)) for _ in range(n)]
    obs_v, _ = venv.reset(seed=seed)
    obs_s = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        np.testing.assert_allclose(obs_v, np.array(obs_s), rtol=0, atol=1e-5)
        actions = rng.uniform(-0.5, 0.5, (n, 3))
        obs_v, _, term_v, trunc_v, info_v = venv.step(actions)
        for i, env in enumerate(envs):
            o, _, term, trunc, info = env.step(actions[i])
            assert (term_v[i], trunc_v[i]) == (term, trunc)
            assert info_v["safety_filter"]["ladder"][i] == info["safety_filter"]["ladder"]
            user_v = info_v["final_info"]["user"] if term or trunc else info_v["user"]
            for key in ("in_view", "in_band", "collision", "hesitating"):
                assert user_v[key][i] == info["user"][key], key
            np.testing.assert_allclose(user_v["position"][i], info["user"]["position"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(user_v["distance"][i], info["user"]["distance"], rtol=0, atol=1e-9)
            if term or trunc:
                ended += 1
                o, _ = env.reset()
            obs_s[i] = o
    assert ended >= n


def test_old_scenarios_keep_their_observation_and_info():
    env = StationEnv(CONFIG_DIR / "train_station.yaml")
    assert env.observation_space.shape == (11 + 6 * 3,)
    _, info = env.reset(seed=0)
    assert "user" not in info
    shielded = ShieldWrapper(StationEnv(CONFIG_DIR / "train_station.yaml"))
    shielded.reset(seed=0)
    _, _, _, _, info = shielded.step(np.zeros(3))
    assert "user" not in info and "h_user" not in info["safety_filter"]
    guided_env = StationEnv(guided())
    assert guided_env.observation_space.shape == (11 + 6 * 3 + 4,)


@pytest.mark.parametrize("field, value, words", [
    ("fov_half_angle_deg", 95.0, "user.fov_half_angle_deg"),
    ("d_min", 3.0, "d_max"),
    ("speed_max", -1.0, "user.speed_max"),
    ("start", [0.3, 0.0], "user.start"),
    ("hesitation", {"rate": -1.0}, "user.hesitation.rate"),
])
def test_bad_user_fields_are_named(field, value, words):
    with pytest.raises(ScenarioError, match=words.replace(".", r"\.")):
        StationEnv(guided(**{field: value}))


def test_registered_ids_load_the_guided_station():
    scenario = load_scenario(CONFIG_DIR / "train_station_guided_random.yaml")
    assert scenario.user is not None and scenario.user.d_min == 0.8 and scenario.user.d_max == 2.5
    assert ROWS == ("view_left", "view_right", "far", "near", "personal_space")


def test_the_monitor_reads_the_user_as_a_moving_place():
    times = np.array([0.0, 1.0, 2.0])
    robot = np.zeros((3, 2))
    user = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])  # walks away: 1, 2, 3 m
    # G[0,2](dist(user) <= 2.5): min over the samples of 2.5 - d = 2.5 - 3 = -0.5 (by hand)
    assert user_band_robustness(times, robot, user, "G[0,2](dist(user) <= 2.5)") == pytest.approx(-0.5)
    assert user_band_robustness(times, robot, user, "F[0,2](dist(user) <= 1.5)") == pytest.approx(0.5)


def test_without_view_and_band_rows_the_user_only_counts_as_an_obstacle():
    env = ShieldWrapper(StationEnv(guided(0.05, start=[-1.5, 0.2], view_and_band_rows=False)))
    env.reset(seed=0)
    for _ in range(40):  # 2 s
        _, _, _, _, info = env.step(np.zeros(3))
        assert info["safety_filter"]["ladder"] < 3  # no user row conflicts: nothing asks to turn
    assert not info["user"]["in_view"]  # the user stays behind: nothing made the robot turn
    cons = env.filter.cons
    assert np.all(cons.lower[cons.user][:4] <= -1e29) and np.all(cons.A[cons.user][:4] == 0.0)
    assert cons.lower[cons.user][4] > -1e29  # the personal-space row stays


def test_evaluation_reports_the_user_alike_from_single_and_vector_runs():
    from stlcbf_gym.evaluation import run_batched, run_episode, episode_metrics, summarize, zero_policy

    data = yaml.safe_load((CONFIG_DIR / "train_station_guided_random.yaml").read_text())
    data["filter"]["solver"] = "exact"
    data["formula"], data["horizon"] = "F[0,5](dist(platform_1) <= 0.2)", 5.0  # 100 steps; missed
    data["user"]["hesitation"] = {"rate": 1.0, "duration": [1.0, 2.0]}
    seeds = [100000, 100001]
    single = []
    for seed in seeds:
        env = ShieldWrapper(StationEnv(data))
        single.append(episode_metrics(run_episode(env, lambda obs: np.zeros(3), seed), env.unwrapped))
    venv = StationVectorEnv(2, data, shield="adaptive")
    batched = {seed: record for seed, record in run_batched(venv, zero_policy(2), seeds)}
    for metrics in single:
        env = StationEnv(data)
        env.reset(seed=metrics["seed"])
        other = episode_metrics(batched[metrics["seed"]], env)
        assert metrics["user"]["fov_fraction"] == other["user"]["fov_fraction"]
        assert metrics["user"]["distance"] == pytest.approx(other["user"]["distance"], abs=1e-9)
        assert metrics["failure_reason"] == other["failure_reason"]
        assert not metrics["satisfied"] and metrics["user"]["hesitated_s"] > 0.0
        assert metrics["failure_reason"].startswith("missed phi_1 while waiting")
        d = metrics["user"]["distance"]
        assert 0.0 <= d["min"] <= d["mean"] <= d["max"] <= 2.5 + 1e-9
    summary = summarize(single, "guided", "nominal", "adaptive", np.array([np.nan]))
    assert summary["user"]["episodes_with_hesitation"] == 2 and summary["user"]["user_collisions"] == 0


def test_a_user_start_on_an_obstacle_or_a_comfort_point_inside_the_keep_out_is_named():
    data = guided()
    data["obstacles"]["static"][0] = {"center": [2.5, 10.6], "radius": 0.5}  # 0.6 m from the user's start (2.5, 10)
    with pytest.raises(ScenarioError, match=r"user\.start.*obstacles\.static\[0\]"):
        StationEnv(data)
    with pytest.raises(ScenarioError, match=r"user\.comfort_distance.*0\.65"):
        StationEnv(guided(comfort_distance=0.6, d_min=0.5))


def test_the_user_comfort_term_by_hand_and_alike_in_both_paths():
    from stlcbf_gym.reward import user_discomfort
    from stlcbf_gym.rl import RewardSpec, RLRewardWrapper

    spec = UserSpec()  # alpha 60 deg, comfort 1.5 m, band 0.8-2.5 m
    # 45 deg: 45/60 - 1/2 = 0.25; 2 m: |2 - 1.5| / 1.7; in the middle of the view at the comfort distance: 0
    np.testing.assert_allclose(user_discomfort(spec, np.array([2.0, 1.5]), np.radians([45.0, 10.0])),
                               [0.25 + 0.5 / 1.7, 0.0], atol=1e-12)
    data = guided(0.05)
    n, steps = 2, 30
    venv = StationVectorEnv(n, data, shield="adaptive", reward=RewardSpec(user=2.0))
    envs = [RLRewardWrapper(ShieldWrapper(StationEnv(data)), RewardSpec(user=2.0)) for _ in range(n)]
    venv.reset(seed=3)
    for i, env in enumerate(envs):
        env.reset(seed=3 + i)
    actions = np.random.default_rng(1).uniform(-0.3, 0.3, (steps, n, 3))
    for k in range(steps):
        _, reward_v, _, _, info_v = venv.step(actions[k])
        for i, env in enumerate(envs):
            _, reward, _, _, info = env.step(actions[k, i])
            expected = -2.0 * 0.05 * user_discomfort(spec, info["user"]["distance"], info["user"]["bearing"])
            assert info["reward_terms"]["user"] == pytest.approx(expected, abs=1e-12)
            assert info_v["reward_terms"]["user"][i] == pytest.approx(expected, abs=1e-9)
            assert reward_v[i] == pytest.approx(reward, abs=1e-9)
