"""Bad input: every bad case raises an error that names the field or
argument, the value and what is allowed; nothing surfaces from numpy, OSQP or YAML.

``tests/test_scenario.py`` already covers: negative limits, reversed window, unknown
place, unknown keys, goal in an obstacle / outside the map, P_i/P_r out of range (inside
values), 2-point polygon, short horizon, empty file, YAML syntax line, missing file.
``tests/test_filter.py`` covers NaN state, wrong state/u_ref shape, time backwards, NaN
time. This file adds the rest; the bugs found have regression tests in ``tests/regressions/``.
"""
import copy
import os

import numpy as np
import pytest
import yaml

import stlcbf_gym as sg
from stlcbf_gym import OmniRobot, SafetyFilter, World
from stlcbf_gym.scenario import ObstaclesSpec, ZonesSpec, discrete_time_bounds

from helpers import BASE, broken, set_path  # noqa: E402  (the scenario-mutation helpers)


# ------------------------------------------------------------------ scenario


@pytest.mark.parametrize("key", ["formula", "zones", "dt", "places"])
def test_missing_top_level_key(key):
    msg = broken(lambda d: d.pop(key))
    assert f"field '{key}'" in msg and "required" in msg.lower()


@pytest.mark.parametrize("path,value,allowed", [
    (("dt",), "fast", "valid number"),
    (("horizon",), None, "valid number"),
    (("places",), [1, 2], "dictionary"),
    (("robot", "u_max"), "lots", "valid number"),
    (("map", "x"), "wide", ""),
    (("obstacles", "static"), {"center": [1, 1]}, "list"),
])
def test_wrong_types(path, value, allowed):
    msg = broken(lambda d: set_path(d, path, value))
    assert f"field '{'.'.join(path)}" in msg and repr(value)[:10] in msg and allowed in msg


@pytest.mark.parametrize("path,value", [
    (("dt",), 0.0), (("dt",), -0.01),
    (("obstacles", "static", 0, "radius"), 0.0), (("obstacles", "moving", 1, "radius"), -0.3),
    (("zones", "crowd", "radius"), -1.0), (("zones", "crowd", "limit"), 0.0), (("zones", "default_limit"), 0.0),
    (("robot", "u_max"), 0.0), (("robot", "wheel_radius"), -0.02), (("robot", "body_radius"), 0.0),
    (("filter", "b0"), 0.0), (("filter", "k_alpha"), -1.0),
])
def test_zero_or_negative(path, value):
    msg = broken(lambda d: set_path(d, path, value))
    field = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")  # static[0].radius
    assert f"field '{field}' = {value!r}" in msg and "greater than 0" in msg


def test_zero_eps_in_formula():
    msg = broken(lambda d: d.__setitem__("formula", "F[0,60](dist(home_pose) <= 0)"))
    assert "field 'formula'" in msg and "eps" in msg and "> 0" in msg


@pytest.mark.parametrize("field,value", [("P_i", 1.0), ("P_i", 0.49), ("P_r", 0.2), ("P_r", -0.01)])
def test_percentages_at_the_open_boundaries(field, value):
    msg = broken(lambda d: d["filter"].__setitem__(field, value))
    assert f"field 'filter.{field}' = {value}" in msg


def test_percentages_at_the_closed_boundary_are_allowed():
    data = copy.deepcopy(BASE)
    data["filter"].update(P_i=0.5, P_c_floor=0.5)
    assert sg.Scenario.from_dict(data).filter.P_i == 0.5


