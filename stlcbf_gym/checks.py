"""Argument checks shared by the env and the filter: clear errors that name the argument,
what it must be, and the value given (never numpy's own conversion message)."""
from __future__ import annotations

import math

import numpy as np


def finite_vector(value, name: str, length: int, meaning: str) -> np.ndarray:
    """``value`` as a float array of shape (length,), or ValueError naming ``name``.

    Real numbers only: strings, booleans and complex numbers are refused (numpy would
    convert ``"1"`` silently and drop an imaginary part with only a warning).
    """
    try:
        raw = np.asarray(value)
        arr = raw.astype(float, copy=False) if raw.dtype.kind in "iuf" else None
        ok = arr is not None and arr.shape == (length,) and all(map(math.isfinite, arr.tolist()))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite array of shape ({length},) of real numbers ({meaning}), got {value!r}")
    return arr


def finite_float(value, name: str, meaning: str, positive: bool = False) -> float:
    """``value`` as a finite float (``> 0`` if ``positive``), or ValueError naming ``name``."""
    try:
        number = float(value)
        ok = math.isfinite(number) and not isinstance(value, (str, bytes)) and (number > 0 or not positive)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be {meaning}, got {value!r}")
    return number
