"""STL barrier b(x, t), adaptive deadline (METHOD.md §3-4) and the mission bookkeeping."""
import copy
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from helpers import MISSION_FORMULAS, MISSION_PLACES
from hypothesis import strategies as st
from reference_barrier import ReferenceBarrier

from stlcbf_gym.barrier import STLBarrier
from stlcbf_gym.core.mission import BatchMission
from stlcbf_gym.mission import Mission
from stlcbf_gym.stl import parse
from stlcbf_gym.stl.formula import literal, literal_value

PLACES = {"A": np.array([2.0, 3.0]), "B": np.array([8.0, 1.0]), "C": np.array([5.0, 6.0]),
          "D": np.array([9.0, 8.0])}
ETA = 20.0
B0 = 0.5


def make(formula, mode="adaptive", eta=ETA, b0=B0, P_i=0.9, P_r=0.025, floor=0.5):
    mission = Mission(parse(formula), PLACES, eta)
    return mission, STLBarrier(mission, mode, eta, b0, P_i, P_r, floor)


def gamma_by_hand(tb, t):
    """gamma(t) of a task's barrier: linear from gamma_0 at t_k to gamma_inf at t*, constant after."""
    if t < tb.t_star:
        return tb.gamma_0 + (tb.gamma_inf - tb.gamma_0) * (t - tb.t_k) / (tb.t_star - tb.t_k)
    return tb.gamma_inf


def dist(p, name):
    return float(np.linalg.norm(np.asarray(p) - PLACES[name]))


# ------------------------------------------------------------ values by hand


def test_single_task_value_and_gamma_by_hand():
    mission, bar = make("F[0,30](dist(A) <= 0.4)", mode="fixed")
    task = mission.tasks[0]
    p0 = np.array([7.0, 3.0])  # 5 m from A
    bar.build(task, 2.0, p0, 1.5)
    h0 = 0.4 - 5.0
    gamma_0, gamma_inf, t_star = h0 - B0, 0.2, 30.0  # gamma_inf = 0.5 h_opt = 0.5 * 0.4
    b, _, _, _ = bar.evaluate([task], 2.0, p0)
    assert b == pytest.approx(B0, abs=1e-12)  # b = b0 right after a build
    p = np.array([4.0, 5.0])
    t = 11.0
    gamma = gamma_0 + (gamma_inf - gamma_0) * (t - 2.0) / (t_star - 2.0)
    b, db_dp, db_dt, b_l = bar.evaluate([task], t, p)
    assert b == pytest.approx(0.4 - dist(p, "A") - gamma, abs=1e-12)
    assert db_dt == pytest.approx(-(gamma_inf - gamma_0) / (t_star - 2.0), rel=1e-12)
    np.testing.assert_allclose(db_dp, -(p - PLACES["A"]) / dist(p, "A"), atol=1e-12)
    # after t*: gamma = gamma_inf, db/dt = 0
    b, _, db_dt, _ = bar.evaluate([task], 31.0, p)
    assert b == pytest.approx(0.4 - dist(p, "A") - gamma_inf, abs=1e-12)
    assert db_dt == 0.0


def test_build_margin_for_several_tasks():
    # (G with a > t_k, so that t* = a lies after the build; with a <= t_k gamma is at gamma_inf at once)
    mission, bar = make("F[0,30](dist(A) <= 0.3) & F[0,40](dist(B) <= 0.2 & dist(C) >= 1) & G[3,50](dist(D) >= 0.5)")
    p = np.array([9.0, 7.2])  # 0.8 m from D: h_G - b0 = -0.2 < gamma_inf, so no clamp anywhere
    for task in mission.tasks:
        bar.build(task, 1.0, p, 1.5)
    b, _, _, b_l = bar.evaluate(mission.tasks, 1.0, p)
    np.testing.assert_allclose(b_l, B0, atol=1e-12)
    assert b == pytest.approx(B0 - np.log(3) / ETA, abs=1e-12)  # equal b_l: smooth min = b0 - ln(3)/eta


def test_always_task_started_window_is_at_gamma_inf():
    mission, bar = make("G[0,50](dist(D) >= 0.5)")
    p = np.array([9.0, 7.2])  # h = 0.3
    bar.build(mission.tasks[0], 1.0, p, 1.5)
    b, _, db_dt, _ = bar.evaluate(mission.tasks, 1.0, p)
    assert b == pytest.approx(0.3 - 0.1, abs=1e-12)  # t* = max(a, t_k) = t_k: gamma = gamma_inf = 0.2 b0
    assert db_dt == 0.0


