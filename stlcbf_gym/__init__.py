"""stlcbf_gym: a train-station navigation environment with an adaptive CBF-STL safety filter.

Importing the package registers the Gymnasium ids ``stlcbf_gym/TrainStation-v0``,
``stlcbf_gym/Example1-v0`` and ``stlcbf_gym/Example2-v0``.
"""
from pathlib import Path

from .robot import OmniRobot
from .scenario import Scenario, ScenarioError, load_scenario
from .shield import SafetyFilter
from .world import World

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

__all__ = ["CONFIG_DIR", "OmniRobot", "SafetyFilter", "Scenario", "ScenarioError", "World", "load_scenario"]
