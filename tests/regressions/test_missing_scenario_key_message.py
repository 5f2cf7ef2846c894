"""Regression (fixed): a missing required scenario key prints the *whole parent
mapping* as the "value" (``field 'formula' = {'name': 'train_station', 'dt': ...,}:
Field required``), a wall of text that hides the point. Expected: the field, that it is
missing, and nothing else of the input."""
import pytest

from helpers import broken  # noqa: E402  (tests/ is on sys.path: its conftest)


@pytest.mark.parametrize("key", ["formula", "zones"])  # top-level keys: the parent is the whole file
def test_missing_key_message_is_short(key):
    msg = broken(lambda data: data.pop(key))
    assert f"field '{key}' is required but missing" in msg
    assert "train_station" not in msg and len(msg) < 200