def test_fixed_mode_t_star_is_window_end():
    mission, bar = make("F[5,17](dist(A) <= 0.2) & G[3,12](dist(D) >= 0.5)", mode="fixed")
    f_task, g_task = mission.tasks
    bar.build(f_task, 0.0, np.array([8.0, 8.0]), 1.5)
    bar.build(g_task, 0.0, np.array([8.0, 8.0]), 1.5)
    assert bar.task_barrier(f_task.index).t_star == 17.0
    assert bar.task_barrier(g_task.index).t_star == 3.0
    assert not bar.task_barrier(f_task.index).at_risk
    bar.rebuild_adaptive([f_task], 4.0, np.array([1.0, 1.0]), 1.05)  # no-op in fixed mode
    assert bar.task_barrier(f_task.index).t_k == 0.0


def test_adaptive_t_star_by_hand():
    mission, bar = make("F[0,40](dist(A) <= 0.2)")
    task = mission.tasks[0]
    p = np.array([2.0 + 3.0, 3.0 + 4.0])  # 5 m from A
    bar.build(task, 2.5, p, 1.5)
    assert bar.task_barrier(task.index).t_star == pytest.approx(2.5 + 5.0 / (0.9 * 1.5), rel=1e-12)
    assert not bar.task_barrier(task.index).at_risk
    # infeasible -> P_c = 1, rebuilt at a new time and place with a new v_max
    bar.increment_counter([task])
    q = np.array([2.0, 3.0 + 2.0])
    bar.build(task, 4.0, q, 1.05)
    assert bar.task_barrier(task.index).P_c == 1
    assert bar.task_barrier(task.index).t_star == pytest.approx(4.0 + 2.0 / ((0.9 - 0.025) * 1.05), rel=1e-12)
    b, _, _, _ = bar.evaluate([task], 4.0, q)
    assert b == pytest.approx(B0, abs=1e-12)


def test_adaptive_counter_floor():
    mission, bar = make("F[0,400](dist(A) <= 0.2)")
    task = mission.tasks[0]
    p = np.array([12.0, 3.0])  # 10 m
    bar.build(task, 0.0, p, 1.0)
    for _ in range(40):
        bar.increment_counter([task])
    bar.build(task, 0.0, p, 1.0)
    # P_i - P_r P_c never below the floor 0.5: P_c <= (0.9 - 0.5)/0.025 = 16
    assert bar.task_barrier(task.index).P_c == 16
    assert bar.task_barrier(task.index).t_star == pytest.approx(10.0 / 0.5, rel=1e-9)


def test_adaptive_cap_sets_at_risk():
    mission, bar = make("F[0,10](dist(A) <= 0.2)")
    task = mission.tasks[0]
    p = np.array([2.0 + 17.0, 3.0])  # 17 m in 10 s needs 1.7 m/s (paper's Example 1)
    bar.build(task, 0.0, p, 1.5)
    tb = bar.task_barrier(task.index)
    assert tb.t_star == 10.0 and tb.at_risk
    bar.build(task, 0.0, np.array([2.0 + 9.0, 3.0]), 1.5)  # 9/(0.9*1.5) = 6.67 s < 10
    assert not bar.task_barrier(task.index).at_risk
    assert bar.task_barrier(task.index).t_star == pytest.approx(9.0 / 1.35)


