"""Rows and bounds of the safety QP (METHOD.md §5), in physical units.

Every constraint except the wheel bounds acts on the planar velocity
``v = G(theta) u`` (``G`` = first two rows of ``g``, m/s per rad/s), so the top block of
``A`` is ``N @ G`` with one unit-free 2-vector per row in ``N``:

=============  =====================================  =========================================
rows           N row                                  bounds (on ``N_row . v``)
=============  =====================================  =========================================
STL (1)        ``db/dp``                              ``>= -k_alpha b - db/dt + mu``
speed (n)      ``[cos 2pi k/n, sin 2pi k/n]``         ``<= v_max cos(pi/n)`` (inscribed polygon)
obstacle (M)   ``(p - p_o) / |p - p_o|``              ``>= n . v_o - k_o h_o / (2 |p - p_o|)``
wall (4)       ``+-e_x, +-e_y``                       ``>= -k_wall * (distance to wall - L)``
user (5 or 0)  (view, band, personal space: rows in u) :mod:`stlcbf_gym.core.user`'s table
wheel (3)      (rows of the identity on ``u``)        ``-u_max <= u_i <= u_max``
=============  =====================================  =========================================

``mu`` is the STL row's discrete-time margin (see :class:`~stlcbf_gym.shield.SafetyFilter`).
The obstacle row is ``dh_o/dx g u + dh_o/dt >= -k_o h_o`` with
``h_o = |p - p_o|^2 - (L + r_o + margin)^2`` divided by ``2 |p - p_o|`` so that it is in
m/s like the others (the same half-space). Units of the rows: m/s, wheel rows rad/s.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.user import N_ROWS as N_USER_ROWS, UserRows, user_rows
from ..robot import OmniRobot
from .active_set import NO_BOUND  # "no bound" (OSQP's infinity): finite, so bounds need no clipping


class ConstraintSet:
    """Preallocated rows ``A`` (m, 3) and hard bounds ``l, u`` (m,) of the QP in ``u``
    (an absent bound is ``NO_BOUND`` = 1e30, OSQP's infinity).

    Args:
        robot: kinematics and wheel bound. n_sides: polygon sides. n_obstacles: M.
        map_bounds: ``(x_low, x_high, y_low, y_high)``, m.
        k_alpha, k_obstacle, k_wall: CBF gains, 1/s. margin: obstacle margin, m.
        user: the guided user's row constants, or None (no user: no user rows).
    """

    def __init__(self, robot: OmniRobot, n_sides: int, n_obstacles: int, map_bounds: tuple[float, float, float, float],
                 k_alpha: float, k_obstacle: float, k_wall: float, margin: float, user: UserRows | None = None):
        self.robot = robot
        self.k_alpha, self.k_obstacle, self.k_wall, self.margin = k_alpha, k_obstacle, k_wall, margin
        self.n_sides, self.n_obstacles = n_sides, n_obstacles
        self.stl = 0
        self.speed = slice(1, 1 + n_sides)
        self.obstacle = slice(self.speed.stop, self.speed.stop + n_obstacles)
        self.wall = slice(self.obstacle.stop, self.obstacle.stop + 4)
        self.n_planar = self.wall.stop
        self.user_rows = user
        self.user = slice(self.n_planar, self.n_planar + (N_USER_ROWS if user is not None else 0))
        self.wheel = slice(self.user.stop, self.user.stop + 3)
        self.m = self.wheel.stop

        angles = 2.0 * np.pi * np.arange(n_sides) / n_sides
        self.N = np.zeros((self.n_planar, 2))
        self.N[self.speed] = np.column_stack([np.cos(angles), np.sin(angles)])
        self.N[self.wall] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
        self.speed_scale = np.cos(np.pi / n_sides)
        L = robot.body_radius
        x0, x1, y0, y1 = map_bounds
        self._walls = (x0 + L, x1 - L, y0 + L, y1 - L)
        self._radius_ref, self._keep_out2 = None, None

        self.A = np.zeros((self.m, 3))
        self.A[self.wheel] = np.eye(3)
        self.lower = np.full(self.m, -NO_BOUND)
        self.upper = np.full(self.m, NO_BOUND)
        self.lower[self.wheel] = -robot.u_max
        self.upper[self.wheel] = robot.u_max
        self._G0 = robot.g(0.0)[:2]
        self.G = self._G0.copy()
        self.h_obstacles = np.zeros(n_obstacles)
        self.h_user = np.zeros(self.user.stop - self.user.start)

    def update(self, p: np.ndarray, theta: float, b: float, db_dp: np.ndarray, db_dt: float, v_max: float,
               obs_pos: np.ndarray, obs_vel: np.ndarray, obs_radius: np.ndarray, stl_margin: float = 0.0,
               user_position: np.ndarray | None = None, user_velocity: np.ndarray | None = None) -> None:
        """Fill ``A``, ``lower``, ``upper`` for the robot at (p (2,), theta rad).

        ``b`` = +inf (no active task) disables the STL row; ``stl_margin`` (m/s) raises
        its bound (the discrete-time margin). Obstacle arrays: (M, 2) m, (M, 2) m/s, (M,) m.
        The user (with user rows): position (2,) m and velocity (2,) m/s.
        """
        c, s = math.cos(theta), math.sin(theta)
        np.matmul(((c, -s), (s, c)), self._G0, out=self.G)  # G(theta) = Rot(theta) G(0)
        N = self.N
        if b < np.inf:
            N[0] = db_dp
            self.lower[0] = -self.k_alpha * b - db_dt + stl_margin
        else:
            N[0] = 0.0
            self.lower[0] = -NO_BOUND
        self.upper[self.speed] = v_max * self.speed_scale
        if self.n_obstacles:
            if obs_radius is not self._radius_ref:  # a new world: (L + r_o + margin)^2 once
                self._radius_ref = obs_radius
                self._keep_out2 = (self.robot.body_radius + obs_radius + self.margin) ** 2
            d = p - obs_pos
            dist = np.hypot(d[:, 0], d[:, 1])
            if dist.min() < 1e-12:
                # At an obstacle's centre the normal is undefined: any unit vector will
                # do (d = 1e-12 e_x: n = e_x); the row is then infeasible (h < 0) and the
                # ladder reports it.
                d[dist < 1e-12] = (1e-12, 0.0)
                dist = np.maximum(dist, 1e-12)
            n = N[self.obstacle]
            np.divide(d, dist[:, None], out=n)
            h = self.h_obstacles
            np.subtract(dist * dist, self._keep_out2, out=h)
            closing = n[:, 0] * obs_vel[:, 0] + n[:, 1] * obs_vel[:, 1]  # n . v_o, m/s
            self.lower[self.obstacle] = closing - self.k_obstacle * h / (2.0 * dist)
        x, y = float(p[0]), float(p[1])
        x_low, x_high, y_low, y_high = self._walls
        k = -self.k_wall
        self.lower[self.wall] = (k * (x - x_low), k * (x_high - x), k * (y - y_low), k * (y_high - y))
        np.matmul(N, self.G, out=self.A[: self.n_planar])
        if self.user_rows is not None:
            user_rows(self.user_rows, p[None], np.array([theta]), user_position[None], user_velocity[None],
                      np.array([v_max]), self.A[None, self.user], self.lower[None, self.user], self.h_user[None])

    def violation(self, u: np.ndarray, rows: slice | None = None) -> float:
        """Largest violation (>= 0) of the hard bounds by input u (3,), over ``rows``."""
        rows = rows if rows is not None else slice(0, self.m)
        Au = self.A[rows] @ u
        return max(0.0, float(np.max(np.maximum(self.lower[rows] - Au, Au - self.upper[rows]))))
