"""Regression: YAML 1.1 reads ``horizon: 1:00`` as the base-60 number 60 and ``010`` as
the octal number 8, silently; YAML 1.2 and people read them otherwise. Both are now
refused with the key, the line and what the number would have read as; quoted, they
stay text."""
import pytest

import stlcbf_gym as sg
from stlcbf_gym.rl import ConfigError, load_train_config

STATION = (sg.CONFIG_DIR / "train_station.yaml").read_text()


def station_with(tmp_path, old: str, new: str):
    assert old in STATION
    path = tmp_path / "s.yaml"
    path.write_text(STATION.replace(old, new))
    return path


@pytest.mark.parametrize("old,new,message", [
    ("horizon: 60.0 ", "horizon: 1:00 ", r"line 12, column 10: key 'horizon': 1:00 is a YAML 1\.1 base-60 number "
                                         r"\(it reads as 60\)"),
    ("horizon: 60.0 ", "horizon: 1:00.0 ", r"line 12, column 10: key 'horizon': 1:00\.0 is a YAML 1\.1 base-60 number "
                                           r"\(it reads as 60\.0\)"),
    ("polygon_sides: 32", "polygon_sides: 040",
     r"key 'polygon_sides': 040 is a YAML 1\.1 octal number \(it reads as 32\)"),
    ("[8.0, 1.0], [32.0, 1.0]", "[8.0, 1.0], [32, 1:00]", r"line 36, column 34: 1:00 is a YAML 1\.1 base-60 number"),
])
def test_numbers_yaml_1_1_misreads_are_refused_by_key_and_line(tmp_path, old, new, message):
    with pytest.raises(sg.ScenarioError, match=message):
        sg.load_scenario(station_with(tmp_path, old, new))


def test_quoted_they_are_text(tmp_path):
    path = station_with(tmp_path, "- name: corridor", "- name: '12:30'")
    assert sg.load_scenario(path).zones.regions[0].name == "12:30"
    with pytest.raises(sg.ScenarioError, match=r"key 'name': 12:30 is a YAML 1\.1 base-60 number \(it reads as 750\)"):
        sg.load_scenario(station_with(tmp_path, "- name: corridor", "- name: 12:30"))


def test_the_training_config_refuses_them_too(tmp_path):
    text = (sg.CONFIG_DIR / "ppo.yaml").read_text()
    assert "seed: 0\n" in text
    path = tmp_path / "ppo.yaml"
    path.write_text(text.replace("seed: 0\n", "seed: 017\n"))
    with pytest.raises(ConfigError, match=r"key 'seed': 017 is a YAML 1\.1 octal number \(it reads as 15\)"):
        load_train_config(path)