# ------------------------------------------------ against the per-task reference
@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
@pytest.mark.parametrize("text", MISSION_FORMULAS)
def test_random_calls_equal_the_per_task_reference(text, mode):
    """Random builds (one task or a list, in any order), rebuilds, P_c increments and
    evaluations over random subsets of the tasks, with copies and pickles of the barrier
    on the way: STLBarrier (BatchBarrier with N = 1) equals tests/reference_barrier.py's
    per-task code, state and outputs alike."""
    rng = np.random.default_rng([len(text), len(mode)])
    mission = Mission(parse(text), MISSION_PLACES, ETA)
    tasks, bar = mission.tasks, STLBarrier(mission, mode, ETA, B0, 0.9, 0.025, 0.5)
    ref = ReferenceBarrier(mode, ETA, B0, 0.9, 0.025, 0.5)
    built, t = set(), 0.0
    for _ in range(300):
        t += rng.uniform(0.0, 0.3)
        p, v = rng.uniform(-1.0, 11.0, 2), rng.uniform(0.3, 1.5)
        some = [tasks[i] for i in rng.permutation(len(tasks))[: rng.integers(0, len(tasks) + 1)]]
        op = rng.integers(5) if built else 0
        if op == 0:
            if some and rng.random() < 0.3:
                some = some[:1]
                bar.build(some[0], t, p, v)
            else:
                bar.build(some, t, p, v)
            for task in some:
                ref.build(task, t, p, v)
                built.add(task.index)
            continue
        some = [task for task in some if task.index in built]
        if op == 1:
            bar.rebuild_adaptive(some, t, p, v)
            ref.rebuild_adaptive(some, t, p, v)
        elif op == 2:
            bar.increment_counter(some)
            ref.increment_counter(some)
        elif op == 3:
            step = 0.05 * v
            got, want = bar.evaluate_with_loss(some, t, p, step), ref.evaluate(some, t, p)
            for name, g, w in zip(("b", "db_dp", "db_dt", "b_tasks"), got, want):
                np.testing.assert_allclose(g, w, rtol=0, atol=1e-12, err_msg=name)
            assert got[4] == pytest.approx(ref.linearisation_loss(some, t, p, step), rel=0, abs=1e-12)
            for g, w in zip(bar.evaluate(some, t, p), got):
                np.testing.assert_array_equal(g, w)
        else:
            bar = pickle.loads(pickle.dumps(bar)) if rng.random() < 0.5 else copy.deepcopy(bar)
        for index in built:
            got, want = bar.task_barrier(index), ref.barriers[index]
            np.testing.assert_allclose([got.t_k, got.t_star, got.gamma_0, got.gamma_inf, got.slope],
                                       [want.t_k, want.t_star, want.gamma_0, want.gamma_inf, want.slope],
                                       rtol=0, atol=1e-12)
            assert (got.at_risk, got.P_c) == (want.at_risk, want.P_c)


# ----------------------------------------------------- finite differences

FORMULAS = {
    "one": "F[0,30](dist(A) <= 0.3)",
    "several": ("F[0,30](dist(A) <= 0.3) & F[0,40](dist(B) <= 0.2 & dist(C) >= 1) & "
                "G[0,50](dist(D) >= 0.5) & F[0,45](!(dist(C) >= 0.5) & dist(A) >= 2)"),
}


def built(key, mode, rng):
    mission, bar = make(FORMULAS[key], mode=mode)
    t_k = 0.5
    p_k = rng.uniform([0, 0], [10, 10])
    for task in mission.tasks:
        bar.build(task, t_k, p_k, 1.5)
    return mission, bar


def fd_check(bar, tasks, p, t):
    b, db_dp, db_dt, _ = bar.evaluate(tasks, t, p)
    h = 1e-6
    fd_p = np.array([(bar.evaluate(tasks, t, p + h * e)[0] - bar.evaluate(tasks, t, p - h * e)[0]) / (2 * h)
                     for e in np.eye(2)])
    fd_t = (bar.evaluate(tasks, t + h, p)[0] - bar.evaluate(tasks, t - h, p)[0]) / (2 * h)
    np.testing.assert_allclose(db_dp, fd_p, rtol=1e-5, atol=1e-6)
    assert db_dt == pytest.approx(fd_t, rel=1e-5, abs=1e-6)


def away_from_kinks(bar, tasks, p, t):
    if any(np.linalg.norm(p - q) < 0.05 for q in PLACES.values()):
        return False
    return all(abs(t - bar.task_barrier(k.index).t_star) > 1e-3 for k in tasks)


@pytest.mark.parametrize("key", ["one", "several"])
@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_gradients_match_finite_differences(key, mode):
    rng = np.random.default_rng([len(key), len(mode)])  # deterministic (str hash is salted)
    mission, bar = built(key, mode, rng)
    checked = 0
    while checked < 40:
        p = rng.uniform([0, 0], [10, 10])
        t = rng.uniform(0.5, 40.0)
        tasks = [mission.tasks[i] for i in sorted(rng.choice(len(mission.tasks), rng.integers(1, len(mission.tasks) + 1),
                                                              replace=False))]
        if not away_from_kinks(bar, tasks, p, t):
            continue
        fd_check(bar, tasks, p, t)
        checked += 1


