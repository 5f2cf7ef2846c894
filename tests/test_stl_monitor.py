"""Tests of the robustness monitor against hand computations and a brute-force reference."""

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlcbf_gym.stl import (
    TIME_TOL,
    Always,
    And,
    Eventually,
    Not,
    Predicate,
    TrueFormula,
    Until,
    parse,
    robustness,
    robustness_signal,
    satisfaction_time,
)

# Robot moving along x at 1 m/s, sampled every second: x(t) = t for t = 0..10.
TIMES = np.arange(11.0)
POSITIONS = np.column_stack([TIMES, np.zeros(11)])
PLACES = {"p": np.array([5.0, 0.0]), "q": np.array([8.0, 0.0])}
NEAR_P = Predicate("p", "<=", 1.0)  # h = 1 - |t - 5|
FAR_P = Predicate("p", ">=", 1.0)  # h = |t - 5| - 1
NEAR_Q = Predicate("q", "<=", 1.0)  # h = 1 - |t - 8|


def rho(formula, t=0.0):
    return robustness(formula, TIMES, POSITIONS, PLACES, t)


def test_predicate_and_boolean_operators():
    assert rho(NEAR_P) == -4.0  # 1 - 5
    assert rho(NEAR_P, 5.0) == 1.0
    assert rho(FAR_P, 7.0) == 1.0  # 2 - 1
    assert rho(Not(NEAR_P), 5.0) == -1.0
    assert rho(TrueFormula()) == math.inf
    # at t = 6: near p gives 1 - 1 = 0, near q gives 1 - 2 = -1
    assert rho(NEAR_P & NEAR_Q, 6.0) == -1.0
    assert rho(And((NEAR_P, NEAR_Q, TrueFormula())), 7.0) == -1.0  # near p: 1 - 2


def test_eventually_hand_values():
    assert rho(Eventually(0, 10, NEAR_P)) == 1.0  # peak at t = 5
    assert rho(Eventually(0, 3, NEAR_P)) == -1.0  # best x = 3: 1 - 2
    assert rho(Eventually(7, 9, NEAR_P)) == -1.0  # best x = 7
    assert rho(Eventually(1, 2, NEAR_P), 5.0) == 0.0  # x in {6, 7}: best 1 - 1 = 0
    # window [8, 20] at t = 0 clipped to samples 8..10: best x = 8, 1 - 3
    assert rho(Eventually(8, 20, NEAR_P)) == -2.0
    # window [13, 25] at t = 5 holds no samples
    assert rho(Eventually(8, 20, NEAR_P), 5.0) == -math.inf


def test_always_hand_values():
    assert rho(Always(0, 10, FAR_P)) == -1.0  # |5 - 5| - 1
    assert rho(Always(6, 10, FAR_P)) == 0.0  # min at x = 6
    assert rho(Always(0, 2, FAR_P), 1.0) == 1.0  # x in {1,2,3}: min |3 - 5| - 1
    assert rho(Always(8, 20, FAR_P), 5.0) == math.inf  # empty window


def test_signal_of_eventually_matches_hand_table():
    # F[0,2] near p at t = k: max over x in {k, k+1, k+2} (clipped at 10) of 1 - |x - 5|
    expected = [-2, -1, 0, 1, 1, 1, 0, -1, -2, -3, -4]
    np.testing.assert_array_equal(
        robustness_signal(Eventually(0, 2, NEAR_P), TIMES, POSITIONS, PLACES), expected
    )


