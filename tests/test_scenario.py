"""Scenario validation: every bad value raises ScenarioError naming the field."""
import copy
import warnings

import numpy as np
import pytest
import yaml
from helpers import BASE, broken

import stlcbf_gym as sg


def test_shipped_station_is_valid(station):
    assert len(station.tasks) == 4
    assert station.place("platform_1").tolist() == [29.0, 8.0]
    assert sg.Scenario.from_dict(copy.deepcopy(BASE)).places == station.places


def test_negative_speed_limit():
    msg = broken(lambda d: d["zones"].__setitem__("default_limit", -1.0))
    assert "zones.default_limit" in msg and "-1" in msg


def test_negative_region_limit():
    msg = broken(lambda d: d["zones"]["regions"][0].__setitem__("limit", -3.0))
    assert "zones.regions[0].limit" in msg


def test_negative_threshold_is_parse_error():
    msg = broken(lambda d: d.__setitem__("formula", "F[0,10](dist(home_pose) <= -1)"))
    assert "formula" in msg and "position" in msg and "threshold" in msg


def test_reversed_window():
    msg = broken(lambda d: d.__setitem__("formula", "F[5,2](dist(home_pose) <= 0.2)"))
    assert "formula" in msg and "[5,2]" in msg


def test_unknown_place_in_formula():
    msg = broken(lambda d: d.__setitem__("formula", "F[0,10](dist(nowhere) <= 0.2)"))
    assert "formula" in msg and "nowhere" in msg


def test_unknown_key():
    msg = broken(lambda d: d["filter"].__setitem__("k_alhpa", 1.0))
    assert "filter.k_alhpa" in msg
    msg = broken(lambda d: d.__setitem__("colour", "red"))
    assert "colour" in msg


def test_goal_inside_obstacle():
    msg = broken(lambda d: d["obstacles"]["static"].append({"center": [4.1, 10.0], "radius": 0.3}))
    assert "obstacles.static[3]" in msg and "home_pose" in msg


def test_goal_on_mover_path():
    msg = broken(lambda d: d["obstacles"]["moving"][0].__setitem__("center", [4.0, 11.0]))
    assert "obstacles.moving[0]" in msg and "home_pose" in msg


@pytest.mark.parametrize("field,value", [("P_i", 1.2), ("P_r", 0.3), ("P_r", 0.0), ("P_i", 0.3)])
def test_percentages_out_of_range(field, value):
    msg = broken(lambda d: d["filter"].__setitem__(field, value))
    assert f"filter.{field}" in msg and str(value) in msg


def test_polygon_with_two_points():
    msg = broken(lambda d: d["zones"]["regions"][0].__setitem__("polygon", [[0.0, 0.0], [1.0, 1.0]]))
    assert "zones.regions[0].polygon" in msg


def test_start_place_unknown():
    msg = broken(lambda d: d["robot"].__setitem__("start_place", "cafe"))
    assert "robot.start_place" in msg


def test_horizon_too_short():
    msg = broken(lambda d: d.__setitem__("horizon", 30.0))
    assert "horizon" in msg


def test_place_outside_map():
    msg = broken(lambda d: d["places"].__setitem__("corridor", [40.0, 2.5]))
    assert "places.corridor" in msg


def test_random_placement_needs_bounds():
    msg = broken(lambda d: d["obstacles"].__setitem__("placement", "random"))
    assert "obstacles.random" in msg


def test_top_level_not_a_mapping():
    with pytest.raises(sg.ScenarioError, match="mapping"):
        sg.Scenario.from_dict([1, 2, 3])


@pytest.mark.parametrize("text", ["", "# nothing here\n   \n"])  # empty, or comments only
def test_empty_file(tmp_path, text):
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    with pytest.raises(sg.ScenarioError, match="empty"):
        sg.load_scenario(path)


