"""One definition of satisfaction, robustness > 0: the env's ``mission_satisfied``, the
monitor and the summary agree, also where a ``U``'s left side has robustness exactly 0."""
import gymnasium as gym
import numpy as np
import yaml

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.evaluation import episode_metrics, run_episode, summarize
from stlcbf_gym.mission import Mission
from stlcbf_gym.stl import monitor, parse

STATION = yaml.safe_load((CONFIG_DIR / "train_station.yaml").read_text())


class LastInfo(gym.Wrapper):
    def step(self, action):
        out = self.env.step(action)
        self.info = out[4]
        return out


def test_left_side_at_zero_robustness_is_not_satisfied_anywhere():
    # the robot starts on charge_pose, so dist(charge_pose) >= 0 has robustness 0 at t = 0:
    # the U's robustness is at most 0 whatever follows
    formula = "(dist(charge_pose) >= 0) U[0,10] (dist(home_pose) <= 0.2)"
    env = LastInfo(ShieldWrapper(StationEnv({**STATION, "formula": formula}), mode="adaptive"))
    record = run_episode(env, lambda obs: np.zeros(3, dtype=np.float32), seed=0)
    places = env.unwrapped.places
    rho = monitor.robustness(parse(formula), record.times, record.states[:, :2], places)
    assert rho <= 0.0
    assert env.info["mission_satisfied"] is False
    assert env.info["robustness"] == rho
    metrics = episode_metrics(record, env.unwrapped)
    assert metrics["satisfied"] is False
    assert summarize([metrics], "station", "nominal", "adaptive", record.filter_time)["satisfaction_rate"] == 0.0
    for row in (env.info["tasks"][0], metrics["tasks"][0]):
        assert row["kind"] == "U" and row["left_held"] is False and row["duration"] is None
        assert row["satisfied"] is False


def test_until_left_side_is_checked_at_the_sample_where_the_right_side_is_met():
    # A lies 0.3 m from D: on reaching A the left side dist(D) >= 0.5 is violated
    places = {"S": np.array([0.0, 3.0]), "A": np.array([0.0, 0.0]), "D": np.array([0.3, 0.0])}
    phi = parse("(dist(D) >= 0.5) U[0,10] (dist(A) <= 0.2)")
    mission = Mission(phi, places, 20.0)
    times = np.array([0.0, 1.0, 2.0])
    path = np.array([places["S"], [0.0, 1.5], places["A"]])
    for t, p in zip(times, path):
        mission.update(t, p)
    # by the definition: max over t1 of min(right(t1), min of left on [0, t1]) = min(0.2, -0.2)
    assert monitor.robustness(phi, times, path, places) == -0.2
    assert mission.failed
    assert mission.robustness == -0.2 and not mission.satisfied
    row = mission.table()[0]
    assert row["right_met_at"] == 2.0 and row["left_held"] is False and row["duration"] is None