def test_until_hand_values():
    keep_out = Predicate("p", ">=", 0.5)  # h1 = |x - 5| - 0.5, -0.5 at x = 5
    # From t = 0 the robot must cross p (h1 = -0.5) before q is reached (h2 > -0.5
    # only for x in 6..10); for x <= 4, h2 = 1 - (8 - x) <= -3.  Best: -0.5.
    assert rho(Until(0, 10, keep_out, NEAR_Q)) == -0.5
    # From t = 6 on the robot never comes back to p: min of h1 on [6, t1] is h1(6) = 0.5,
    # h2 on t1 = 6..10 is -1, 0, 1, 0, -1: best min(1, 0.5) at t1 = 8.
    assert rho(Until(0, 4, keep_out, NEAR_Q), 6.0) == 0.5
    # left side always true: same as F
    assert rho(Until(0, 10, TrueFormula(), NEAR_Q)) == 1.0
    # left side evaluated on [t, t1] includes t itself: at t = 5, h1 = -0.5
    assert rho(Until(2, 4, keep_out, NEAR_Q), 5.0) == -0.5
    # window [7, 8] from t = 0: min over [0, 7] of h1 is -0.5, h2(7) = 0, h2(8) = 1
    assert rho(Until(7, 8, keep_out, NEAR_Q)) == -0.5
    # window of one sample, t1 = t: min(h1(t), h2(t)); at t = 9: min(3.5, 0)
    assert rho(Until(0, 0, keep_out, NEAR_Q), 9.0) == 0.0
    assert rho(Until(5, 6, keep_out, NEAR_Q), 8.0) == -math.inf  # empty window


def test_nested_hand_value():
    # G[0,2] F[0,3] near p from t = 0: F[0,3] at t = 0, 1, 2 is -1, 0, 1 -> min -1
    assert rho(Always(0, 2, Eventually(0, 3, NEAR_P))) == -1.0
    # F[0,10] G[0,2] far p: G[0,2] at t = k is min over x in {k, k+1, k+2} clipped to 10
    # of |x - 5| - 1; largest at t = 10 where the window is {10}: 5 - 1
    assert rho(Eventually(0, 10, Always(0, 2, FAR_P))) == 4.0


def test_float_times_use_tolerance():
    # 0.01 * 3 is 0.030000000000000002 > 0.03: the sample must still count in F[0,0.03]
    times = 0.01 * np.arange(10)
    positions = np.zeros((10, 2))
    positions[3] = [1.0, 0.0]  # only sample 3 reaches the place
    places = {"g": np.array([1.0, 0.0])}
    task = parse("F[0,0.03](dist(g) <= 0.5)")
    assert robustness(task, times, positions, places) == 0.5
    assert robustness(parse("F[0,0.02](dist(g) <= 0.5)"), times, positions, places) == -0.5
    assert robustness(parse("F[0.03,0.05](dist(g) <= 0.5)"), times, positions, places) == 0.5
    assert robustness(task, times, positions, places, t=0.01 * 3) == 0.5
    assert satisfaction_time(task, times, positions, places) == pytest.approx(0.03)


def test_satisfaction_time():
    times = 0.1 * np.arange(101)  # x = t at 1 m/s, 0..10 s
    positions = np.column_stack([times, np.zeros(101)])
    places = {"g": np.array([5.0, 0.0])}
    # at x = 4.5 the robustness is exactly 0 (not satisfied: > 0 is needed), at x = 4.6 it is 0.1
    assert satisfaction_time(parse("F[0,10](dist(g) <= 0.5)"), times, positions, places) == (
        pytest.approx(4.6)
    )
    # a goal touched before the task was activated does not count
    assert satisfaction_time(parse("F[0,10](dist(g) <= 0.5)"), times, positions, places, after=5.2) == (
        pytest.approx(5.2)
    )
    assert satisfaction_time(parse("F[0,10](dist(g) <= 0.5)"), times, positions, places, after=5.5) is None
    # the right side of an until
    assert satisfaction_time(parse("(dist(g) >= 9) U[0,10] (dist(g) <= 0.5)"), times, positions, places) == (
        pytest.approx(4.6)
    )
    # window opens while the robot is inside the ball: first sample of the window
    assert satisfaction_time(parse("F[4.9,10](dist(g) <= 0.5)"), times, positions, places) == (
        pytest.approx(4.9)
    )
    # robot has left the ball (x > 5.5) before the window opens
    assert satisfaction_time(parse("F[6,10](dist(g) <= 0.5)"), times, positions, places) is None
    # window past the recorded trajectory
    assert satisfaction_time(parse("F[20,30](dist(g) <= 0.5)"), times, positions, places) is None
    with pytest.raises(TypeError):
        satisfaction_time(parse("G[0,1](dist(g) <= 0.5)"), times, positions, places)


def test_moving_place():
    # the place moves with the robot, 2 m ahead: h = 3 - 2 = 1 everywhere
    places = {"p": POSITIONS + [2.0, 0.0]}
    sig = robustness_signal(Always(0, 3, Predicate("p", "<=", 3.0)), TIMES, POSITIONS, places)
    np.testing.assert_allclose(sig, np.ones(11))


