"""Random missions of F, G and U tasks, written in random orders: every report (the env's
``info["tasks"]``, the evaluation's metrics, summary.json, Table I) holds each task once,
under its own name, window and formula, in written order, with the fields of its kind
and the values that the definition gives on the logged trajectory; the env's verdict,
the evaluation's and the definition's robustness > 0 agree; reordering the formula
changes the names only."""
import json
import math

import gymnasium as gym
import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stlcbf_gym import StationEnv
from stlcbf_gym.core.observation import GOAL_OFFSET
from stlcbf_gym.evaluation import episode_metrics, format_table_one, run_episode, summarize
from task_reports_reference import assert_rows_match, expected, text

DT, HORIZON = 0.05, 16.0
PLACE_NAMES = ("P0", "P1", "P2", "P3")


class LastInfo(gym.Wrapper):
    """Keeps the info of the last step."""

    def step(self, action):
        out = self.env.step(action)
        self.info = out[4]
        return out


def scenario(places, tasks):
    return {"name": "reports", "dt": DT, "horizon": HORIZON, "map": {"x": [0.0, 8.0], "y": [0.0, 8.0]},
            "robot": {"start_place": "start"}, "places": places, "formula": text(tasks),
            "zones": {"default_limit": 1.5}}


def goal_seeker(speed, seed):
    """Drives at ``speed`` m/s toward the observation's current goal, with a little noise."""
    rng = np.random.default_rng(seed)

    def policy(obs):
        goal = np.asarray(obs[GOAL_OFFSET], dtype=float)
        dist = float(np.hypot(*goal))
        v = goal / dist * min(speed, dist / DT) if dist > 1e-9 else np.zeros(2)
        v = v + rng.normal(scale=0.1, size=2)
        return np.array([v[0] / 3.0, v[1] / 3.0, 0.0], dtype=np.float32)

    return policy


coord = st.floats(1.0, 7.0, allow_nan=False).map(lambda x: round(x, 2))
reach = st.tuples(st.sampled_from(PLACE_NAMES + ("start",)), st.just("<="), st.floats(0.2, 2.0).map(lambda c: round(c, 2)),
                  st.just(False))
avoid = st.tuples(st.sampled_from(("corner",) * 5 + PLACE_NAMES + ("start",)), st.sampled_from([">=", "<="]),
                  st.floats(0.1, 1.0).map(lambda c: round(c, 2)), st.booleans()).map(
    lambda lit: lit if lit[1] == ">=" else (lit[0], "<=", lit[2], True))
goal_psi = st.lists(reach, min_size=1, max_size=2) | st.tuples(reach, avoid).map(list)
side_psi = st.lists(avoid, min_size=0, max_size=2)
window = st.tuples(st.floats(0.0, 8.0), st.floats(0.0, 8.0)).map(lambda w: (round(w[0], 2), round(w[0] + w[1], 2)))


@st.composite
def task(draw):
    kind = draw(st.sampled_from("FGU"))
    a, b = draw(window)
    if kind == "F":
        return {"kind": "F", "a": a, "b": b, "psi": draw(goal_psi)}
    if kind == "G":
        return {"kind": "G", "a": a, "b": b, "psi": draw(side_psi | goal_psi)}
    return {"kind": "U", "a": a, "b": b, "left": draw(side_psi), "right": draw(goal_psi)}


@st.composite
def missions(draw):
    tasks = draw(st.lists(task(), min_size=1, max_size=4))
    deadlines = [t["b"] for t in tasks if t["kind"] != "G"]
    assume(len(set(deadlines)) == len(deadlines))  # then the activation order does not depend on the written one
    order = draw(st.permutations(range(len(tasks))))
    places = {name: [draw(coord), draw(coord)] for name in PLACE_NAMES + ("start",)}
    places["corner"] = [0.3, 0.3]  # mostly out of the way: what G and U left sides avoid
    return places, tasks, list(order), draw(st.floats(0.3, 1.4)), draw(st.integers(0, 2**16))


def run(places, tasks, speed, seed):
    env = LastInfo(StationEnv(scenario(places, tasks)))
    record = run_episode(env, goal_seeker(speed, seed), seed=seed)
    return env, record


def check(places, tasks, speed, seed):
    env, record = run(places, tasks, speed, seed)
    base = env.unwrapped
    p = record.states[:, :2]
    ref = expected(tasks, record.times, p, {k: np.asarray(v, dtype=float) for k, v in places.items()})
    want_satisfied = ref["robustness"] > 0.0
    # the env
    info = env.info
    assert_rows_match(info["tasks"], ref["rows"])
    assert info["mission_satisfied"] == want_satisfied
    assert info["robustness"] == ref["robustness"] or abs(info["robustness"] - ref["robustness"]) <= 1e-12
    # the evaluation, summary.json
    metrics = episode_metrics(record, base)
    assert_rows_match(metrics["tasks"], ref["rows"])
    assert metrics["satisfied"] == want_satisfied
    if ref["total_time"] is None:
        assert metrics["total_time"] is None
    else:
        assert math.isclose(metrics["total_time"], ref["total_time"], abs_tol=1e-9)
    summary = json.loads(json.dumps(summarize([metrics], "reports", "goal_seeker", None, np.array([]))))
    assert summary["per_episode"][0]["tasks"] == json.loads(json.dumps(metrics["tasks"]))
    assert summary["satisfaction_rate"] == float(want_satisfied)
    # Table I: a column per task, in written order, with its satisfaction time and the total
    lines = format_table_one(metrics, HORIZON).splitlines()
    assert lines[0].split() == list(ref["rows"]) + ["total"]
    met = [r.get("right_met_at" if r["kind"] == "U" else "satisfied_at") for r in ref["rows"].values()]
    satisfied_line = next(line for line in lines if line.startswith("satisfied at"))
    assert satisfied_line.split()[3:] == ["-" if t is None else f"{t:.2f}" for t in met]
    duration_line = next(line for line in lines if line.startswith("actual path duration"))
    assert duration_line.split()[-1] == ("-" if ref["total_time"] is None else f"{ref['total_time']:.2f}")
    return record, metrics


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions())
def test_reports_of_shuffled_random_missions_follow_the_definition(mission):
    places, tasks, order, speed, seed = mission
    record, metrics = check(places, tasks, speed, seed)
    shuffled = [tasks[k] for k in order]
    record2, metrics2 = check(places, shuffled, speed, seed)
    # with distinct deadlines the written order changes nothing but the names
    assert np.array_equal(record.states, record2.states)
    by_formula = {row["formula"]: {k: v for k, v in row.items() if k != "name"} for row in metrics["tasks"]}
    assert [{k: v for k, v in row.items() if k != "name"} for row in metrics2["tasks"]] == \
        [by_formula[row["formula"]] for row in metrics2["tasks"]]
