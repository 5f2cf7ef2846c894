"""The CBF local-minimum stall: its detection (``info["stalled"]``) and the tangential escape.

The README's standalone example puts one obstacle (centre (5, 5) m, radius 0.3 m) on the
straight line from the start (1, 5) to the goal (8, 5): the nominal controller stops
where the obstacle's keep-out disc begins, x = 5 - (0.3 + 0.2 + 0.05) = 4.45 m, and the
task fails. The timer is checked against the definition applied to the recorded speeds
and slacks; the single and vector paths are compared step by step on a pair of touching
obstacles, a trap for either solver.
"""
import numpy as np
import pytest
import yaml

from stlcbf_gym import OmniRobot, SafetyFilter, ShieldWrapper, StationEnv, World
from stlcbf_gym.core.stall import StallMonitor
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.evaluation import episode_metrics, run_batched, run_episode, summarize, zero_policy
from stlcbf_gym.scenario import FilterSpec, ObstaclesSpec, ScenarioError, ZonesSpec, load_scenario

DT = 0.01  # s, the README's step
KEEP_OUT = 0.3 + 0.2 + 0.05  # m: obstacle radius + body radius + the default margin


def readme_filter(**params) -> SafetyFilter:
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec(static=[{"center": (5, 5), "radius": 0.3}]))
    return SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world,
                        map_bounds=(0, 10, 0, 10), dt=DT, params=FilterSpec(**params))


def run_nominal(shield: SafetyFilter, until: float) -> tuple[list[dict], np.ndarray]:
    """The nominal controller from (1, 5) until ``until`` s or the task is decided."""
    state, infos, states = np.array([1.0, 5.0, 0.0]), [], []
    for k in range(int(round(until / DT))):
        u, info = shield(state, k * DT, np.zeros(3))
        infos.append(info)
        state = shield.robot.step(state, u, DT)
        states.append(state)
        if shield.mission.decided:
            break
    return infos, np.array(states)


def test_monitor_counts_the_stop_time_by_the_definition():
    """Four robots, dt = 0.1 s, stall_time 0.3 s: only a stop with an active goal and a
    slack that does not fall counts, and it is flagged from 0.3 s after it began."""
    monitor = StallMonitor(4, np.array([[3.0, 0.0]]), stall_time=0.3, stall_speed=0.05, escape=False,
                           escape_speed=0.5, keep_out=0.25)
    active = np.array([[True], [True], [True], [False]])
    no_obstacles, no_radii = np.zeros((4, 0, 2)), np.zeros((4, 0))
    flags = []
    for k in range(10):
        moving = k == 5  # robot 0 moves once: its stop begins again at k = 6
        speed = np.array([0.5 if moving else 0.01, 0.5, 0.01, 0.01])
        slack = np.array([0.1 * (k + 1), 0.1 * (k + 1), 1.0 - 0.1 * k, 0.1 * (k + 1)])
        flags.append(monitor.update(np.full(4, 0.1 * k), speed, slack, active, np.zeros((4, 2)), no_obstacles,
                                    no_radii))
    flags = np.array(flags)
    assert flags[:, 0].tolist() == [False, False, False, True, True, False, False, False, False, True]
    assert not flags[:, 1:].any()  # moving; slack falling; no active goal
    monitor.reset(np.array([0]))
    assert not monitor.stalled[0] and not monitor.escaping[0]


def test_the_goal_straight_behind_the_obstacle_escapes_counter_clockwise_whatever_the_rounding():
    """Robots stopped in front of an obstacle at (5, 5), the goal at (8, 5): on the axis
    and 1e-13 m either side of it (rounding's size) the tie goes counter-clockwise about
    the obstacle, which at its -x side is the direction (0, -1); 1 mm off the axis the
    robot goes round on its own side (the shorter way: +y above the axis, -y below)."""
    offsets = np.array([0.0, 1e-13, -1e-13, 1e-3, -1e-3])
    n = len(offsets)
    monitor = StallMonitor(n, np.array([[8.0, 5.0]]), stall_time=0.1, stall_speed=0.05, escape=True,
                           escape_speed=0.5, keep_out=0.25)
    p = np.column_stack([np.full(n, 4.45), 5.0 + offsets])
    active, obstacles, radii = np.ones((n, 1), dtype=bool), np.tile([[[5.0, 5.0]]], (n, 1, 1)), np.full((n, 1), 0.3)
    for k in range(3):  # stopped, the slack not falling: stalled from 0.1 s
        monitor.update(np.full(n, 0.1 * k), np.zeros(n), np.ones(n), active, p, obstacles, radii)
    assert monitor.escaping.all()
    bias = monitor.bias(p, active, obstacles, radii)
    np.testing.assert_allclose(bias[:3], [[0.0, -0.5]] * 3, atol=1e-9)  # the tie: counter-clockwise
    assert bias[3, 1] > 0.45 and bias[4, 1] < -0.45


