"""BatchBarrier: b, its gradients, the losses and every build (t_k, t*, gamma, P_c, at risk)
of N robots equal STLBarrier's, robot for robot, along shielded episodes of the station
scenarios and along wandering robots with G, U and conjunctions; values by hand."""
import numpy as np
import pytest
from core_replay import Trajectory, replay, scenario_parts, shielded_episode, wandering
from helpers import MISSION_FORMULAS as FORMULAS, MISSION_PLACES as PLACES

from stlcbf_gym.core.barrier import BatchBarrier
from stlcbf_gym.core.mission import BatchMission
from stlcbf_gym.stl import parse

ETA, B0 = 20.0, 0.5


def barrier_args(params):
    return params.b0, params.P_i, params.P_r, params.P_c_floor


def test_fixed_station_episode_agrees():
    """The paper's station, the nominal controller's first 30 s: robot 0 from t = 0, robot 1
    its first 15 s from 12 s later (in another phase at every step)."""
    config = "configs/train_station.yaml"
    formula, places, params = scenario_parts(config)
    episode = shielded_episode(config, "adaptive", "zero", 0, 3000)
    queues = [[episode], [Trajectory(episode.times[:1500], episode.p[:1500], episode.v_max[:1500],
                                     episode.p_c_rung[:1500])]]
    seen = replay(formula, places, params.eta, queues, [0, 1200], "adaptive", barrier_args(params))
    assert seen["satisfied"] >= 2 and seen["rungs"] > 0  # F[0,10] home met by both, within its window


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_random_station_episodes_agree(mode):
    """Random layouts and policies; robot 0 runs two episodes back to back (a reset of
    that robot alone while the other goes on)."""
    config = "configs/train_station_random.yaml"
    formula, places, params = scenario_parts(config)
    queues = [[shielded_episode(config, "adaptive", "random", 3, 300), shielded_episode(config, "adaptive", "zero", 4)],
              [shielded_episode(config, "adaptive", "ram", 5)]]
    seen = replay(formula, places, params.eta, queues, [0, 33], mode, barrier_args(params), extra_rungs=0.01)
    assert seen["resets"] == 3 and seen["satisfied"] > 0
    if mode == "adaptive":
        assert seen["rungs"] > 0


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_example1_episodes_agree(mode):
    config = "configs/example1.yaml"
    formula, places, params = scenario_parts(config)
    queues = [[shielded_episode(config, "adaptive", "zero", 0)], [shielded_episode(config, "fixed", "random", 1)]]
    seen = replay(formula, places, params.eta, queues, [0, 250], mode, barrier_args(params), extra_rungs=0.02)
    assert seen["satisfied"] > 0
    if mode == "adaptive":
        assert seen["rungs"] > 0 and seen["at_risk"] > 0


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
@pytest.mark.parametrize("text", FORMULAS[:3])
def test_wandering_robots_with_g_u_and_conjunctions_agree(text, mode):
    rng = np.random.default_rng(len(text) + len(mode))
    queues = [[wandering(PLACES, rng, 500, 0.05)], [wandering(PLACES, rng, 500, 0.05)],
              [wandering(PLACES, rng, 250, 0.05), wandering(PLACES, rng, 250, 0.05)]]
    seen = replay(parse(text), PLACES, ETA, queues, [0, 5, 120], mode, extra_rungs=0.05, seed=len(text))
    assert seen["several_active"] > 0 and seen["activations"] > 0
    if mode == "adaptive":
        assert seen["rungs"] > 0


def make(text, n, mode="adaptive"):
    mission = BatchMission(parse(text), PLACES, ETA, n)
    return mission, BatchBarrier(mission, mode, ETA, B0, 0.9, 0.025, 0.5)