def test_yaml_python_tags_are_not_executed(tmp_path):
    """safe_load only: a python/object tag is an error, and its code never runs."""
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.yaml"
    path.write_text(f"name: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(sg.ScenarioError) as err:
        sg.load_scenario(path)
    assert "line 1" in str(err.value)
    assert not marker.exists()


def test_a_place_named_on_gets_the_yaml_boolean_hint(tmp_path):
    """PyYAML (YAML 1.1) reads a bare ``on:`` key as True; the message says to quote it."""
    text = yaml.safe_dump(BASE).replace("places:\n", "places:\n  on: [1.0, 1.0]\n", 1)
    path = tmp_path / "on.yaml"
    path.write_text(text)
    with pytest.raises(sg.ScenarioError, match=r"field 'places' has key True: .*quote the name"):
        sg.load_scenario(path)
    path.write_text(text.replace("  on:", "  'on':"))
    assert sg.load_scenario(path).place("on").tolist() == [1.0, 1.0]  # quoted: a real place


def test_formula_text_is_never_evaluated(tmp_path):
    marker = tmp_path / "pwned"
    msg = broken(lambda d: d.__setitem__("formula", f"__import__('os').system('touch {marker}')"))
    assert "field 'formula'" in msg and "position 0" in msg
    assert not marker.exists()


@pytest.mark.parametrize("text,position,words", [
    ("F[0,60]((dist(home_pose) <= 0.2)", 32, "')'"),                   # unbalanced
    ("F[0,60](dist(home_pose) <= 0.2))", 31, ""),                      # extra ')'
    ("F[0,60](dist(home_pose) == 0.2)", 24, "comparison"),            # unknown operator
    ("X[0,60](dist(home_pose) <= 0.2)", 0, "unknown temporal operator"),  # the token X starts at 0
    ("F[0,](dist(home_pose) <= 0.2)", 4, "number"),                    # bad interval
    ("F[0,60](F[0,1](dist(home_pose) <= 0.2))", 8, "F nested inside F"),  # outside the fragment
    ("   ", 0, "empty"),                                               # empty
])
def test_formula_errors_in_a_scenario_give_the_position(text, position, words):
    msg = broken(lambda d: d.__setitem__("formula", text))
    assert "field 'formula'" in msg and f"position {position}" in msg and words in msg


# --------------------------------------------------- dt against the CBF margins (§4)


def test_station_dt_limit_from_hand_computation(station):
    """Station people: a w^2 (1 + k^2) = 1.2*0.25^2*5, 1.0*0.2^2*10, 1.2*0.3^2*5 -> 0.54 m/s^2;
    near people the robot runs at <= 1.05 m/s turning <= 1 rad/s: drift (0.54 + 1.05) / 2 =
    0.795 m/s^2. At a wall the robot's own arc: the corridor (3 m/s) keeps 1 m off the
    south wall, beyond reach (0.2 + 2 * 0.05 + 3 dt) while dt < 0.7 / 3 = 0.2333 s, so there
    the default 1.5 m/s applies, turning 1 rad/s: 0.75 m/s^2, below the people's; drift
    0.795 dt^2 would fit in 0.05 m up to sqrt(0.1 / 1.59) = 0.2508 s. From 0.2333 s on the
    corridor counts: 3 / 2 = 1.5 m/s^2 fits only up to sqrt(0.05 / 1.5) = 0.1826 s. So dt
    must stay below 0.2333 s; the gains allow dt <= 1/2 s."""
    b = discrete_time_bounds(station)
    assert b["obstacle_accel"] == pytest.approx(0.54)
    assert b["robot_speed"] == 1.05 and b["robot_turn"] == 1.0
    assert b["step_error"] == pytest.approx(0.795 * 0.01**2)
    assert b["dt_max"] == pytest.approx(0.7 / 3, rel=1e-9)


def test_a_fast_zone_at_a_wall_sets_the_wall_drift(station):
    """The corridor moved onto the south wall (y from 0.1 m): a robot there runs at 3 m/s
    turning 1 rad/s, an arc's drift of 3 / 2 = 1.5 m/s^2 dt^2, which fits in 0.05 m for
    dt <= sqrt(0.05 / 1.5) = 0.1826 s (no person in it: obstacle_accel 0)."""
    corridor = station.zones.regions[0].model_copy(update={"polygon": [(8.0, 0.1), (32.0, 0.1), (32.0, 4.0), (8.0, 4.0)]})
    at_wall = station.model_copy(update={"zones": station.zones.model_copy(update={"regions": [corridor]})})
    b = discrete_time_bounds(at_wall)
    assert b["obstacle_accel"] == 0.0 and b["robot_speed"] == 3.0
    assert b["dt_max"] == pytest.approx(np.sqrt(0.05 / 1.5), rel=1e-9)


@pytest.mark.parametrize("dt,ok", [(0.01, True), (0.1, True), (0.23, True), (0.24, False), (0.5, False)])
def test_dt_too_large_for_margins_is_rejected(dt, ok):
    data = copy.deepcopy(BASE)
    data["dt"] = dt
    if ok:
        assert sg.Scenario.from_dict(data).dt == dt
        return
    msg = broken(lambda d: d.__setitem__("dt", dt))
    assert f"field 'dt' = {dt} s" in msg and "filter.obstacle_margin" in msg and "dt <= 0.2333 s" in msg


def test_raising_the_margin_admits_the_larger_dt():
    data = copy.deepcopy(BASE)
    data["dt"] = 0.5
    data["filter"]["obstacle_margin"] = 0.4  # the corridor reaches the walls' band: >= 1.5 * 0.25 = 0.375 m
    assert sg.Scenario.from_dict(data).dt == 0.5


@pytest.mark.parametrize("gain", ["k_alpha", "k_obstacle", "k_wall"])
def test_gain_times_dt_above_one_is_rejected(gain):
    msg = broken(lambda d: d["filter"].__setitem__(gain, 150.0))  # 150 * 0.01 = 1.5 > 1
    assert "field 'dt' = 0.01 s" in msg and f"filter.{gain}" in msg and "dt <= 0.006666 s" in msg


def test_random_placement_uses_its_bounds():
    data = copy.deepcopy(BASE)
    data["obstacles"] = {"placement": "random", "random": {"region": {"x": [2, 32], "y": [2, 16]},
                                                           "amplitude": [0.8, 1.5], "angular_speed": [0.1, 0.3],
                                                           "petals": [2, 3, 4]}}
    with pytest.warns(sg.ScenarioWarning, match="1.8 m/s"):  # 1.5 * 0.3 * 4: faster than the robot near people
        sc = sg.Scenario.from_dict(data)
    assert discrete_time_bounds(sc)["obstacle_accel"] == pytest.approx(1.5 * 0.3**2 * 17)


# ------------------------------------------------------------------- actions


@pytest.fixture(params=[False, True], ids=["bare", "shielded"])
def env(request):
    e = sg.StationEnv(sg.CONFIG_DIR / "train_station.yaml")
    e = sg.ShieldWrapper(e, timing=False) if request.param else e
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action", [[np.inf, 0, 0], [0, -np.inf, 0], [0, 0, np.nan]])
def test_non_finite_action(env, action):
    with pytest.raises(ValueError, match=r"action must be .*finite.*got .*(inf|nan)"):
        env.step(np.array(action))


@pytest.mark.parametrize("action", [np.zeros(2), np.zeros((3, 1)), np.zeros(4), np.float32(0.5), None])
def test_wrong_action_shape(env, action):
    with pytest.raises(ValueError, match=r"(?s)action must .*shape \(3,\).*got"):
        env.step(action)


def test_out_of_bounds_action_is_clipped_under_the_shield():
    """Documented: actions outside [-1, 1] are clipped, shielded or not."""
    runs = []
    for action in ([7.0, -3.0, 2.0], [1.0, -1.0, 1.0]):
        e = sg.ShieldWrapper(sg.StationEnv(sg.CONFIG_DIR / "train_station.yaml"), timing=False)
        e.reset(seed=0)
        states = []
        for _ in range(50):
            e.step(np.array(action))
            states.append(e.unwrapped.state.copy())
        runs.append(np.array(states))
    np.testing.assert_array_equal(runs[0], runs[1])


# ------------------------------------------------------- standalone filter


@pytest.fixture
def filt():
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec(static=[{"center": (5, 5), "radius": 0.3}]))
    return SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world,
                        map_bounds=(0, 10, 0, 10), dt=0.01)


