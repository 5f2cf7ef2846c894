"""The safety filter: QP optimality against an independent solver, pass-through, the
infeasibility ladder, hard-constraint properties and input validation (METHOD.md §5)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize, nnls

import stlcbf_gym as sg
from stlcbf_gym.shield.constraints import NO_BOUND
from stlcbf_gym.robot import OmniRobot

pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")

INFO_KEYS = {"u_ref", "u_safe", "intervened", "intervention_norm", "b", "b_tasks", "h_obstacles", "v_max", "speed",
             "mode", "t_star", "P_c", "at_risk", "solver_status", "solver_iterations", "solve_time_s",
             "osqp_solve_time_s", "ladder", "stl_slack"}


def robot_of(scenario):
    r = scenario.robot
    return OmniRobot(r.wheel_radius, r.body_radius, r.u_max)


# ------------------------------------------------------- independent QP solves


def tightened(filt):
    """Rows of the QP in u with the filter's tightening: list of (a (3,), lower) with a.u >= lower."""
    A, lo, up, tight = filt.cons.A, filt.cons.lower, filt.cons.upper, filt.params.tightening
    rows = []
    for a, l, u in zip(A, lo, up):
        if -NO_BOUND < l:  # an absent bound is stored as -+NO_BOUND (OSQP's infinity)
            rows.append((a.copy(), l + tight))
        if u < NO_BOUND:
            rows.append((-a.copy(), -(u - tight)))
    G = np.array([r[0] for r in rows])
    g = np.array([r[1] for r in rows])
    return G, g


