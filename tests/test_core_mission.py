"""BatchMission (and so Mission, its N = 1 view): the literals and the event logic of N
robots equal the per-robot references (tests/reference_mission.py, tests/reference_barrier.py), robot for robot;
hand-derived events for chains of activations, failures and the left side of an until."""
import math

import numpy as np
import pytest
from core_replay import replay, wandering
from helpers import MISSION_FORMULAS, MISSION_PLACES
import reference_barrier as reference
from reference_mission import ReferenceMission

from stlcbf_gym.core.mission import BatchMission
from stlcbf_gym.stl import parse

PLACES, FORMULAS = MISSION_PLACES, MISSION_FORMULAS
ETA = 20.0


def test_literal_values_equal_literals_of_every_task():
    rng = np.random.default_rng(3)
    for text in FORMULAS:
        mission = ReferenceMission(parse(text), PLACES, ETA)
        batch = BatchMission(parse(text), PLACES, ETA, 64)
        p = rng.uniform(0.0, 10.0, (64, 2))
        p[:4] = [PLACES["A"], PLACES["D"], PLACES["C"], PLACES["B"] + 1e-13]  # at goals' centres
        step = rng.uniform(0.0, 0.2, 64)
        h, grad = batch.literal_values(p)
        remaining = batch.remaining_distance(p)
        loss = batch.linearisation_loss(p, step)
        for i in range(64):
            for task in mission.tasks:
                want_h, want_grad = reference.value_and_grad(task.literals, p[i])
                assert h[i, task.index] == want_h or abs(h[i, task.index] - want_h) <= 1e-12
                np.testing.assert_allclose(grad[i, task.index], want_grad, rtol=0, atol=1e-12)
                want_remaining = reference.remaining_distance(task.literals, p[i])
                assert remaining[i, task.index] == pytest.approx(want_remaining, rel=0, abs=1e-12)
                assert loss[i, task.index] == pytest.approx(reference.linearisation_loss(task.literals, p[i], step[i]),
                                                            rel=0, abs=1e-12)
            np.testing.assert_array_equal(batch.inner_robustness(p)[i], mission.inner_robustness(p[i]))


def test_conjunction_by_hand():
    batch = BatchMission(parse("F[0,10](dist(A) <= 1 & dist(B) >= 2)"), PLACES, ETA, 1)
    p = np.array([[2.0, 3.5]])  # 0.5 m from A, |p - B| = sqrt(36 + 6.25) = 6.5
    h, grad = batch.literal_values(p)
    lits = np.array([0.5, 4.5])  # 1 - 0.5, 6.5 - 2
    w = np.exp(-ETA * (lits - 0.5))
    assert h[0, 0] == pytest.approx(0.5 - math.log(w.sum()) / ETA, abs=1e-15)
    g = (w[0] * np.array([0.0, -1.0]) + w[1] * np.array([-6.0, 2.5]) / 6.5) / w.sum()
    np.testing.assert_allclose(grad[0, 0], g, atol=1e-15)
    assert batch.inner_robustness(p)[0, 0] == 0.5
    assert batch.remaining_distance(p)[0, 0] == 0.5  # the reach goal's centre; the avoid literal holds


def test_loss_of_a_conjunction_on_its_ridge_by_hand():
    """Midway between A and B both reach literals are equal and their gradients opposite:
    the smooth minimum's gradient is 0, so its own bend eta |D|^2 / 2 adds in full."""
    batch = BatchMission(parse("F[0,10](dist(A) <= 1 & dist(B) <= 1)"), PLACES, ETA, 1)
    mid = (PLACES["A"] + PLACES["B"]) / 2.0
    d = float(np.hypot(*(PLACES["B"] - PLACES["A"]))) / 2.0
    step = 0.05
    h, grad = batch.literal_values(mid[None])
    assert h[0, 0] == pytest.approx(1.0 - d - math.log(2.0) / ETA, abs=1e-12)
    np.testing.assert_allclose(grad[0, 0], [0.0, 0.0], atol=1e-12)
    want = step * step / (2.0 * (d - step)) + ETA * step * step / 2.0
    assert batch.linearisation_loss(mid[None], np.array([step]))[0, 0] == pytest.approx(want, abs=1e-12)