def test_values_by_hand():
    mission, bar = make("F[0,40](dist(A) <= 0.2) & G[3,50](dist(D) >= 0.5)", 2)
    p = np.array([[5.0, 7.0], [2.0, 8.0]])  # 5 m from A; 5 m from A and 7 m from D
    t = np.array([2.5, 0.0])
    v = np.array([1.5, 1.0])
    bar.build(mission.update(t, p), t, p, v)
    # F: t* = t_k + 5 / (0.9 v_max); G: t* = max(a, t_k) = 3
    np.testing.assert_allclose(bar.t_star, [[2.5 + 5.0 / 1.35, 3.0], [5.0 / 0.9, 3.0]], rtol=1e-15)
    np.testing.assert_allclose(bar.gamma_0[:, 0], 0.2 - 5.0 - B0)
    np.testing.assert_allclose(bar.gamma_inf, [[0.1, 0.1], [0.1, 0.1]])  # 0.5 h_opt; 0.2 b0 for dist >=
    b, db_dp, db_dt, b_tasks = bar.evaluate(t, p)
    # F: b_l = b0 right after a build; G: gamma_0 clamped to gamma_inf (h - b0 > gamma_inf), so b_l = h - 0.1
    b_G = np.array([np.sqrt(17.0), 7.0]) - 0.5 - 0.1
    np.testing.assert_allclose(b_tasks, np.column_stack([[B0, B0], b_G]), atol=1e-12)
    np.testing.assert_allclose(b, -np.log(np.exp(-ETA * B0) + np.exp(-ETA * b_G)) / ETA, atol=1e-12)
    np.testing.assert_allclose(db_dt, [-(0.1 + 5.3) / (5.0 / 1.35), -(0.1 + 5.3) / (5.0 / 0.9)], rtol=1e-6)
    # robot 0 at t = 2.5 + 1 (before both t*): F's gamma has moved by slope * 1 s
    t2 = t + 1.0
    slope = (0.1 - (0.2 - 5.0 - B0)) / (5.0 / 1.35)
    b, _, db_dt, b_tasks = bar.evaluate(t2, p, robots=np.array([True, False]))
    assert b_tasks.shape == (1, 2) and b_tasks[0, 0] == pytest.approx(B0 - slope, abs=1e-12)
    # P_c rung on robot 1 only: its F task gets P_c = 1, a later deadline; robot 0 untouched
    before = bar.t_star.copy()
    bar.increment_counter(np.array([False, True]))
    bar.rebuild_adaptive(np.array([False, True]), t2, p, v)
    np.testing.assert_array_equal(bar.P_c, [[0, 0], [1, 0]])
    assert bar.t_star[1, 0] == pytest.approx(1.0 + 5.0 / (0.875 * 1.0), rel=1e-15)
    np.testing.assert_array_equal(bar.t_star[0], before[0])
    assert bar.t_star[1, 1] == before[1, 1]  # G tasks are never rebuilt
    for _ in range(40):
        bar.increment_counter(np.array([True, True]))
    np.testing.assert_array_equal(bar.P_c[:, 0], [16, 16])  # 0.9 - 0.025 P_c >= 0.5


def test_no_active_task_and_the_cap_at_b():
    mission, bar = make("F[0,10](dist(A) <= 0.2)", 2)
    p = np.array([[19.0, 3.0], [2.0, 3.0]])  # 17 m away (needs 1.7 m/s > 0.9 * 1.5); at A
    t = np.zeros(2)
    bar.build(mission.update(t, p), t, p, np.full(2, 1.5))
    assert bar.t_star[0, 0] == 10.0 and bar.at_risk[0, 0]
    b, db_dp, db_dt, b_tasks = bar.evaluate(t, p)
    assert b[1] == np.inf and db_dt[1] == 0.0 and b_tasks[1, 0] == np.inf  # met at t = 0: no active task
    np.testing.assert_array_equal(db_dp[1], [0.0, 0.0])
    assert bar.linearisation_loss(t, p, np.full(2, 0.1))[1] == 0.0
    bar.reset(np.array([0]))
    assert not bar.at_risk.any() and bar.t_star[0, 0] == 0.0


def test_fixed_mode_has_no_rebuilds_and_mode_is_checked():
    mission, bar = make("F[5,17](dist(A) <= 0.2)", 1, mode="fixed")
    p = np.array([[8.0, 8.0]])
    bar.build(mission.update(np.zeros(1), p), np.zeros(1), p, np.ones(1))
    bar.rebuild_adaptive(np.array([True]), np.array([4.0]), np.array([[1.0, 1.0]]), np.array([1.05]))
    assert bar.t_star[0, 0] == 17.0 and bar.t_k[0, 0] == 0.0
    with pytest.raises(ValueError, match="mode must be 'adaptive' or 'fixed'"):
        BatchBarrier(mission, "smooth", ETA, B0, 0.9, 0.025, 0.5)


def test_shapes_are_checked_by_name():
    mission, bar = make("F[0,10](dist(A) <= 0.2)", 3)
    t, p, v = np.zeros(3), np.zeros((3, 2)), np.ones(3)
    with pytest.raises(ValueError, match=r"p must have shape \(3, 2\) \(one per robot, m\), got \(2, 3\)"):
        mission.update(t, np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"t must have shape \(3,\)"):
        bar.evaluate(np.zeros(2), p)
    with pytest.raises(ValueError, match=r"robots must be a bool mask of shape \(3,\)"):
        bar.increment_counter(np.array([0, 2]))
    with pytest.raises(ValueError, match=r"tasks must be a bool mask of shape \(N, T\) = \(3, 1\)"):
        bar.build(np.ones((3, 2), dtype=bool), t, p, v)
    with pytest.raises(ValueError, match=r"step must have shape \(3,\)"):
        bar.linearisation_loss(t, p, 0.1)