def test_readme_deadlock_is_flagged_after_the_stall_time_and_not_before():
    shield = readme_filter()
    assert shield.params.stall_time == 1.0 and shield.params.stall_speed == 0.05  # the documented defaults
    infos, states = run_nominal(shield, until=7.0)
    np.testing.assert_allclose(states[-1, :2], [5.0 - KEEP_OUT, 5.0], atol=2e-3)
    times = np.arange(len(infos)) * DT
    speed = np.array([i["speed"] for i in infos])
    slack = np.array([i["stl_slack"] for i in infos])
    rising = np.concatenate([[False], slack[1:] >= slack[:-1] - 1e-9]) & (slack > 0)
    stopped = (speed < 0.05) & rising
    assert stopped[-1] and not stopped[0]
    start = times[np.flatnonzero(~stopped)[-1] + 1]  # the stop that lasts to the end began here
    stalled = np.array([i["stalled"] for i in infos])
    first = times[np.argmax(stalled)]
    assert first == pytest.approx(start + 1.0, abs=DT / 2)
    assert not stalled[times < start + 1.0 - DT / 2].any() and stalled[times >= first].all()
    assert not any(i["escaping"] for i in infos)  # the escape is off by default
    assert infos[-1]["ladder"] == 2 and not shield.mission.satisfied


def test_escape_takes_the_readme_robot_around_the_obstacle_to_the_goal():
    shield = readme_filter(stall_escape=True)
    infos, states = run_nominal(shield, until=10.5)
    assert shield.mission.satisfied and shield.mission.tasks[0].satisfied_at <= 10.0
    stalled = np.array([i["stalled"] for i in infos])
    escaping = np.array([i["escaping"] for i in infos])
    onset = np.argmax(stalled)
    assert stalled.sum() == 1 and escaping[onset + 1] and not escaping[: onset + 1].any()
    assert np.min(np.linalg.norm(states[:, :2] - [5.0, 5.0], axis=1)) >= 0.3 + 0.2  # never touched it
    assert max(i["speed"] for i in infos) <= 1.5 + 1e-6


TRAP = {"name": "trap", "dt": 0.05, "horizon": 10.0, "map": {"x": [0.0, 10.0], "y": [0.0, 10.0]},
        "robot": {"start_place": "start"}, "places": {"start": [3.0, 5.0], "goal": [8.0, 5.0]},
        "formula": "F[0,10](dist(goal) <= 0.2)", "zones": {"default_limit": 1.5},
        "obstacles": {"static": [{"center": [5.0, 4.75], "radius": 0.3}, {"center": [5.0, 5.25], "radius": 0.3}]},
        "filter": {"solver": "exact", "stall_escape": True}}


def test_single_and_vector_paths_agree_on_the_stall_and_the_escape():
    """Two touching obstacles across the line: the robot stops in their notch (with either
    solver), stalls, and escapes along the pair; both paths step for step alike."""
    env = ShieldWrapper(StationEnv(TRAP))
    venv = StationVectorEnv(1, TRAP, shield="adaptive")
    env.reset(seed=0)
    venv.reset(seed=0)
    seen = []
    for _ in range(115):  # stalls at 3.65 s, escapes until 5.6 s
        _, _, term, trunc, info = env.step(np.zeros(3))
        _, _, term_v, trunc_v, info_v = venv.step(np.zeros((1, 3)))
        single, batch = info["safety_filter"], info_v["safety_filter"]
        assert (single["stalled"], single["escaping"]) == (bool(batch["stalled"][0]), bool(batch["escaping"][0]))
        np.testing.assert_allclose(info_v["state"][0], env.unwrapped.state, rtol=0, atol=1e-9)
        seen.append((single["stalled"], single["escaping"]))
        if term or trunc:
            break
    assert (True, False) in seen and (False, True) in seen  # it stalled, then escaped
    assert env.unwrapped.state[0] > 5.0  # past the pair


@pytest.mark.parametrize("key, value", [("stall_time", 0.0), ("stall_time", 61.0), ("stall_speed", -0.1),
                                        ("stall_speed", 2.0), ("escape_speed", 0.0), ("escape_speed", 5.0),
                                        ("stall_escape", "sometimes")])
def test_stall_parameters_are_validated_by_name(key, value, tmp_path):
    path = tmp_path / "trap.yaml"
    path.write_text(yaml.safe_dump({**TRAP, "filter": {key: value}}))
    with pytest.raises(ScenarioError, match=key):
        load_scenario(path)


def test_summary_counts_the_stalled_episode_on_the_single_and_the_batched_runner():
    """The trap without the escape, its task due at 5 s: one stalled episode, flagged at
    the same step by both runners, counted once by the summary."""
    trap = {**TRAP, "formula": "F[0,5](dist(goal) <= 0.2)", "horizon": 5.0, "filter": {"solver": "exact"}}
    env = ShieldWrapper(StationEnv(trap))
    single = episode_metrics(run_episode(env, lambda obs: np.zeros(3), seed=0), env.unwrapped)
    venv = StationVectorEnv(1, trap, shield="adaptive")
    [(seed, record)] = list(run_batched(venv, zero_policy(1), [0]))
    batched = episode_metrics(record, env.unwrapped)
    assert single["stalled"] and batched["stalled"] and not single["satisfied"]
    assert single["stalled_at"] == batched["stalled_at"] > 1.0  # s: a stop of 1 s after the approach
    summary = summarize([single, {**batched, "seed": 1}], "trap", "nominal", "adaptive", np.zeros(0))
    assert summary["stalled_episodes"] == 2
    assert summarize([{**single, "stalled": False}], "trap", "nominal", "adaptive", np.zeros(0))["stalled_episodes"] == 0