def test_yaml_syntax_error_reports_line(tmp_path):
    text = (sg.CONFIG_DIR / "train_station.yaml").read_text().splitlines()
    line = next(i for i, s in enumerate(text) if s.startswith("horizon:"))
    text[line] = "horizon: [60.0"  # unclosed flow sequence
    path = tmp_path / "bad.yaml"
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(sg.ScenarioError) as err:
        sg.load_scenario(path)
    msg = str(err.value)
    assert "YAML syntax error" in msg and "line" in msg
    lineno = int(msg.split("line ")[1].split(",")[0])
    assert line + 1 <= lineno <= line + 3  # at or just after the broken line


def test_yaml_tab_error_line(tmp_path):
    path = tmp_path / "tab.yaml"
    path.write_text("name: x\ndt: 0.01\nmap:\n\tx: [0, 1]\n")
    with pytest.raises(sg.ScenarioError, match="line 4"):
        sg.load_scenario(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(sg.ScenarioError) as err:
        sg.load_scenario(path)
    assert "nope.yaml" in str(err.value) and "does not exist" in str(err.value)


def test_load_roundtrip(tmp_path):
    path = tmp_path / "copy.yaml"
    path.write_text(yaml.safe_dump(BASE))
    assert sg.load_scenario(path).formula == BASE["formula"]


def test_zero_tolerance_is_rejected_with_the_field_named():
    data = yaml.safe_load((sg.CONFIG_DIR / "example1.yaml").read_text())
    data["formula"] = "F[0,10](dist(goal) <= 0)"
    with pytest.raises(sg.ScenarioError, match=r"field 'formula'.*eps.*> 0"):
        sg.Scenario.from_dict(data)


def test_a_place_in_the_walls_margin_is_outside():
    """The walls keep L + filter.obstacle_margin = 0.25 m: a place 0.22 m from the south
    wall could only be reached by crossing that band (review)."""
    msg = broken(lambda d: d["places"].__setitem__("corridor", [20.0, 0.22]))
    assert "field 'places.corridor' = [20.0, 0.22] lies outside the map" in msg and "y in [0.25," in msg


@pytest.mark.filterwarnings("ignore::stlcbf_gym.ScenarioWarning")  # the last case walks at 1.2 m/s
def test_a_roses_top_speed_is_its_velocitys_largest_norm():
    """fastest_person's |a w| max(1, k) against the largest norm of the rose's velocity
    by central differences of its positions (the definition, not the closed form)."""
    import numpy as np

    from stlcbf_gym.core.geometry import rose
    for a, k, w in [(1.2, 2.0, 0.25), (1.0, 3.0, -0.2), (0.8, 0.5, 0.3), (1.5, 1.0, 0.8)]:
        d = copy.deepcopy(BASE)
        d["obstacles"]["moving"] = [dict(d["obstacles"]["moving"][0], amplitude=a, petals=k, angular_speed=w)]
        speed, field, _ = sg.scenario.fastest_person(sg.Scenario.from_dict(d))
        t, h = np.linspace(0.0, 4.0 * np.pi / abs(w), 400_001), 1e-5
        ahead, behind = (rose(0j, a, a * w, k, w, 0.0, t + s)[0] for s in (h, -h))
        assert field == "obstacles.moving[0]"
        assert speed == pytest.approx(np.abs(ahead - behind).max() / (2 * h), rel=1e-6)


def test_a_person_faster_than_the_robot_near_people_is_warned_of():
    """Mover 1 of the station (a = 1 m, k = 3) at w = 0.5 rad/s walks at up to 1.5 m/s;
    near people the robot's limit is the crowd's 1.05 m/s, and in its worst direction
    the 32-gon reaches 1.05 cos(pi / 32) = 1.0449 m/s."""
    d = copy.deepcopy(BASE)
    d["obstacles"]["moving"][1]["angular_speed"] = 0.5
    with pytest.warns(sg.ScenarioWarning) as record:
        sg.Scenario.from_dict(d)
    message = str(record[0].message)
    assert "obstacles.moving[1]" in message and "1.5 m/s" in message and "1.04 m/s" in message
    d["obstacles"]["moving"][1]["angular_speed"] = 0.34  # 1.02 m/s: slower than 1.0449
    with warnings.catch_warnings():
        warnings.simplefilter("error", sg.ScenarioWarning)
        sg.Scenario.from_dict(d)


def test_the_warning_names_the_users_line_however_the_scenario_is_built(tmp_path):
    """The warning points at the code that built the scenario (from a dict, a file, an env,
    gym.make), not into this package, pydantic or gymnasium."""
    import gymnasium as gym
    d = copy.deepcopy(BASE)
    d["obstacles"]["moving"][1]["angular_speed"] = 0.5
    (tmp_path / "fast.yaml").write_text(yaml.safe_dump(d))
    builders = [lambda: sg.Scenario.from_dict(copy.deepcopy(d)), lambda: sg.load_scenario(tmp_path / "fast.yaml"),
                lambda: sg.StationEnv(copy.deepcopy(d)),
                lambda: gym.make("stlcbf_gym/TrainStation-v0", config=copy.deepcopy(d))]
    for build in builders:
        with pytest.warns(sg.ScenarioWarning) as record:
            build()
        assert [w.filename for w in record] == [__file__] * len(record)


def test_a_crowd_too_small_to_reach_a_robot_touching_the_person_does_not_count():
    """A 0.1 m crowd at 0.6 m/s does not reach a robot touching a person (0.2 + 0.3 +
    0.05 = 0.55 m from its centre), where the limit is the default's 1.5 m/s: a 0.9 m/s
    person is slower than 1.5 cos(pi / 32) = 1.4928 m/s; a 0.6 m crowd reaches it."""
    d = copy.deepcopy(BASE)
    d["obstacles"]["moving"][1]["angular_speed"] = 0.3
    d["zones"]["crowd"] = {"radius": 0.1, "limit": 0.6}
    with warnings.catch_warnings():
        warnings.simplefilter("error", sg.ScenarioWarning)
        scenario = sg.Scenario.from_dict(copy.deepcopy(d))
    from stlcbf_gym.core.world import BatchWorld
    world = BatchWorld(scenario, 1)
    centre = world.obstacles(np.zeros(1))[0][0, 4]  # mover 1 (the three static obstacles first)
    assert world.speed_limit((centre + [0.55, 0.0])[None], np.zeros(1))[0] == 1.5
    d["zones"]["crowd"] = {"radius": 0.6, "limit": 0.6}
    with pytest.warns(sg.ScenarioWarning, match="0.597 m/s"):
        sg.Scenario.from_dict(d)


def test_a_random_placements_fastest_person_is_its_bounds():
    """amplitude.high * max |angular_speed| * max(1, max petals): 1.2 * 0.25 * 3 = 0.9 m/s
    on the randomised station; raising the angular speed's bound to 0.3 gives 1.08 m/s,
    above 1.0449."""
    d = yaml.safe_load((sg.CONFIG_DIR / "train_station_random.yaml").read_text())
    assert sg.scenario.fastest_person(sg.Scenario.from_dict(copy.deepcopy(d))) == (pytest.approx(0.9),
                                                                                 "obstacles.random", 0.3)
    d["obstacles"]["random"]["angular_speed"] = [0.15, 0.3]
    d["dt"] = 0.01  # the faster people's acceleration needs a shorter step for the margins
    with pytest.warns(sg.ScenarioWarning, match="obstacles.random"):
        sg.Scenario.from_dict(d)


@pytest.mark.parametrize("name", ["train_station.yaml", "train_station_random.yaml", "example1.yaml",
                                  "example2.yaml", "train_station_guided.yaml", "train_station_guided_random.yaml"])
def test_the_shipped_scenarios_have_no_person_faster_than_the_robot(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", sg.ScenarioWarning)
        sg.load_scenario(sg.CONFIG_DIR / name)