@pytest.mark.parametrize("state", [[np.inf, 5.0, 0.0], [1.0, 5.0, -np.inf], [[1.0, 5.0, 0.0]]])
def test_bad_state(filt, state):
    with pytest.raises(ValueError, match=r"state must be a finite array of shape \(3,\).*got"):
        filt(np.array(state), 0.0, np.zeros(3))


@pytest.mark.parametrize("t", [np.inf, -np.inf])
def test_infinite_time(filt, t):
    with pytest.raises(ValueError, match=r"t must be a finite time in s, got -?inf"):
        filt(np.array([1.0, 5.0, 0.0]), t, np.zeros(3))


def test_time_backwards_names_both_times(filt):
    filt(np.array([1.0, 5.0, 0.0]), 2.0, np.zeros(3))
    with pytest.raises(ValueError, match=r"t = 1\.99 s after t = 2\.0 s.*reset\(\)"):
        filt(np.array([1.0, 5.0, 0.0]), 1.99, np.zeros(3))


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan")])
def test_bad_filter_dt(dt):
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
    with pytest.raises(ValueError, match=r"dt must be > 0 s, got"):
        SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world, (0, 10, 0, 10), dt)


def test_bad_formula_text_in_filter_gives_position():
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
    with pytest.raises(ValueError, match="position 25"):
        SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2", {"goal": (8.0, 5.0)}, world, (0, 10, 0, 10), 0.01)