def scipy_qp(filt, u_ref):
    """min ||u - u_ref||^2 s.t. the exposed rows, by SLSQP on z = u / u_max with unit rows."""
    u_max = filt.robot.u_max
    G, g = tightened(filt)
    Gz = G * u_max
    norms = np.linalg.norm(Gz, axis=1)
    Gz, gz = Gz / norms[:, None], g / norms
    z_ref = u_ref / u_max
    res = minimize(lambda z: np.sum((z - z_ref) ** 2), np.zeros(3), jac=lambda z: 2 * (z - z_ref),
                   constraints=[{"type": "ineq", "fun": lambda z: Gz @ z - gz, "jac": lambda z: Gz}],
                   method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
    assert res.success, res.message
    return res.x * u_max


def kkt_residual(filt, u, u_ref):
    """Relative stationarity residual of u for the tightened QP, multipliers >= 0 by NNLS."""
    G, g = tightened(filt)
    norms = np.linalg.norm(G, axis=1)
    Gn, gn = G / norms[:, None], g / norms
    slack = Gn @ u - gn  # rad/s
    assert np.all(slack >= -1e-6), slack.min()  # primal feasible
    active = slack <= 1e-5 * (1.0 + np.linalg.norm(u))
    grad = 2.0 * (u - u_ref)
    if not np.any(active):
        return np.linalg.norm(grad) / (1.0 + np.linalg.norm(u))
    lam, res = nnls(Gn[active].T, grad)
    return res / max(np.linalg.norm(grad), 1e-9)


def test_qp_solution_matches_scipy_and_kkt(station):
    filt = sg.SafetyFilter.from_scenario(station)
    robot = robot_of(station)
    rng = np.random.default_rng(3)
    x0 = np.array([*station.place("charge_pose"), 0.0])
    compared = intervened = 0
    # along a nominal (u_ref = 0) run, every 150 steps: the nominal input and 3 random references
    x = x0.copy()
    for k in range(3000):
        t = k * station.dt
        u, info = filt.nominal(x, t)
        if k % 150 == 0:
            for u_ref in [np.zeros(3)] + [rng.uniform(-1, 1, 3) * robot.u_max for _ in range(3)]:
                u_safe, inf2 = filt(x, t, u_ref)
                if inf2["ladder"] != 0:
                    continue
                ref = scipy_qp(filt, u_ref)
                scale = max(np.linalg.norm(ref), 1.0)
                assert np.linalg.norm(u_safe - ref) <= 1e-4 * scale, (t, u_ref, u_safe, ref)
                assert kkt_residual(filt, u_safe, u_ref) < 1e-4
                compared += 1
                intervened += inf2["intervened"]
        x = robot.step(x, u, station.dt)
    assert compared >= 40 and intervened >= 20


# ------------------------------------------------------------ pass-through


@pytest.mark.parametrize("mode,b0", [("fixed", 0.5), ("adaptive", 3.0)])
def test_safe_reference_passes_unchanged(make_scenario, mode, b0):
    sc = make_scenario(formula="F[0,30](dist(goal) <= 0.2)", filter={"b0": b0})
    filt = sg.SafetyFilter.from_scenario(sc, mode=mode)
    robot = robot_of(sc)
    theta = 0.4
    state = np.array([2.0, 5.0, theta])  # goal (7, 5) lies in +x
    u_ref = robot.wheel_speeds(theta, [0.3, 0.05, 0.1])  # 0.3 m/s towards the goal, a little rotation
    u, info = filt(state, 0.0, u_ref)
    assert set(info) >= INFO_KEYS
    assert info["b"] == pytest.approx(b0)
    assert info["ladder"] == 0 and info["intervened"] is False
    assert info["intervention_norm"] == 0.0
    np.testing.assert_array_equal(u, u_ref)
    assert info["mode"] == mode


def test_unsafe_reference_is_modified_and_reported(make_scenario):
    sc = make_scenario(formula="F[0,30](dist(goal) <= 0.2)")
    filt = sg.SafetyFilter.from_scenario(sc, mode="fixed")
    robot = robot_of(sc)
    state = np.array([2.0, 5.0, 0.0])
    u_ref = robot.wheel_speeds(0.0, [2.5, 0.0, 0.0])  # faster than v_max = 1.5
    u, info = filt(state, 0.0, u_ref)
    assert info["intervened"] is True and info["ladder"] == 0
    assert info["intervention_norm"] == pytest.approx(np.linalg.norm(u - u_ref))
    v = robot.g(0.0) @ u
    assert np.hypot(v[0], v[1]) <= 1.5 * (1 + 1e-6)
    assert info["speed"] == pytest.approx(np.hypot(v[0], v[1]))
    # the projection keeps the direction: full polygon speed along +x (a face normal)
    assert v[0] == pytest.approx(1.5 * np.cos(np.pi / 32), abs=1e-4)


# ------------------------------------------------------------------ ladder


def far_goal(make_scenario):
    # 10 m in 2 s: 5 m/s needed, v_max = 1.5
    return make_scenario(places={"start": [2.0, 5.0], "goal": [12.0, 5.0]}, formula="F[0,2](dist(goal) <= 0.2)")


def test_impossible_deadline_fixed_mode_relaxes_stl(make_scenario):
    sc = far_goal(make_scenario)
    filt = sg.SafetyFilter.from_scenario(sc, mode="fixed")
    robot = robot_of(sc)
    state = np.array([2.0, 5.0, 0.0])
    u, info = filt.nominal(state, 0.0)
    assert info["ladder"] == 2
    assert info["P_c"] == 0  # no rebuild in fixed mode
    assert info["t_star"] == {"phi_1": 2.0}
    assert np.all(np.isfinite(u))
    v = robot.g(0.0) @ u
    assert np.hypot(v[0], v[1]) <= info["v_max"] * (1 + 1e-6)
    assert np.max(np.abs(u)) <= robot.u_max + 1e-6
    # the STL row by hand: b = b0 = 0.5, db/dp = (1, 0), db/dt = -(gamma_inf - gamma_0)/2
    gamma_0, gamma_inf = (0.2 - 10.0) - 0.5, 0.1
    # plus the discrete-time margin: a reach literal at d = 10 m bends by step^2 / (2 (d - step))
    # over a step of at most v_max dt (omega_ref = 0)
    step = info["v_max"] * sc.dt
    margin = step**2 / (2.0 * (10.0 - step)) / sc.dt
    needed = -1.0 * 0.5 + (gamma_inf - gamma_0) / 2.0 + margin  # v_x >= 4.7 m/s
    assert info["stl_slack"] > 0
    assert info["stl_slack"] == pytest.approx(needed - v[0], abs=1e-4)
    # heavy slack weight: the robot makes as much progress as the speed limit allows
    assert v[0] == pytest.approx(1.5 * np.cos(np.pi / 32), abs=1e-3)


def test_impossible_deadline_adaptive_mode_counts_and_relaxes(make_scenario):
    sc = far_goal(make_scenario)
    filt = sg.SafetyFilter.from_scenario(sc, mode="adaptive")
    u, info = filt.nominal(np.array([2.0, 5.0, 0.0]), 0.0)
    assert info["at_risk"] is True  # 10 / (0.9 * 1.5) = 7.4 s > b = 2 s: capped
    assert info["t_star"] == {"phi_1": 2.0}
    assert info["P_c"] == 1  # the infeasible QP incremented the counter
    assert info["ladder"] == 2 and info["stl_slack"] > 0


def test_adaptive_first_infeasibility_rebuilds_with_counter(make_scenario):
    sc = make_scenario(formula="F[0,20](dist(goal) <= 0.2)")
    filt = sg.SafetyFilter.from_scenario(sc, mode="adaptive")
    robot = robot_of(sc)
    state = np.array([2.0, 5.0, 0.0])  # 5 m from the goal
    u, info = filt.nominal(state, 0.0)
    assert info["ladder"] == 0 and info["P_c"] == 0
    assert info["t_star"]["phi_1"] == pytest.approx(5.0 / (0.9 * 1.5))
    # the robot has not moved in 1 s: b = 0.5 - slope * 1 < 0 and the needed speed exceeds 1.5
    u, info = filt.nominal(state, 1.0)
    assert info["ladder"] == 1
    assert info["P_c"] == 1
    assert info["t_star"]["phi_1"] == pytest.approx(1.0 + 5.0 / ((0.9 - 0.025) * 1.5))
    assert info["b"] == pytest.approx(0.5)  # rebuilt at (t, x)
    assert info["stl_slack"] == 0.0
    v = robot.g(0.0) @ u
    # rebuilt STL row by hand: v_x >= -b0 + (gamma_inf - gamma_0) / (t* - t)
    slope = (0.1 - (0.2 - 5.0 - 0.5)) / (5.0 / (0.875 * 1.5))
    assert v[0] >= -0.5 + slope - 1e-6


def test_robot_inside_obstacle_margin_is_emergency(make_scenario):
    sc = make_scenario(obstacles={"static": [{"center": [5.0, 8.0], "radius": 0.3}]})
    filt = sg.SafetyFilter.from_scenario(sc)
    robot = robot_of(sc)
    # 0.05 m from the centre: escaping needs n.v >= k h / (2 d) = 2 * 0.3 / 0.1 = 6 m/s > v_max
    u, info = filt.nominal(np.array([5.05, 8.0, 0.0]), 0.0)
    assert info["ladder"] == 3
    assert np.all(np.isfinite(u))
    assert np.max(np.abs(u)) <= robot.u_max + 1e-6  # wheel bounds stay hard
    assert info["h_obstacles"][0] == pytest.approx(0.05**2 - 0.55**2)
    v = robot.g(0.0) @ u
    assert v[0] > 0  # it does move away from the obstacle
    assert isinstance(info["solver_status"], str) and info["solver_status"]


def test_fast_mover_about_to_hit_is_emergency():
    data = {
        "name": "mover", "dt": 0.05, "horizon": 30.0, "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
        "robot": {"start_place": "start"}, "places": {"start": [2.0, 2.0], "goal": [3.0, 8.0]},
        "formula": "F[0,20](dist(goal) <= 0.2)", "zones": {"default_limit": 1.5},
        # s = 2 t: at t = 0 the person is at (13, 5) running +y at a w = 6 m/s
        "obstacles": {"moving": [{"center": [10.0, 5.0], "amplitude": 3.0, "petals": 1.0, "angular_speed": 2.0,
                                  "phase": 0.0, "radius": 0.3}]},
    }
    with pytest.warns(sg.ScenarioWarning, match="6 m/s"):  # the person outruns the robot
        sc = sg.Scenario.from_dict(data)
    filt = sg.SafetyFilter.from_scenario(sc)
    world = filt.world
    pos, vel, _ = world.obstacles(0.0)
    np.testing.assert_allclose(pos[0], [13.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(vel[0], [0.0, 6.0], atol=1e-12)
    # 0.7 m ahead of it: h = 0.49 - 0.3025 > 0 but staying clear needs v_y >= 6 - 2 h / 1.4 = 5.7 m/s
    u, info = filt.nominal(np.array([13.0, 5.7, 0.0]), 0.0)
    assert info["h_obstacles"][0] > 0
    assert info["ladder"] == 3
    assert np.all(np.isfinite(u))
    v = robot_of(sc).g(0.0) @ u
    assert v[1] > 0  # fleeing in the person's direction


# ------------------------------------------------------------- properties

_PROP = {}
LADDERS = []


def prop_filter():
    if not _PROP:
        station = sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml")
        _PROP["sc"] = station
        _PROP["filt"] = {m: sg.SafetyFilter.from_scenario(station, mode=m) for m in sg.shield.MODES}
        _PROP["robot"] = robot_of(station)
    return _PROP["sc"], _PROP["filt"], _PROP["robot"]


@settings(max_examples=80, deadline=None)
@given(x=st.floats(0.25, 33.75), y=st.floats(0.25, 17.75), theta=st.floats(-np.pi, np.pi),
       t=st.floats(0.0, 60.0), u_ref=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       mode=st.sampled_from(["adaptive", "fixed"]), warm=st.booleans())
def test_output_is_safe_or_emergency(x, y, theta, t, u_ref, mode, warm):
    sc, filters, robot = prop_filter()
    filt = filters[mode]
    filt.reset()
    state = np.array([x, y, theta])
    u_ref = np.array(u_ref) * robot.u_max
    if warm:  # barriers built at t = 0 from this state, evaluated at t
        filt.nominal(state, 0.0)
    u, info = filt(state, t, u_ref)
    assert u.shape == (3,) and np.all(np.isfinite(u))
    assert np.max(np.abs(u)) <= robot.u_max + 1e-6  # wheel bounds hold even in an emergency
    LADDERS.append(info["ladder"])
    if info["ladder"] == 3:
        return
    v = robot.g(theta) @ u
    speed = np.hypot(v[0], v[1])
    assert speed <= info["v_max"] * (1 + 1e-6)
    assert info["v_max"] <= filt.world.speed_limit(state[:2], t)  # never above the zone's limit
    # obstacle CBF rows recomputed from the world (METHOD.md §5.3)
    pos, vel, radii = filt.world.obstacles(t)
    p = state[:2]
    params = sc.filter
    for po, vo, ro in zip(pos, vel, radii):
        d = p - po
        h = d @ d - (sc.robot.body_radius + ro + params.obstacle_margin) ** 2
        lhs = 2 * d @ v[:2] - 2 * d @ vo  # dh/dx g u + dh/dt
        assert lhs >= -params.k_obstacle * h - 1e-6 * (1 + 2 * np.linalg.norm(d))
    if info["ladder"] in (0, 1) and np.isfinite(info["b"]):
        # the STL row holds to tolerance as well
        A, lo = filt.cons.A[filt.cons.stl], filt.cons.lower[filt.cons.stl]
        assert A @ u >= lo - 1e-6


def test_property_run_was_not_vacuous():
    # runs after the property test in file order: most draws must have been checked in full
    if not LADDERS:
        pytest.skip("property test not run")
    assert sum(l < 3 for l in LADDERS) >= 0.5 * len(LADDERS)


# --------------------------------------------------------- input validation


@pytest.fixture
def simple_filter(make_scenario):
    return sg.SafetyFilter.from_scenario(make_scenario())


def test_nan_state_rejected(simple_filter):
    with pytest.raises(ValueError, match="state"):
        simple_filter(np.array([np.nan, 5.0, 0.0]), 0.0, np.zeros(3))


def test_wrong_state_shape_rejected(simple_filter):
    with pytest.raises(ValueError, match="state"):
        simple_filter(np.array([2.0, 5.0]), 0.0, np.zeros(3))


@pytest.mark.parametrize("u_ref", [np.zeros(2), np.zeros((3, 1)), np.array([0.0, np.inf, 0.0])])
def test_bad_u_ref_rejected(simple_filter, u_ref):
    with pytest.raises(ValueError, match="u_ref"):
        simple_filter(np.array([2.0, 5.0, 0.0]), 0.0, u_ref)


def test_time_backwards_rejected_and_reset_allows_restart(simple_filter):
    state = np.array([2.0, 5.0, 0.0])
    simple_filter.nominal(state, 1.0)
    simple_filter.nominal(state, 1.0)  # equal time is fine
    with pytest.raises(ValueError, match=r"t = 0\.5"):
        simple_filter.nominal(state, 0.5)
    simple_filter.reset()
    u, info = simple_filter.nominal(state, 0.0)
    assert np.all(np.isfinite(u))


def test_nan_time_rejected(simple_filter):
    with pytest.raises(ValueError, match=r"\bt\b"):
        simple_filter.nominal(np.array([2.0, 5.0, 0.0]), float("nan"))


def test_bad_mode_rejected(make_scenario):
    with pytest.raises(ValueError, match="mode"):
        sg.SafetyFilter.from_scenario(make_scenario(), mode="sometimes")
