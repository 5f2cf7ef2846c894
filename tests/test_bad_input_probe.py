"""Bad input found by an adversarial probe, each refused by name.

Every case here got past validation before, or failed deep inside numpy, pydantic,
YAML or OSQP. The NaN/inf ones let NaN reach the robot unshielded (they have a
regression test too: ``tests/regressions/test_nan_and_inf_in_scenarios.py``).
"""
import copy
import math

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym import OmniRobot, SafetyFilter, World
from stlcbf_gym.scenario import FilterSpec, ObstaclesSpec, ZonesSpec
from stlcbf_gym.stl import STLParseError, parse
from stlcbf_gym.stl.parser import MAX_DEPTH

from helpers import BASE, broken  # noqa: E402  (the scenario-mutation helper)


# ------------------------------------------------------------------ scenario values
@pytest.mark.parametrize("where,value", [
    (("robot", "u_max"), 1e6), (("map", "x"), [0.0, 2e6]),
])
def test_values_that_overflow_the_arithmetic(where, value):
    def mutate(d):
        d[where[0]][where[1]] = value
    msg = broken(mutate)
    named = f"field '{where[0]}.{where[1]}'" in msg or (f"field '{where[0]}'" in msg and f"field '{where[1]}'" in msg)
    assert named and repr(value)[:6] in msg and ("100000" in msg or "1e+06" in msg)


@pytest.mark.parametrize("horizon,dt", [(1e300, 0.01), (60.0, 1e-300), (2e6, 0.01)])
def test_episodes_of_more_than_1e8_steps(horizon, dt):
    msg = broken(lambda d: d.update(horizon=horizon, dt=dt))
    assert "'horizon'" in msg and "'dt'" in msg and "at most 1e+08" in msg


def test_start_perturbation_that_leaves_the_map():
    msg = broken(lambda d: d["robot"].__setitem__("start_perturbation", 100.0))
    assert "field 'robot.start_perturbation' = 100.0" in msg and "outside the map" in msg


def test_closed_polygon_ring_is_opened():
    data = copy.deepcopy(BASE)
    ring = data["zones"]["regions"][0]["polygon"]
    data["zones"]["regions"][0]["polygon"] = ring + [ring[0]]
    sc = sg.Scenario.from_dict(data)
    assert [list(p) for p in sc.zones.regions[0].polygon] == ring
    env = sg.StationEnv(sc)  # the zone geometry divided by the closing edge's zero length
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(3))
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("polygon,problem", [
    ([[8, 1], [8, 1], [32, 1], [32, 4]], "same point"),
    ([[0, 0], [1, 1], [2, 2]], "no area"),
    ([[0, 0], [2, 2], [2, 0], [0, 2]], "crosses itself: edges 0 and 2 meet"),  # a bow tie (its area is 0 too)
    ([[0, 0], [4, 0], [4, 4], [1, -1], [0, 4]], "crosses itself"),  # an edge across another, area > 0
    ([[0, 0], [4, 0], [2, 0], [2, 3]], "crosses itself"),  # an edge back along another
])
def test_degenerate_polygons(polygon, problem):
    msg = broken(lambda d: d["zones"]["regions"][0].__setitem__("polygon", polygon))
    assert "field 'zones.regions[0]'" in msg and "field 'polygon'" in msg and problem in msg


def test_a_concave_polygon_is_a_zone():
    data = copy.deepcopy(BASE)
    data["zones"]["regions"][0]["polygon"] = [[8, 1], [32, 1], [32, 4], [20, 2], [8, 4]]
    assert len(sg.Scenario.from_dict(data).zones.regions[0].polygon) == 5


def random_obstacles(d, region=None):
    d["obstacles"] = {"placement": "random", "random": {"region": region or {"x": [2, 30], "y": [2, 16]}}}


@pytest.mark.parametrize("mutate, words", [
    (lambda d: random_obstacles(d, {"x": [50, 60], "y": [2, 16]}), "field 'obstacles.random.region' = x [50.0, 60.0]"),
    (lambda d: random_obstacles(d, {"x": [-5, 10], "y": [2, 16]}), "must lie inside the map x [0.0, 34.0]"),
    (lambda d: d["obstacles"].__setitem__("random", {"region": {"x": [2, 30], "y": [2, 16]}}),
     "field 'obstacles.random' is for 'obstacles.placement: random'"),
    (lambda d: (random_obstacles(d), d["obstacles"].__setitem__("static", [{"center": [5, 5], "radius": 0.3}])),
     "fields 'obstacles.static' and 'obstacles.moving' are for 'obstacles.placement: fixed'"),
])
def test_obstacle_settings_that_would_be_ignored_or_lie_outside(mutate, words):
    assert words in broken(mutate)