def test_reset_with_other_world_size():
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec(static=[{"center": (5, 5), "radius": 0.3}]))
    f = SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world, (0, 10, 0, 10), 0.01)
    with pytest.raises(ValueError, match="0 obstacles.*set up for 1"):
        f.reset(world=World(ZonesSpec(default_limit=1.5), ObstaclesSpec()))


def test_no_stray_files_from_bad_input(tmp_path):
    """Loading bad scenarios writes nothing next to them (no partial caches)."""
    path = tmp_path / "bad.yaml"
    path.write_text("dt: [\n")
    with pytest.raises(sg.ScenarioError):
        sg.load_scenario(path)
    assert os.listdir(tmp_path) == ["bad.yaml"]


@pytest.mark.parametrize("path, hint", [
    (("filter", "stall_escap"), "did you mean 'stall_escape'?"),          # a typo in a section
    (("zonez",), "did you mean 'zones'?"),                                  # at the top level
    (("obstacles", "static", 0, "radiu"), "did you mean 'radius'?"),       # inside a list item
    (("robot", "zzzz"), "(allowed: "),                                      # nothing close: the section's keys
])
def test_an_unknown_key_names_the_closest_allowed_one(path, hint):
    message = broken(lambda d: set_path(d, path, 1))
    assert hint in message
    if hint == "(allowed: ":  # the list is the robot section's own fields, exactly
        listed = message.split("(allowed: ")[1].split(")")[0].split(", ")
        assert set(listed) == set(sg.Scenario.model_fields["robot"].annotation.model_fields)


def test_the_dt_rules_hints_pass_when_followed(station):
    """The limits the message gives pass when used: dt_max itself (the corridor starts to
    count at 0.7 / 3 s, so just below it), and the margin it asks for even where raising
    the margin brings the corridor (moved to y >= 0.85 m) within reach of the wall."""
    b = discrete_time_bounds(station)
    assert sg.Scenario.model_validate(station.model_dump() | {"dt": b["dt_max"]}).dt == b["dt_max"]  # re-validated
    data = copy.deepcopy(BASE)
    data["dt"], data["filter"]["obstacle_margin"] = 0.2, 0.02
    data["zones"]["regions"][0]["polygon"] = [[8.0, 0.85], [32.0, 0.85], [32.0, 4.0], [8.0, 4.0]]
    msg = broken(lambda d: d.update(data))
    need = float(msg.split("'filter.obstacle_margin' to >= ")[1].split(" m")[0])
    data["filter"]["obstacle_margin"] = need
    assert sg.Scenario.from_dict(data).filter.obstacle_margin == need
    dt_max = float(msg.split("use dt <= ")[1].split(" s")[0])
    data["dt"], data["filter"]["obstacle_margin"] = dt_max, 0.02
    assert sg.Scenario.from_dict(data).dt == dt_max


def test_a_zero_margin_admits_no_dt():
    """The arc of a turning robot bends at every dt: with margin 0 no dt passes, and the
    message says so rather than 'use dt <= 0'."""
    msg = broken(lambda d: d["filter"].__setitem__("obstacle_margin", 0.0))
    assert "no dt passes with this margin" in msg and "dt <= 0 s" not in msg
    assert "'filter.obstacle_margin' to >= " in msg