@settings(max_examples=60, deadline=None)
@given(x=st.floats(0, 10), y=st.floats(0, 10), t=st.floats(0.5, 60), eta=st.sampled_from([2.0, 20.0, 80.0]))
def test_smooth_min_bounds(x, y, t, eta):
    mission, bar = make(FORMULAS["several"], eta=eta)
    p_k = np.array([1.0, 9.0])
    for task in mission.tasks:
        bar.build(task, 0.5, p_k, 1.5)
    p = np.array([x, y])
    b, _, _, b_l = bar.evaluate(mission.tasks, t, p)
    # b_l independently: h_l by hand minus gamma_l(t) by hand
    assert b_l[0] == pytest.approx(0.3 - dist(p, "A") - gamma_by_hand(bar.task_barrier(0), t), abs=1e-12)
    assert b_l[2] == pytest.approx(dist(p, "D") - 0.5 - gamma_by_hand(bar.task_barrier(2), t), abs=1e-12)
    n = len(b_l)
    assert b <= b_l.min() + 1e-12
    assert b >= b_l.min() - np.log(n) / eta - 1e-12
    # equals the definition -(1/eta) ln sum exp(-eta b_l) when that does not overflow
    if np.all(-eta * b_l < 700):
        assert b == pytest.approx(-np.log(np.sum(np.exp(-eta * b_l))) / eta, rel=1e-9, abs=1e-9)


def test_no_active_task_gives_infinite_barrier():
    _, bar = make(FORMULAS["one"])
    b, db_dp, db_dt, b_l = bar.evaluate([], 1.0, np.zeros(2))
    assert b == np.inf and db_dt == 0.0 and np.all(db_dp == 0) and b_l.size == 0


def test_bad_mode_rejected():
    with pytest.raises(ValueError, match="mode"):
        STLBarrier(Mission(parse(FORMULAS["one"]), PLACES, ETA), "sometimes", 20.0, 0.5, 0.9, 0.025, 0.5)


# ------------------------------------------------------------------ mission

DT = 0.25  # exact in binary, so k*DT hits the scripted times exactly


def run_script(formula, script, t_end):
    """script: list of (t_from, place); the robot is teleported to the place from t_from on."""
    mission = Mission(parse(formula), PLACES, ETA)
    log = []
    for k in range(int(t_end / DT) + 1):
        t = k * DT
        here = [q for t0, q in script if t >= t0]
        p = PLACES[here[-1]] if here else np.array([0.0, 9.5])
        for task in mission.update(t, p):
            log.append((task.name, t))
    return mission, log


def test_activation_order_and_times():
    # written out of deadline order on purpose
    formula = ("F[45,60](dist(D) <= 0.2) & F[0,10](dist(A) <= 0.2) & F[12,50](dist(C) <= 0.2) & "
               "F[10,40](dist(B) <= 0.2)")
    script = [(3.0, "A"), (15.0, "B"), (20.0, "C"), (30.0, "D")]
    mission, log = run_script(formula, script, 60.0)
    by_name = {t.name: t for t in mission.tasks}
    D, A, C, B = (by_name[f"phi_{i}"] for i in (1, 2, 3, 4))
    assert [t.name for t in mission.sequence] == ["phi_2", "phi_4", "phi_3", "phi_1"]
    # activation at max(previous satisfied, own a)
    assert log == [("phi_2", 0.0), ("phi_4", 10.0), ("phi_3", 15.0), ("phi_1", 45.0)]
    # A reached at 3 -> B activated at max(3, a=10) = 10; B reached at 15 -> C at max(15, 12) = 15
    assert (A.activated_at, A.satisfied_at) == (0.0, 3.0)
    assert (B.activated_at, B.satisfied_at) == (10.0, 15.0)
    assert (C.activated_at, C.satisfied_at) == (15.0, 20.0)
    # C satisfied at 20 but D's a = 45: activated at 45; the robot waits at D since 30,
    # which does not count before a: satisfied at 45
    assert (D.activated_at, D.satisfied_at) == (45.0, 45.0)
    assert mission.satisfied and not mission.failed
    # the table is in written order (D, A, C, B), not in activation order
    rows = mission.table()
    assert [row["name"] for row in rows] == ["phi_1", "phi_2", "phi_3", "phi_4"]
    durations = [row["duration"] for row in rows]
    assert durations == [0.0, 3.0, 5.0, 5.0]
    assert sum(durations) == 13.0


def test_clamped_gamma_when_already_deep_inside():
    # G task with the robot far inside the safe set: gamma_0 = min(h - b0, gamma_inf) = gamma_inf = 0.2 b0
    mission, bar = make("G[0,50](dist(D) >= 0.5)")
    p = np.array([5.0, 3.0])
    bar.build(mission.tasks[0], 0.0, p, 1.5)
    b, _, db_dt, _ = bar.evaluate(mission.tasks, 0.0, p)
    assert b == pytest.approx(dist(p, "D") - 0.5 - 0.1, abs=1e-12)
    assert db_dt == 0.0


