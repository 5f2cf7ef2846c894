"""Regression: a scenario's ``name`` is part of ``agents/evaluate.py``'s default ``--out``
(``results/<name>_<controller>_<mode>``), and any string was accepted, so
``name: /somewhere/x`` or ``name: ../../x`` wrote outside ``results/``. Now the name must
be one safe file-name component (``stlcbf_gym.names.NAME_RULE``), checked on load."""
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, ScenarioError, load_scenario
from stlcbf_gym.names import MAX_NAME_LENGTH

from helpers import minimal_dict  # noqa: E402  (tests/ is on sys.path)


def _load(tmp_path, name):
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(minimal_dict(name=name)))
    return load_scenario(path)


@pytest.mark.parametrize("name", [
    "/somewhere/x", "../../x", "a/b", "a\\b", ".", "..", "", "a\0b", "a\nb", "tab\there", "esc\x1b[31m",
    "x" * (MAX_NAME_LENGTH + 1), "caf\u00e9",
])
def test_unsafe_scenario_names_are_refused_by_name(tmp_path, name):
    with pytest.raises(ScenarioError, match=r"field 'name' = .*must be one safe file-name component.*"
                                            rf"1 to {MAX_NAME_LENGTH} characters"):
        _load(tmp_path, name)


def test_safe_names_and_the_shipped_scenarios_pass(tmp_path):
    for name in ["x" * MAX_NAME_LENGTH, "train_station-2.v1", "..x"]:
        assert _load(tmp_path, name).name == name
    shipped = [p for p in CONFIG_DIR.glob("*.yaml") if "formula" in yaml.safe_load(p.read_text())]
    assert len(shipped) >= 4
    for path in shipped:
        assert load_scenario(path).name == yaml.safe_load(path.read_text())["name"]