@pytest.mark.parametrize(
    "times,positions,places,match",
    [
        (np.arange(3.0), np.zeros((4, 2)), PLACES, r"positions must have shape \(N, 2\) = \(3, 2\)"),
        (np.arange(3.0), np.zeros((3, 3)), PLACES, "positions"),
        (np.array([0.0, 2.0, 1.0]), np.zeros((3, 2)), PLACES, r"times must be strictly increasing"),
        (np.array([0.0, 1.0, 1.0]), np.zeros((3, 2)), PLACES, r"times\[2\]"),
        (np.zeros((3, 1)), np.zeros((3, 2)), PLACES, r"times must have shape \(N,\)"),
        (np.array([]), np.zeros((0, 2)), PLACES, "times"),
        (np.array([0.0, np.nan]), np.zeros((2, 2)), PLACES, "times must be finite"),
        (np.arange(2.0), np.full((2, 2), np.inf), PLACES, "positions must be finite"),
        (np.arange(2.0), np.zeros((2, 2)), {"q": np.zeros(2)},
         r"unknown place 'p'.*known places in places: \['q'\]"),
        (np.arange(2.0), np.zeros((2, 2)), {"p": np.zeros(3), "q": np.zeros(2)},
         r"places\['p'\] must have shape"),
    ],
)
def test_input_validation(times, positions, places, match):
    with pytest.raises(ValueError, match=match):
        robustness_signal(Eventually(0, 1, NEAR_P & NEAR_Q), times, positions, places)


def test_t_must_be_a_sample_time():
    with pytest.raises(ValueError, match="not a sample time"):
        rho(NEAR_P, 0.5)
    with pytest.raises(ValueError, match="not a sample time"):
        rho(NEAR_P, 11.0)
    with pytest.raises(TypeError):
        robustness("F[0,1] true", TIMES, POSITIONS, PLACES)


def test_mission_speed():
    mission = parse(
        "F[0,10](dist(home_pose) <= 0.2) & F[10,40](dist(platform_1) <= 0.2) & "
        "F[40,50](dist(corridor) <= 0.2) & F[50,60](dist(charge_pose) <= 0.2)"
    )
    times = 0.01 * np.arange(6000)
    rng = np.random.default_rng(0)
    positions = np.cumsum(rng.normal(scale=0.01, size=(6000, 2)), axis=0)
    places = {name: rng.uniform(-1, 1, 2) for name in mission.places()}
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        robustness(mission, times, positions, places)
        best = min(best, time.perf_counter() - start)
    assert best < 0.05


# ---------------------------------------------------------------- brute-force reference


def brute_force_signal(formula, times, positions, places):
    """rho at every sample, straight from the definition, with nested loops."""
    n = len(times)
    memo = {}

    def in_window(k, j, a, b):
        return times[k] + a - TIME_TOL <= times[j] <= times[k] + b + TIME_TOL

    def rho_at(f, k):
        key = (id(f), k)
        if key not in memo:
            memo[key] = evaluate(f, k)
        return memo[key]

    def evaluate(f, k):
        if isinstance(f, TrueFormula):
            return math.inf
        if isinstance(f, Predicate):
            q = places[f.place]
            d = math.hypot(positions[k][0] - q[0], positions[k][1] - q[1])
            return f.threshold - d if f.op in ("<=", "<") else d - f.threshold
        if isinstance(f, Not):
            return -rho_at(f.child, k)
        if isinstance(f, And):
            return min(rho_at(c, k) for c in f.children)
        if isinstance(f, Eventually):
            best = -math.inf
            for j in range(n):
                if in_window(k, j, f.a, f.b):
                    best = max(best, rho_at(f.child, j))
            return best
        if isinstance(f, Always):
            worst = math.inf
            for j in range(n):
                if in_window(k, j, f.a, f.b):
                    worst = min(worst, rho_at(f.child, j))
            return worst
        if isinstance(f, Until):
            best = -math.inf
            for j in range(n):
                if in_window(k, j, f.a, f.b):
                    held = math.inf
                    for i in range(k, j + 1):
                        held = min(held, rho_at(f.left, i))
                    best = max(best, min(rho_at(f.right, j), held))
            return best
        raise TypeError(f)

    return np.array([rho_at(formula, k) for k in range(n)])