# ------------------------------------------------------------------ files
def write(tmp_path, text: bytes | str, name="s.yaml"):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def test_duplicate_key_is_refused_with_its_line(tmp_path):
    original = (sg.CONFIG_DIR / "train_station.yaml").read_text()
    text = original.rstrip("\n") + "\ndt: 0.02\n"
    line = original.rstrip("\n").count("\n") + 2  # the appended key's line, 1-based
    with pytest.raises(sg.ScenarioError, match=rf"line {line}, column 1: duplicate key 'dt'"):
        sg.load_scenario(write(tmp_path, text))


def test_an_unreadable_file_names_the_file(tmp_path, monkeypatch):
    """Injected (chmod 0 does not stop root, who runs CI): the read fails as without permission."""
    path = write(tmp_path, "name: x\n")

    def refuse(self):
        raise PermissionError(13, "Permission denied", str(self))
    monkeypatch.setattr(type(path), "read_bytes", refuse)
    with pytest.raises(sg.ScenarioError, match=r"s\.yaml' cannot be read: Permission denied"):
        sg.load_scenario(path)


def test_non_utf8_file_names_the_file(tmp_path):
    path = write(tmp_path, b"name: caf\xe9\n")
    with pytest.raises(sg.ScenarioError, match=r"s\.yaml' is not UTF-8 text \(byte 9"):
        sg.load_scenario(path)


@pytest.mark.parametrize("bad", [None, 5, ["a.yaml"]])
def test_path_of_the_wrong_type(bad):
    with pytest.raises(sg.ScenarioError, match=r"scenario file must be a path \(str or os.PathLike\), got"):
        sg.load_scenario(bad)


def test_a_folder_is_not_a_scenario(tmp_path):
    with pytest.raises(sg.ScenarioError, match="is not a regular file"):
        sg.load_scenario(tmp_path)


def test_yaml_nested_too_deeply(tmp_path):
    path = write(tmp_path, "a: " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(sg.ScenarioError, match="nested too deeply"):
        sg.load_scenario(path)


def test_alias_bomb_gives_a_short_message(tmp_path):
    levels = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    levels += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]  # 9^9 leaves
    path = write(tmp_path, "\n".join(levels) + "\n")
    with pytest.raises(sg.ScenarioError) as err:
        sg.load_scenario(path)
    assert len(str(err.value)) < 5000 and "a8" in str(err.value)


# ------------------------------------------------------------------ formulas
@pytest.mark.parametrize("text,position", [
    ("(" * 300 + "true" + ")" * 300, MAX_DEPTH),  # the (MAX_DEPTH+1)-th "(" is at index MAX_DEPTH
    ("!" * 400 + "true", MAX_DEPTH),
    (" U[0,1] ".join(["true"] * 2000), 12 * MAX_DEPTH + 5),  # U nests rightwards; the k-th "U" is at 12k + 5
])
def test_formula_nested_too_deeply(text, position):
    with pytest.raises(STLParseError, match=f"nests deeper than {MAX_DEPTH} levels") as err:
        parse(text, fragment=False)
    assert err.value.position == position


def test_formula_just_within_the_depth_limit():
    assert parse("(" * (MAX_DEPTH - 1) + "true" + ")" * (MAX_DEPTH - 1), fragment=False) is not None


