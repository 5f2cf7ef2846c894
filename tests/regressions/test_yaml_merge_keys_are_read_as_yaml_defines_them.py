"""Regression: YAML merge keys (``<<: *anchor``) were refused ("could not determine a
constructor for the tag 'tag:yaml.org,2002:merge'"), though they are plain safe YAML.

They now merge by the YAML rules, with keys compared by value (SafeLoader's own merge
compares them by the identity of their text: ``<<: [*a, *b]`` kept a's ``x`` but b's
``xx``); a key given twice in one mapping is still refused, and nested merges stay
small (a merge bomb loads at once).
"""
import time

import pytest

import stlcbf_gym as sg
from stlcbf_gym.config_files import read_yaml_mapping

STATION = (sg.CONFIG_DIR / "train_station.yaml").read_text()
PEOPLE = """  moving:                                     # people (rhodonea curves)
    - {center: [15.5, 11.5], amplitude: 1.2, petals: 2, angular_speed: 0.25, phase: 0.0, radius: 0.3}
    - {center: [22.0, 6.5], amplitude: 1.0, petals: 3, angular_speed: 0.2, phase: 1.0, radius: 0.3}
    - {center: [27.0, 12.5], amplitude: 1.2, petals: 2, angular_speed: -0.3, phase: 2.0, radius: 0.3}
"""
# the same three people, their shared fields merged from anchors: an own key overrides a
# merged one, and of two merged mappings the first listed wins (petals 2, not 3)
MERGED = """  moving:
    - &person {center: [15.5, 11.5], amplitude: 1.2, petals: 2, angular_speed: 0.25, phase: 0.0, radius: 0.3}
    - &walker {<<: *person, center: [22.0, 6.5], amplitude: 1.0, petals: 3, angular_speed: 0.2, phase: 1.0}
    - {<<: [*person, *walker], center: [27.0, 12.5], angular_speed: -0.3, phase: 2.0}
"""


def test_merge_keys_give_the_same_scenario_as_the_keys_written_out(tmp_path):
    assert PEOPLE in STATION
    path = tmp_path / "merged.yaml"
    path.write_text(STATION.replace(PEOPLE, MERGED))
    merged = sg.load_scenario(path)
    assert merged == sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml")
    assert [m.petals for m in merged.obstacles.moving] == [2, 3, 2]


def read(tmp_path, text: str) -> dict:
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return read_yaml_mapping(path, "file", ValueError)


def test_the_first_merged_mapping_wins_whatever_the_key_length(tmp_path):
    data = read(tmp_path, "a: &a {x: 1, long_key: 1}\nb: &b {x: 2, long_key: 2}\nc: {<<: [*a, *b]}\n")
    assert data["c"] == {"x": 1, "long_key": 1}


def test_an_own_key_overrides_a_merged_one_even_through_an_alias(tmp_path):
    data = read(tmp_path, "a: &a {<<: {k: 1, kk: 1}, k: 2, kk: 2}\nb: {<<: *a}\n")
    assert data["a"] == data["b"] == {"k": 2, "kk": 2}


def test_a_key_given_twice_in_one_mapping_is_still_refused(tmp_path):
    for text, where in (("a: &a {x: 1, x: 2}\nb: {<<: *a}\n", "line 1, column 14: duplicate key 'x'"),
                        ("a: &a {x: 1}\nb: {<<: *a, <<: *a}\n", "line 2, column 13: duplicate key '<<'")):
        with pytest.raises(ValueError, match=where):
            read(tmp_path, text)


def test_nested_merges_stay_small(tmp_path):
    """12 levels, each merging its predecessor 9 times: 9^12 pairs if merged naively."""
    levels = ["a0: &a0 {k0: 0, k1: 1, k2: 2, k3: 3}"]
    levels += [f"a{i}: &a{i} {{<<: [" + ", ".join([f"*a{i - 1}"] * 9) + f"], j{i}: {i}}}" for i in range(1, 13)]
    tic = time.perf_counter()
    data = read(tmp_path, "\n".join(levels) + "\n")
    assert time.perf_counter() - tic < 5.0
    assert data["a12"] == {"k0": 0, "k1": 1, "k2": 2, "k3": 3, **{f"j{i}": i for i in range(1, 13)}}