PLACE_NAMES = ["a", "b"]
quarter = st.integers(0, 12).map(lambda k: k / 4)  # 0 .. 3 s on a dyadic grid
intervals = st.tuples(quarter, quarter).map(sorted)
predicates = st.builds(
    Predicate, st.sampled_from(PLACE_NAMES), st.sampled_from(["<=", "<", ">=", ">"]),
    st.floats(0.0, 2.0),
)
formulas = st.recursive(
    st.one_of(predicates, st.just(TrueFormula())),
    lambda sub: st.one_of(
        st.builds(Not, sub),
        st.lists(sub, min_size=2, max_size=3).map(tuple).map(And),
        st.builds(lambda ab, c: Eventually(*ab, c), intervals, sub),
        st.builds(lambda ab, c: Always(*ab, c), intervals, sub),
        st.builds(lambda ab, l, r: Until(*ab, l, r), intervals, sub, sub),
    ),
    max_leaves=6,
)


@st.composite
def trajectories(draw):
    n = draw(st.integers(1, 12))
    if draw(st.booleans()):
        steps = draw(st.lists(st.sampled_from([0.25, 0.5, 1.0]), min_size=n, max_size=n))
    else:  # irregular float steps
        steps = draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n))
    times = np.cumsum(steps) - steps[0]
    coords = st.floats(-3.0, 3.0)
    positions = np.array(draw(st.lists(st.tuples(coords, coords), min_size=n, max_size=n)))
    places = {name: np.array(draw(st.tuples(coords, coords))) for name in PLACE_NAMES}
    return times, positions, places


@settings(max_examples=300, deadline=None)
@given(formulas, trajectories())
def test_matches_brute_force(formula, trajectory):
    times, positions, places = trajectory
    expected = brute_force_signal(formula, times, positions, places)
    actual = robustness_signal(formula, times, positions, places)
    assert actual.shape == times.shape
    np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-12)
    assert robustness(formula, times, positions, places, t=times[0]) == pytest.approx(
        expected[0], rel=1e-12, abs=1e-12
    )


@settings(max_examples=100, deadline=None)
@given(formulas, intervals, trajectories())
def test_derived_operator_identities(child, ab, trajectory):
    times, positions, places = trajectory
    a, b = ab

    def sig(f):
        return robustness_signal(f, times, positions, places)

    # F = true U phi and G phi = !F !phi (paper Sec. II-A)
    np.testing.assert_array_equal(sig(Eventually(a, b, child)), sig(Until(a, b, TrueFormula(), child)))
    np.testing.assert_array_equal(sig(Always(a, b, child)), sig(Not(Eventually(a, b, Not(child)))))


def test_disjunction_and_implication_follow_the_definition():
    """rho(a | b) = max(rho a, rho b) and rho(a -> b) = max(-rho a, rho b), at every sample,
    against the predicates' own signals."""
    places = {"a": np.array([0.0, 0.0]), "b": np.array([3.0, 0.0])}
    times = np.arange(0.0, 2.0, 0.1)
    positions = np.column_stack([1.5 * times, np.zeros_like(times)])
    a = 1.0 - np.hypot(positions[:, 0] - 0.0, positions[:, 1])  # dist(a) <= 1
    b = 0.5 - np.hypot(positions[:, 0] - 3.0, positions[:, 1])  # dist(b) <= 0.5
    either = robustness_signal(parse("dist(a) <= 1 | dist(b) <= 0.5", fragment=False), times, positions, places)
    implied = robustness_signal(parse("dist(a) <= 1 -> dist(b) <= 0.5", fragment=False), times, positions, places)
    np.testing.assert_allclose(either, np.maximum(a, b), rtol=0, atol=1e-12)
    np.testing.assert_allclose(implied, np.maximum(-a, b), rtol=0, atol=1e-12)
    # F over a disjunction: the best sample of either
    f = robustness(parse("F[0,1.9](dist(a) <= 1 | dist(b) <= 0.5)", fragment=False), times, positions, places)
    assert f == pytest.approx(np.max(np.maximum(a, b)), abs=1e-12)
