"""Regression (fixed): a missing required scenario key prints the *whole parent
mapping* as the "value" (``field 'formula' = {'name': 'train_station', 'dt': ...,}:
Field required``), a wall of text that hides the point. Expected: the field, that it is
missing, and nothing else of the input."""
import copy

import pytest
import yaml

import stlcbf_gym as sg

BASE = yaml.safe_load((sg.CONFIG_DIR / "train_station.yaml").read_text())


@pytest.mark.parametrize("path", [("formula",), ("zones",)])  # top-level keys: the parent is the whole file
def test_missing_key_message_is_short(path):
    data = copy.deepcopy(BASE)
    node = data
    for k in path[:-1]:
        node = node[k]
    node.pop(path[-1])
    with pytest.raises(sg.ScenarioError) as err:
        sg.Scenario.from_dict(data)
    msg = str(err.value)
    assert f"field '{'.'.join(path)}'" in msg and "required" in msg.lower()
    assert "train_station" not in msg and len(msg) < 200
