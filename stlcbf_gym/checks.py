"""Argument checks shared by the env and the filter: clear errors that name the argument,
what it must be, and the value given (never numpy's own conversion message)."""
from __future__ import annotations

import math

import numpy as np


def finite_vector(value, name: str, length: int, meaning: str) -> np.ndarray:
    """``value`` as a float array of shape (length,), or ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
        ok = arr.shape == (length,) and math.isfinite(arr @ arr)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite array of shape ({length},) ({meaning}), got {value!r}")
    return arr


def finite_float(value, name: str, meaning: str) -> float:
    """``value`` as a finite float, or ValueError naming ``name``."""
    try:
        number = float(value)
        ok = math.isfinite(number) and not isinstance(value, (str, bytes))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be {meaning}, got {value!r}")
    return number
