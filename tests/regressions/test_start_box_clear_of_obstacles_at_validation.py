"""Regression: the start-versus-obstacle check looked at the start place only, not at
the box of half-width ``robot.start_perturbation`` that reset() draws the start from,
so a scenario validated although some of its starts were inside an obstacle."""
import copy
import math

import pytest
import yaml

import stlcbf_gym as sg

STATION = yaml.safe_load((sg.CONFIG_DIR / "train_station.yaml").read_text())
START = STATION["places"]["charge_pose"]  # [11, 6]
L = STATION["robot"]["body_radius"]       # 0.2 m


def station(perturbation, static=(), moving=()):
    data = copy.deepcopy(STATION)
    data["robot"]["start_perturbation"] = perturbation
    data["obstacles"] = {"placement": "fixed", "static": list(static), "moving": list(moving)}
    return data


def refusal(data):
    with pytest.raises(sg.ScenarioError) as err:
        sg.Scenario.from_dict(data)
    return str(err.value)


def test_the_issue_example_is_refused_with_the_field_and_the_clearance():
    # The box's nearest point to the centre [11, 6.55] is [11, 6.3]: 0.25 m away, so the
    # worst start has clearance 0.25 - 0.3 (radius) - 0.2 (body) = -0.25 m.
    msg = refusal(station(0.3, static=[{"center": [11.0, 6.55], "radius": 0.3}]))
    assert "robot.start_perturbation" in msg and "obstacles.static[0]" in msg
    assert "clearance -0.25 m" in msg


def test_the_box_is_checked_exactly_at_its_corner():
    # Diagonally off the start, the nearest point of the box is its corner [11.3, 6.3].
    h, r = 0.3, 0.3
    for gap, valid in ((r + L - 0.01, False), (r + L + 0.01, True)):
        off = h + gap / math.sqrt(2.0)
        data = station(h, static=[{"center": [START[0] + off, START[1] + off], "radius": r}])
        if valid:
            sg.Scenario.from_dict(data)
        else:
            assert "clearance -0.01 m" in refusal(data)


def test_a_person_whose_path_reaches_the_box_is_refused():
    # Centre 1.65 m east of the start, amplitude 1 m: its path comes to 0.65 m from the
    # start place (clear by 0.15 m), but to 0.35 m from the box's edge x = 11.3
    # (clearance 0.35 - 0.3 - 0.2 = -0.15 m).
    person = {"center": [START[0] + 1.65, START[1]], "amplitude": 1.0, "petals": 2,
              "angular_speed": 0.2, "phase": 0.0, "radius": 0.3}
    sg.Scenario.from_dict(station(0.0, moving=[person]))
    msg = refusal(station(0.3, moving=[person]))
    assert "obstacles.moving[0]" in msg and "robot.start_perturbation" in msg and "clearance -0.15 m" in msg