def test_tasks_met_at_their_activation_are_chained_in_one_call():
    text = "F[0,5](dist(A) <= 0.5) & F[0,8](dist(A) <= 0.3) & F[2,9](dist(B) <= 0.2) & G[0,9](dist(D) >= 1)"
    batch = BatchMission(parse(text), PLACES, ETA, 2)
    at_a, far = PLACES["A"], np.array([5.0, 5.0])
    activated = batch.update(np.zeros(2), np.array([at_a, far]))
    # robot 0 at A: both A tasks activated and met at t = 0; B waits for a = 2; G from t = 0
    np.testing.assert_array_equal(activated, [[True, True, False, True], [True, False, False, True]])
    np.testing.assert_array_equal(batch.satisfied_at[0], [0.0, 0.0, np.nan, np.nan])
    np.testing.assert_array_equal(batch.active, [[False, False, False, True], [True, False, False, True]])
    np.testing.assert_array_equal(batch.current, [2, 0])
    # robot 0 alone advances to t = 2 (robot 1 is masked out: nothing of it changes)
    activated = batch.update(np.array([2.0, 99.0]), np.array([at_a, at_a]), robots=np.array([True, False]))
    np.testing.assert_array_equal(activated, [[False, False, True, False], [False] * 4])
    assert batch.activated_at[0, 2] == 2.0 and np.isnan(batch.satisfied_at[1, 0])
    rows = batch.table(0)
    assert [r["name"] for r in rows] == ["phi_1", "phi_2", "phi_3", "phi_4"]
    assert rows[1]["activated_at"] == 0.0 and rows[1]["duration"] == 0.0 and rows[2]["satisfied_at"] is None


def test_a_missed_deadline_fails_and_stops_the_sequence():
    batch = BatchMission(parse("F[0,1](dist(A) <= 0.2) & F[0,5](dist(B) <= 0.2)"), PLACES, ETA, 1)
    far = np.array([[5.0, 5.0]])
    for k in range(40):  # dt = 0.05 s: the first sample after b + TIME_TOL is t = 1.05
        batch.update(np.array([0.05 * k]), far if k < 30 else PLACES["B"][None])
    assert batch.failed_at[0, 0] == 0.05 * 21 and batch.failed[0] and batch.decided[0]
    assert np.isnan(batch.activated_at[0, 1])  # B never activated, though the robot reached it
    assert batch.robustness[0] < 0.0 and not batch.satisfied[0]


def test_left_side_of_until_is_checked_up_to_the_right_side():
    batch = BatchMission(parse("(dist(C) >= 1 U[2,10] dist(B) <= 0.5)"), PLACES, ETA, 2)
    # both robots reach B at t = 3; robot 1 passes C (left side violated) at t = 1, robot 0
    # only at t = 4, after its right side was met (the left side is not asked for then)
    for t in (0.0, 1.0, 3.0, 4.0):
        p0 = PLACES["B"] if t == 3.0 else PLACES["C"] if t == 4.0 else np.array([8.0, 8.0])
        p1 = PLACES["B"] if t >= 3.0 else (PLACES["C"] if t == 1.0 else np.array([8.0, 8.0]))
        batch.update(np.full(2, t), np.array([p0, p1]))
    np.testing.assert_array_equal(batch.satisfied_at[:, 0], [3.0, 3.0])  # the right side, met by both
    np.testing.assert_array_equal(batch.satisfied_at[:, 1], [3.0, np.nan])  # the hold task ends with it
    np.testing.assert_array_equal(batch.failed_at[:, 1], [np.nan, 1.0])
    assert batch.table(0)[0]["left_held"] and not batch.table(1)[0]["left_held"]
    assert batch.table(0)[0]["duration"] == 3.0  # activated at t = 0
    assert batch.satisfied.tolist() == [True, False]


@pytest.mark.parametrize("text", FORMULAS)
def test_events_of_wandering_robots_equal_single_missions(text):
    rng = np.random.default_rng(len(text))
    queues = [[wandering(PLACES, rng, 800, 0.05) for _ in range(2)] for _ in range(4)]
    seen = replay(parse(text), PLACES, ETA, queues, offsets=[0, 1, 37, 801], mode=None)
    assert seen["resets"] == 8 and seen["satisfied"] > 0 and seen["failed"] > 0
    if text in FORMULAS[1:3]:  # overlapping goals
        assert seen["chains"] > 0


def test_batch_size_is_checked():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="n .*integer >= 1"):
            BatchMission(parse(FORMULAS[0]), PLACES, ETA, bad)