# ------------------------------------------------------------------ env and arrays
def test_step_before_reset_on_a_bare_env():
    env = sg.StationEnv(sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml"))
    with pytest.raises(RuntimeError, match=r"step\(\) was called before reset\(\)"):
        env.step(np.zeros(3))


@pytest.mark.parametrize("action", [["1", "0", "0"], [1 + 1j, 0, 0], [True, False, True]])
def test_actions_that_are_not_real_numbers(action):
    env = sg.StationEnv(sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be a finite array of shape \(3,\) of real numbers"):
        env.step(action)


def test_huge_finite_action_is_clipped_not_called_infinite():
    """|a| > 1.3e154 overflowed the sum of squares that checked finiteness."""
    env = sg.StationEnv(sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml"))
    env.reset(seed=0)
    np.testing.assert_array_equal(env.action_to_wheels(np.array([1e200, 0.0, 0.0])),
                                  env.action_to_wheels(np.array([1.0, 0.0, 0.0])))


# ------------------------------------------------------------------ the standalone filter
WORLD = World(ZonesSpec(default_limit=1.5), ObstaclesSpec())
ARGS = dict(robot=OmniRobot(), formula="F[0,10](dist(goal) <= 0.2)", places={"goal": (8.0, 5.0)}, world=WORLD,
            map_bounds=(0, 10, 0, 10), dt=0.01)


@pytest.mark.parametrize("change,error,message", [
    ({"Q": np.diag([np.inf, 1.0, 1.0])}, ValueError, r"Q must be a symmetric positive definite .* got .*inf"),
    ({"Q": "eye"}, ValueError, r"Q must be .* got 'eye'"),
    ({"dt": "0.01"}, ValueError, r"dt must be > 0 s, got '0.01'"),
    ({"dt": None}, ValueError, r"dt must be > 0 s, got None"),
    ({"dt": math.inf}, ValueError, r"dt must be > 0 s, got inf"),
    ({"formula": 5}, TypeError, r"formula must be STL text or a parsed Formula, got int 5"),
    ({"world": None}, TypeError, r"world must be a World, got NoneType"),
    ({"robot": None}, TypeError, r"robot must be a OmniRobot, got NoneType"),
    ({"params": {"k_alpha": 1.0}}, TypeError, r"params must be a FilterSpec, got dict"),
    ({"places": None}, TypeError, r"places must be a dict name -> \(x, y\) in m, got NoneType"),
    ({"formula": "F[0,10](dist(goal) <= 0)"}, ValueError, r"tolerance eps .* must be > 0 m"),
    # a step the scenario loader refuses: 2 1/s * 0.6 s > 1; a 0.3 s arc at 1.5 m/s and
    # 1 rad/s bends 1.5 * 0.3^2 / 2 = 0.0675 m, past the 0.05 m margin (and 2 rad/s twice that)
    ({"dt": 0.6}, ValueError, r"'dt' = 0\.6 s is too large for field 'params\.k_obstacle' = 2\.0 1/s.*dt <= 0\.4999 s"),
    ({"dt": 0.3}, ValueError, r"drift 0\.0675 m .* raise 'params\.obstacle_margin' to >= 0\.06751 m"),
    ({"dt": 0.2, "turn_rate": 2.0}, ValueError, r"drift 0\.06 m .*turn rate 2 rad/s"),
    ({"turn_rate": 0.0}, ValueError, r"turn_rate must be > 0 rad/s, got 0\.0"),
    # the scenario loader's place rule: within the map less L + obstacle_margin = 0.25 m
    ({"places": {"goal": (80.0, 5.0)}}, ValueError, r"'places\.goal' = \[80\.0, 5\.0\] lies outside the map x in "
                                                    r"\[0\.25, 9\.75\]"),
    ({"params": FilterSpec(obstacle_margin=6.0)}, ValueError, r"'params\.obstacle_margin' = 6\.0 m leaves no room "
                                                            r"in the map \(10 m x 10 m\).*must be < 4\.8 m"),
])
def test_filter_constructor_arguments(change, error, message):
    with pytest.raises(error, match=message):
        SafetyFilter(**{**ARGS, **change})


@pytest.mark.parametrize("field,value", [("u_max", 0.0), ("wheel_radius", "a"), ("body_radius", math.nan)])
def test_robot_parameters(field, value):
    with pytest.raises(ValueError, match=f"{field} must be a finite number > 0"):
        OmniRobot(**{field: value})


@pytest.mark.parametrize("state, u, dt, message", [
    ([0.0, 0.0, 0.0], [math.nan, 0.0, 0.0], 0.01, r"u must be a finite array of shape \(3,\)"),
    ([0.0, 0.0], [0.0, 0.0, 0.0], 0.01, r"state must be a finite array of shape \(3,\)"),
    ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], -0.01, r"dt must be a finite step > 0 s, got -0\.01"),  # it integrated backwards
])
def test_robot_step_arguments(state, u, dt, message):
    with pytest.raises(ValueError, match=message):
        OmniRobot().step(np.array(state), np.array(u), dt)


def test_filter_refuses_a_reference_beyond_its_limit_and_takes_one_within():
    shield = SafetyFilter(**ARGS, params=FilterSpec())
    state = np.array([1.0, 5.0, 0.0])
    with pytest.raises(ValueError, match=r"u_ref must lie within \+-1000 u_max"):
        shield(state, 0.0, np.array([1e100, 0.0, 0.0]))
    u, info = shield(state, 0.0, np.array([1e5, 0.0, 0.0]))  # 500 u_max: projected, bounded
    assert np.all(np.abs(u) <= shield.robot.u_max * (1 + 1e-6)) and np.all(np.isfinite(u))


@pytest.mark.parametrize("call, words", [
    (lambda r: r.twist(np.zeros(3), [1.0, 2.0, 3.0]), "theta must be one heading in rad"),
    (lambda r: r.twist(0.0, [1.0, 2.0]), "u must have shape (3,)"),
    (lambda r: r.wheel_speeds(0.0, "abc"), "twist must be 3 numbers"),
    (lambda r: r.wheel_speeds(True, [0.0, 0.0, 0.0]), "theta must be one heading"),
])
def test_robot_maps_name_bad_arguments(call, words):
    with pytest.raises(ValueError) as err:
        call(OmniRobot())
    assert words in str(err.value)


def test_a_numpy_scalar_heading_is_a_heading():
    robot = OmniRobot()
    np.testing.assert_array_equal(robot.twist(np.array(0.3), [1.0, 2.0, 3.0]), robot.twist(0.3, [1.0, 2.0, 3.0]))