def test_a_margin_wider_than_the_map_is_named_as_such():
    """With the walls' keep-out (L + margin) past half the map, the places' interval came
    out inverted ('x in [100.2, -66.2]'): the margin is named instead. The station's map is
    34 m x 18 m, so the margin must be < 18 / 2 - 0.2 = 8.8 m."""
    msg = broken(lambda d: d["filter"].__setitem__("obstacle_margin", 100.0))
    assert "'filter.obstacle_margin' = 100.0 m leaves no room in the map (34 m x 18 m)" in msg
    assert "must be < 8.8 m" in msg and "lies outside" not in msg
    msg = broken(lambda d: d["robot"].__setitem__("body_radius", 9.5))  # the body alone is too wide
    assert "field 'robot.body_radius' = 9.5 m leaves no room in the map (34 m x 18 m)" in msg and "< 9 m" in msg


def test_an_obstacle_wholly_outside_the_map_is_refused():
    """The station's map is [0, 34] x [0, 18]: a pillar at (100, 10) (a typo for (10, 10))
    could never meet the robot; one whose disc reaches into the map is kept."""
    msg = broken(lambda d: d["obstacles"]["static"][0].update(center=[100.0, 10.0]))
    assert "field 'obstacles.static[0]'" in msg and "lies wholly outside the map x in [0, 34]" in msg
    assert "(66 m from it)" in msg
    data = copy.deepcopy(BASE)
    data["obstacles"]["static"][0].update(center=[34.2, 10.0])  # radius >= 0.25 m: it reaches 0.2 m in
    sg.Scenario.from_dict(data)


# ------------------------------------------------ rows that can hold nowhere

# the station's slowest zone is the crowd's, 1.05 m/s; its 32-gon's inscribed radius:
SLOWEST_POLYGON = 1.05 * np.cos(np.pi / 32)  # m/s
NARROW_SPAN = 18.0 - 2 * (0.2 + 0.05)  # m: the map's y side less body radius and margin at both walls


@pytest.mark.parametrize("tightening", [SLOWEST_POLYGON, 10.0, 250.0])
def test_a_tightening_that_empties_the_slowest_speed_polygon_is_refused(tightening):
    msg = broken(lambda d: set_path(d, ("filter", "tightening"), tightening))
    assert f"field 'filter.tightening' = {tightening}" in msg and f"{SLOWEST_POLYGON:.4g} m/s" in msg


def test_a_tightening_just_inside_the_slowest_speed_polygon_is_accepted():
    data = copy.deepcopy(BASE)
    data["filter"]["tightening"] = 0.999 * SLOWEST_POLYGON
    sg.Scenario.from_dict(data)


def test_a_wall_gain_too_small_for_the_tightening_is_refused_and_its_hint_passes():
    tightening = 1e-3
    limit = 2 * tightening / NARROW_SPAN  # 1/s: k_wall * span must exceed 2 * tightening (by hand)
    msg = broken(lambda d: d["filter"].update(tightening=tightening, k_wall=0.999 * limit))
    assert "field 'filter.k_wall'" in msg and "field 'filter.tightening' = 0.001" in msg
    hint = float(msg.split("use k_wall > ")[1].split()[0])
    assert limit <= hint <= 1.001 * limit
    data = copy.deepcopy(BASE)
    data["filter"].update(tightening=tightening, k_wall=1.001 * hint)
    sg.Scenario.from_dict(data)


@pytest.mark.parametrize("path,value,allowed", [
    (("filter", "feasibility_tol"), 1e300, "less than or equal to 0.001"),
    (("filter", "feasibility_tol"), 0.01, "less than or equal to 0.001"),
    (("filter", "feasibility_tol"), 1e-12, "greater than or equal to 0.000000001"),
    (("filter", "polygon_sides"), 10**7, "less than or equal to 1024"),
])
def test_tolerances_and_sides_beyond_their_range(path, value, allowed):
    msg = broken(lambda d: set_path(d, path, value))
    assert f"field '{'.'.join(path)}' = {value!r}" in msg and allowed in msg


def test_standalone_filter_checks_its_tightening():
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
    with pytest.raises(ValueError, match=r"field 'params\.tightening' = 2\.0 must be below the slowest zone's speed "
                                         r"polygon, 1\.493 m/s"):
        SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world, (0, 10, 0, 10), 0.01,
                     sg.scenario.FilterSpec(tightening=2.0))
