"""Small shared fixtures for the robot / world / barrier / filter / scenario tests."""
import signal

import numpy as np
import pytest
from helpers import minimal_dict

import stlcbf_gym as sg

# A suite started in the background of a non-interactive shell (`make test &`) inherits
# SIGINT ignored, and so would every process it starts: the Ctrl-C tests need it delivered.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def make_scenario():
    """Factory: ``make_scenario(**top_level_overrides) -> Scenario``."""

    def _make(**overrides):
        return sg.Scenario.from_dict(minimal_dict(**overrides))

    return _make


@pytest.fixture(scope="session")
def station():
    """The shipped train-station scenario."""
    return sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
