"""Trajectory metrics shared by the evaluation, the RL reward and the env: one definition each.

* :func:`jerk`: the jerk magnitude of positions sampled every ``dt``, the third finite
  difference over ``dt^3``: with ``v_k = (p_{k+1} - p_k) / dt``, ``a_k = (v_{k+1} - v_k) / dt``
  and ``j_k = (a_{k+1} - a_k) / dt``, ``|j_k|`` needs the four positions ``p_k .. p_{k+3}``.
  It grows as ``1/dt^2`` for a step change of velocity: compare runs at one ``dt`` only.
* :func:`disc_gaps`: the gap between the robot's disc and obstacle discs (centre distance
  minus both radii), negative where they overlap; the centre distance is ``np.hypot`` of
  the offsets, as the batched world (:mod:`stlcbf_gym.core.world`) forms it, so that both
  give the same floats.
"""
from __future__ import annotations

import numpy as np


def jerk(positions: np.ndarray, dt: float) -> np.ndarray:
    """Jerk magnitudes (..., K - 3) m/s^3 of positions (..., K, 2) m sampled every ``dt`` s.

    Entry ``k`` uses positions ``k .. k + 3`` (no padding: fewer than 4 give an empty array).

    Raises:
        ValueError: ``dt`` is not > 0, or the positions are not (..., K, 2).
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    positions = np.asarray(positions, dtype=float)
    if positions.ndim < 2 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape (..., K, 2), got {positions.shape}")
    return np.linalg.norm(np.diff(positions, n=3, axis=-2) / dt**3, axis=-1)


def disc_gaps(position: np.ndarray, centres: np.ndarray, radii: np.ndarray, body_radius: float) -> np.ndarray:
    """Gaps (..., M) m between the robot's disc (centre ``position`` (..., 2) m, radius
    ``body_radius`` m) and M discs (``centres`` (..., M, 2) m, ``radii`` (..., M) m): centre
    distance minus both radii, < 0 where the discs overlap."""
    offset = np.asarray(centres, dtype=float) - np.asarray(position, dtype=float)[..., None, :]
    return np.hypot(offset[..., 0], offset[..., 1]) - radii - body_radius
