"""The safety QP's rows for one robot: :class:`~stlcbf_gym.core.rows.BatchRows` with N = 1
(its module docstring gives the table of rows, their bounds and units)."""
from __future__ import annotations

import numpy as np

from ..core.rows import BatchRows
from ..core.user import UserRows
from ..robot import OmniRobot
from .active_set import NO_BOUND  # "no bound" (OSQP's infinity): finite, so bounds need no clipping

_LAYOUT = ("robot", "k_alpha", "k_obstacle", "k_wall", "margin", "n_sides", "n_obstacles", "stl", "speed", "obstacle",
           "wall", "n_planar", "user_rows", "user", "wheel", "m", "speed_scale")
_ONE = np.zeros(1, dtype=np.int64)  # the one robot's index


class ConstraintSet:
    """Preallocated rows ``A`` (m, 3) and hard bounds ``lower, upper`` (m,) of the QP in
    ``u``, ``h_obstacles`` (M,) m^2 and ``h_user`` (5 or 0,): those of a
    :class:`~stlcbf_gym.core.rows.BatchRows` of one robot (``batch``), seen without the
    batch axis, with its layout (``stl``, ``speed``, ..., ``wheel``, ``m``).

    Args: as :class:`~stlcbf_gym.core.rows.BatchRows`, without n.
    """

    def __init__(self, robot: OmniRobot, n_sides: int, n_obstacles: int, map_bounds: tuple[float, float, float, float],
                 k_alpha: float, k_obstacle: float, k_wall: float, margin: float, user: UserRows | None = None):
        self.batch = rows = BatchRows(1, robot, n_sides, n_obstacles, map_bounds, k_alpha, k_obstacle, k_wall, margin,
                                      user)
        for name in _LAYOUT:
            setattr(self, name, getattr(rows, name))
        self._radius_ref, self._keep_out2 = None, None
        self._bind_views()

    def _bind_views(self) -> None:
        """A, lower, upper, h_obstacles, h_user: the batch's arrays of its one robot."""
        b = self.batch
        self.A, self.lower, self.upper = b.A[0], b.lower[0], b.upper[0]
        self.h_obstacles, self.h_user = b.h_obstacles[0], b.h_user[0]

    def __setstate__(self, state: dict) -> None:
        """A copy's (or an unpickled set's) views are of its own batch, not copies."""
        self.__dict__.update(state)
        self._bind_views()

    def update(self, p: np.ndarray, theta: float, b: float, db_dp: np.ndarray, db_dt: float, v_max: float,
               obs_pos: np.ndarray, obs_vel: np.ndarray, obs_radius: np.ndarray, stl_margin: float = 0.0,
               user_position: np.ndarray | None = None, user_velocity: np.ndarray | None = None) -> None:
        """Fill ``A``, ``lower``, ``upper`` for the robot at (p (2,), theta rad).

        ``b`` = +inf (no active task) disables the STL row; ``stl_margin`` (m/s) raises
        its bound (the discrete-time margin). Obstacle arrays: (M, 2) m, (M, 2) m/s, (M,) m.
        The user (with user rows): position (2,) m and velocity (2,) m/s.
        """
        if obs_radius is not self._radius_ref:  # a new world: (L + r_o + margin)^2 once
            self._radius_ref = obs_radius
            self._keep_out2 = (self.robot.body_radius + obs_radius + self.margin) ** 2
        user = () if self.user_rows is None else (user_position[None], user_velocity[None])
        self.batch.update(_ONE, p[None], np.array([theta]), np.array([b]), db_dp[None], np.array([db_dt]),
                          np.array([v_max]), obs_pos[None], obs_vel[None], self._keep_out2[None],
                          np.array([stl_margin]), *user)

    def violation(self, u: np.ndarray, rows: slice | None = None) -> float:
        """Largest violation (>= 0; NaN where ``A u`` is) of the hard bounds by input u (3,),
        over ``rows`` (a contiguous slice; all rows by default)."""
        return float(self.batch.violation(_ONE, u[None], slice(0, self.m) if rows is None else rows)[0])