def test_phase_durations_like_table_one():
    formula = ("F[0,10](dist(A) <= 0.2) & F[10,40](dist(B) <= 0.2) & F[40,50](dist(C) <= 0.2) & "
               "F[50,60](dist(D) <= 0.2)")
    mission, log = run_script(formula, [(6.5, "A"), (35.0, "B"), (49.0, "C"), (56.5, "D")], 60.0)
    assert [t for _, t in log] == [0.0, 10.0, 40.0, 50.0]
    assert [row["duration"] for row in mission.table()] == [6.5, 25.0, 9.0, 6.5]


def test_goal_before_window_does_not_satisfy():
    mission = Mission(parse("F[5,10](dist(A) <= 0.2)"), PLACES, ETA)
    for k in range(int(4.75 / DT) + 1):
        mission.update(k * DT, PLACES["A"])
    task = mission.tasks[0]
    assert task.active and task.satisfied_at is None
    mission.update(5.0, PLACES["A"])
    assert task.satisfied_at == 5.0


def test_missed_window_fails():
    mission, _ = run_script("F[0,5](dist(A) <= 0.2) & F[5,10](dist(B) <= 0.2)", [(7.0, "A")], 10.0)
    A = mission.tasks[0]
    assert A.satisfied_at is None
    assert A.failed_at is not None and 5.0 < A.failed_at <= 5.0 + DT
    assert mission.failed and mission.decided and not mission.satisfied
    assert mission.tasks[1].activated_at is None


def test_always_task_fails_when_violated_in_window():
    # G[2,8] avoid D; the robot visits D at t = 6
    mission, _ = run_script("G[2,8](dist(D) >= 0.5) & F[0,20](dist(A) <= 0.2)", [(6.0, "D"), (7.0, "A")], 10.0)
    g = mission.tasks[0]
    assert g.activated_at == 0.0
    assert g.failed_at == 6.0
    assert mission.failed


def test_always_task_satisfied_at_window_end():
    mission, _ = run_script("G[2,8](dist(D) >= 0.5) & F[0,20](dist(A) <= 0.2)", [(1.0, "A")], 10.0)
    g, f = mission.tasks
    assert g.satisfied_at == 8.0 and f.satisfied_at == 1.0
    assert mission.satisfied


def test_until_left_side_must_hold():
    # (dist(D) >= 0.5) U[0,10] (dist(A) <= 0.2): reaching A at 4 satisfies both parts
    mission, _ = run_script("(dist(D) >= 0.5) U[0,10] (dist(A) <= 0.2)", [(4.0, "A")], 10.0)
    assert all(t.satisfied_at == 4.0 for t in mission.tasks)
    mission, _ = run_script("(dist(D) >= 0.5) U[0,10] (dist(A) <= 0.2)", [(2.0, "D"), (4.0, "A")], 10.0)
    assert mission.failed


# ------------------------------------------------------------ discrete-time loss
@pytest.mark.parametrize("text", ["dist(A) <= 0.2", "dist(A) <= 3", "dist(A) >= 1", "!(dist(A) <= 1)"])
@pytest.mark.parametrize("step", [0.005, 0.05, 0.5])
def test_one_literal_linearisation_loss_bounds_the_definition(text, step):
    """``h(p) + dh/dp . D - h(p + D) <= loss`` for every ``|D| <= step``, with h(p + D) from
    the literal's definition, at random points, the cone's tip (p at the place) among them."""
    psi = parse(text, fragment=False)
    pred, sign = literal(psi)
    mission = BatchMission(parse(f"F[0,1] ({text})"), PLACES, ETA, 1)
    rng = np.random.default_rng(7)
    points = np.vstack([PLACES["A"] + rng.normal(scale=2.0, size=(400, 2)),
                        PLACES["A"] + rng.normal(scale=step, size=(100, 2))])
    h, grad = mission.literal_values(points)
    loss = mission.linearisation_loss(points, np.full(len(points), step))[:, 0]
    by_definition = literal_value(sign, pred.threshold, np.linalg.norm(points - PLACES["A"], axis=1))
    np.testing.assert_allclose(h[:, 0], by_definition, atol=1e-12)
    D = rng.normal(size=(len(points), 8, 2))
    D *= (step * rng.uniform(0.5, 1.0, size=(len(points), 8)) / np.linalg.norm(D, axis=2))[..., None]
    moved = literal_value(sign, pred.threshold, np.linalg.norm(points[:, None] + D - PLACES["A"], axis=2))
    assert np.all(h + np.einsum("kj,kdj->kd", grad[:, 0], D) - moved <= loss[:, None] + 1e-12)
