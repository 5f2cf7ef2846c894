"""stlcbf_gym: a train-station navigation environment with an adaptive CBF-STL safety filter.

Importing the package registers the Gymnasium ids ``stlcbf_gym/TrainStation-v0``,
``stlcbf_gym/TrainStationRandom-v0`` (the randomised station of the RL work),
``stlcbf_gym/Example1-v0``, ``stlcbf_gym/Example2-v0`` and the guided station with its
traveller, ``stlcbf_gym/TrainStationGuided-v0`` and ``stlcbf_gym/TrainStationGuidedRandom-v0``
(METHOD.md §11), each with a vector entry point
(``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", shield=...)``).
"""
from importlib import resources
from pathlib import Path

import gymnasium as gym

from . import numba_cache

numba_cache.refresh()  # before any kernel is defined: the cache folder of these sources

from .envs import StationEnv  # noqa: E402
from .robot import OmniRobot  # noqa: E402
from .scenario import Scenario, ScenarioError, ScenarioWarning, load_scenario  # noqa: E402
from .shield import SafetyFilter  # noqa: E402
from .world import World  # noqa: E402
from .wrappers import ShieldWrapper  # noqa: E402


def _config_dir() -> Path:
    """The folder of the shipped scenario and training files: the installed package
    ``stlcbf_gym.configs`` (pip unpacks wheels, so a folder on disk), which an editable
    install maps to the checkout's ``configs/``; a checkout put on ``sys.path`` without
    installing has no such package, and its ``configs/`` is used directly."""
    try:
        return Path(str(resources.files(f"{__name__}.configs")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "configs"


#: The shipped scenario and training files (:func:`_config_dir`).
CONFIG_DIR = _config_dir()

ENV_IDS = {
    "stlcbf_gym/TrainStation-v0": "train_station.yaml",
    "stlcbf_gym/TrainStationRandom-v0": "train_station_random.yaml",
    "stlcbf_gym/Example1-v0": "example1.yaml",
    "stlcbf_gym/Example2-v0": "example2.yaml",
    "stlcbf_gym/TrainStationGuided-v0": "train_station_guided.yaml",
    "stlcbf_gym/TrainStationGuidedRandom-v0": "train_station_guided_random.yaml",
}
for _env_id, _file in ENV_IDS.items():
    if _env_id not in gym.registry:
        # ``config=`` in gym.make overrides the default scenario file; the env ends
        # itself at the scenario's horizon, so no TimeLimit wrapper is added.
        gym.register(id=_env_id, entry_point="stlcbf_gym.envs:StationEnv",
                     vector_entry_point="stlcbf_gym.envs.vector:StationVectorEnv",
                     kwargs={"config": str(CONFIG_DIR / _file)})

__all__ = ["CONFIG_DIR", "ENV_IDS", "OmniRobot", "SafetyFilter", "Scenario", "ScenarioError", "ScenarioWarning",
           "ShieldWrapper", "StationEnv", "World", "load_scenario"]
