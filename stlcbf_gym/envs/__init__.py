"""The Gymnasium environment and its registration."""
from .station import StationEnv

__all__ = ["StationEnv"]
