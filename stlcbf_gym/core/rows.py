"""The safety QP's rows and bounds (METHOD.md §5), for N robots at once, in physical units.

Written once: the single robot's :class:`~stlcbf_gym.shield.constraints.ConstraintSet`
is this with N = 1. Every constraint except the wheel bounds acts on the planar velocity
``v = G(theta) u`` (``G`` = first two rows of ``g``, m/s per rad/s), so the top block of
a robot's ``A`` is ``N @ G`` with one unit-free 2-vector per row in ``N``:

=============  =====================================  =========================================
rows           N row                                  bounds (on ``N_row . v``)
=============  =====================================  =========================================
STL (1)        ``db/dp``                              ``>= -k_alpha b - db/dt + mu``
speed (n)      ``[cos 2pi k/n, sin 2pi k/n]``         ``<= v_max cos(pi/n)`` (inscribed polygon)
obstacle (M)   ``(p - p_o) / d``                      ``>= n . v_o - k_o h_o / (2 d)``
wall (4)       ``+-e_x, +-e_y``                       ``>= -k_wall * (distance to wall - L - margin)``
user (5 or 0)  (view, band, personal space: rows in u) :mod:`stlcbf_gym.core.user`'s table
wheel (3)      (rows of the identity on ``u``)        ``-u_max <= u_i <= u_max``
=============  =====================================  =========================================

``mu`` is the STL row's discrete-time margin (see :class:`~stlcbf_gym.shield.SafetyFilter`).
The obstacle row is ``dh_o/dx g u + dh_o/dt >= -k_o h_o`` with
``h_o = |p - p_o|^2 - (L + r_o + margin)^2`` divided by ``2 d``, ``d = max(|p - p_o|,
CENTRE_RADIUS)``, so that it is in m/s like the others (the same half-space). Within
``CENTRE_RADIUS`` (1 mm) of an obstacle's centre, deep inside it, the normal shrinks to
``|p - p_o| / CENTRE_RADIUS`` and vanishes at the centre, where no direction of motion
changes ``h_o`` to first order: the row is then ``0 >= k_o (L + r_o + margin)^2 / 2 mm``,
infeasible (the ladder reports it), and its bounds stay moderate (~300 m/s on the
station; dividing by ``2 |p - p_o|`` would put ~1e11 m/s into the slack rungs' QPs, where
rounding then decided). The emergency rung's slack QP is not invariant to a row's
scale, so within 1 mm of a centre its push out weakens with the normal (on the station,
from 4.6 to 1.5 m/s at 1e-6 m) and at the centre itself, where no direction leaves
faster, it keeps ``u_ref``. The walls
keep the same ``margin`` as the obstacles (``filter.obstacle_margin``; METHOD.md names
no wall rows, this is the package's choice): with the input held over a step the robot
moves along an arc, which bends up to ``v w dt^2 / 2`` past the straight prediction the
rows make, and the margin absorbs it (``scenario.discrete_time_bounds``). Units
of the rows: m/s, wheel rows rad/s. An absent bound is ``NO_BOUND`` = 1e30 (OSQP's
infinity: finite, so bounds need no clipping).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..robot import OmniRobot
from ..shield.active_set import NO_BOUND
from .geometry import CENTRE_RADIUS
from .user import N_ROWS as N_USER_ROWS, UserRows, user_rows


class BatchRows:
    """Preallocated ``A`` (N, m, 3) and hard bounds ``lower, upper`` (N, m) of N robots.

    The layout is the slices ``stl``, ``speed``, ``obstacle``, ``wall``, ``user`` (empty
    without a user) and ``wheel`` over the m rows (``n_planar`` = ``wall.stop`` rows act
    on v). :meth:`update` forms the rows in one compiled pass per robot (no (N, m)
    temporaries).

    Args:
        n: robots. robot: kinematics and wheel bound. n_sides: polygon sides.
        n_obstacles: M. map_bounds: ``(x_low, x_high, y_low, y_high)``, m.
        k_alpha, k_obstacle, k_wall: CBF gains, 1/s. margin: the obstacles' and walls' margin, m.
        user: the guided user's row constants, or None (no user: no user rows).
    """

    def __init__(self, n: int, robot: OmniRobot, n_sides: int, n_obstacles: int,
                 map_bounds: tuple[float, float, float, float], k_alpha: float, k_obstacle: float, k_wall: float,
                 margin: float, user: UserRows | None = None):
        self.robot, self.n = robot, n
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
        self.speed_scale = math.cos(math.pi / n_sides)

        A = np.zeros((self.m, 3))
        A[self.wheel] = np.eye(3)
        lower, upper = np.full(self.m, -NO_BOUND), np.full(self.m, NO_BOUND)
        lower[self.wheel], upper[self.wheel] = -robot.u_max, robot.u_max
        self.A = np.repeat(A[None], n, axis=0)          # (N, m, 3)
        self.lower = np.repeat(lower[None], n, axis=0)  # (N, m)
        self.upper = np.repeat(upper[None], n, axis=0)
        self.h_obstacles = np.zeros((n, n_obstacles))   # (N, M) m^2
        self.h_user = np.zeros((n, self.user.stop - self.user.start))  # (N, 5) m, m^2 (no user: (N, 0))
        # the kernel's constants: the fixed normals (n_planar, 2) of the speed polygon and
        # the walls, G(0)'s planar rows (2, 3), the gains (k_alpha, k_obstacle, -k_wall,
        # speed scale) and the walls' inner bounds (4,) m
        angles = 2.0 * np.pi * np.arange(n_sides) / n_sides
        self._normals = np.zeros((self.n_planar, 2))
        self._normals[self.speed] = np.column_stack([np.cos(angles), np.sin(angles)])
        self._normals[self.wall] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
        self._G0 = np.ascontiguousarray(robot.g0[:2])
        self._gains = np.array([k_alpha, k_obstacle, -k_wall, self.speed_scale])
        L = robot.body_radius
        x0, x1, y0, y1 = map_bounds
        keep = L + margin
        self._walls = np.array([x0 + keep, x1 - keep, y0 + keep, y1 - keep])

    def update(self, robots: np.ndarray | slice, p: np.ndarray, theta: np.ndarray, b: np.ndarray, db_dp: np.ndarray,
               db_dt: np.ndarray, v_max: np.ndarray, obs_pos: np.ndarray, obs_vel: np.ndarray,
               keep_out2: np.ndarray, stl_margin: np.ndarray, user_position: np.ndarray | None = None,
               user_velocity: np.ndarray | None = None) -> None:
        """Fill the rows of the robots ``robots`` (k,) int, or ``slice(None)`` for all, from
        their arrays (leading k; robot ``robots[i]`` gets entry i).

        p (k, 2) m, theta (k,) rad, b (k,) m (+inf: STL row off), db_dp (k, 2),
        db_dt (k,) m/s, v_max (k,) m/s, obs_pos (k, M, 2) m, obs_vel (k, M, 2) m/s,
        keep_out2 (k, M) = (L + r_o + margin)^2 m^2, stl_margin (k,) m/s; with user rows
        the users' user_position (k, 2) m and user_velocity (k, 2) m/s.
        """
        index = np.arange(self.n)[robots] if isinstance(robots, slice) else np.asarray(robots, dtype=np.int64)
        f = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        _fill_rows(index, f(p), f(theta), f(b), f(db_dp), f(db_dt), f(v_max), f(obs_pos), f(obs_vel), f(keep_out2),
                   f(stl_margin), self._normals, self._G0, self._gains, self._walls, self.speed.start, self.speed.stop,
                   self.obstacle.start, self.wall.start, self.A, self.lower, self.upper, self.h_obstacles)
        if self.user_rows is not None:
            k, m_user = len(index), self.user.stop - self.user.start
            A_user, low_user, h_user = np.empty((k, m_user, 3)), np.empty((k, m_user)), np.empty((k, m_user))
            user_rows(self.user_rows, p, theta, user_position, user_velocity, v_max, A_user, low_user, h_user)
            self.A[index, self.user], self.lower[index, self.user], self.h_user[index] = A_user, low_user, h_user

    def violation(self, robots: np.ndarray, u: np.ndarray, rows: slice) -> np.ndarray:
        """Largest violation (k,) (>= 0; NaN where ``A u`` is) of the bounds over ``rows``
        (a contiguous slice) by u (k, 3) of the robots ``robots`` (k,):
        ``max(lower - a u, a u - upper)``. One compiled pass over the rows in place (no
        (k, m, 3) copy)."""
        start, stop, stride = rows.indices(self.m)
        if stride != 1:
            raise ValueError(f"rows must be a contiguous slice, got {rows!r}")
        out = np.empty(len(robots))
        _max_violation(self.A, self.lower, self.upper, np.asarray(robots, dtype=np.int64),
                       np.ascontiguousarray(u, dtype=float), start, stop, out)
        return out


@numba.njit(cache=True, nogil=True)
def _max_violation(A, lower, upper, robots, u, start, stop, out):
    """``out[i]``: robot ``robots[i]``'s largest violation over rows [start, stop) by ``u[i]``
    (see :meth:`BatchRows.violation`)."""
    for i in range(robots.shape[0]):
        out[i] = robot_violation(A, lower, upper, robots[i], u[i, 0], u[i, 1], u[i, 2], start, stop, 0.0)


@numba.njit(cache=True, nogil=True)
def robot_violation(A, lower, upper, r, u0, u1, u2, start, stop, tightening):
    """Robot r's largest violation (>= 0) of rows [start, stop) of ``A, lower, upper``
    (N, m, 3), (N, m), narrowed by ``tightening``, by u = (u0, u1, u2); NaN if any row's
    is, as in ``np.maximum`` (a compiled helper for the shield's kernels too)."""
    worst, nan = 0.0, False
    for j in range(start, stop):
        au = A[r, j, 0] * u0 + A[r, j, 1] * u1 + A[r, j, 2] * u2
        below, above = (lower[r, j] + tightening) - au, au - (upper[r, j] - tightening)
        nan |= (below != below) | (above != above)
        v = below if below > above else above
        worst = v if v > worst else worst
    return np.nan if nan else worst


@numba.njit(cache=True, nogil=True)
def robot_satisfies(A, lower, upper, r, u0, u1, u2, start, stop, tightening):
    """``robot_violation(...) <= 0``, stopping at the first violated (or NaN) row."""
    for j in range(start, stop):
        au = A[r, j, 0] * u0 + A[r, j, 1] * u1 + A[r, j, 2] * u2
        if not ((lower[r, j] + tightening) - au <= 0.0 and au - (upper[r, j] - tightening) <= 0.0):
            return False
    return True

@numba.njit(cache=True, nogil=True)
def _fill_rows(robots, p, theta, b, db_dp, db_dt, v_max, obs_pos, obs_vel, keep_out2, stl_margin, normals, G0,
               gains, walls, speed_start, speed_stop, obstacle_start, wall_start, A, lower, upper, h_obstacles):
    """Rows ``[0, n_planar)`` of robot ``robots[i]`` from entry i of the inputs (see
    :meth:`BatchRows.update`; the STL row, the speed polygon, the obstacles, the walls), by
    the module's table: ``A = N G(theta)`` with ``G(theta) = Rot(theta) G(0)``."""
    k_alpha, k_obstacle, k_wall, speed_scale = gains[0], gains[1], gains[2], gains[3]
    n_obstacles = obs_pos.shape[1]
    G = np.empty((2, 3))
    for i in range(robots.shape[0]):
        r = robots[i]
        _planar_G(theta[i], G0, G)
        _stl_row(A, lower, r, G, b[i], db_dp[i, 0], db_dp[i, 1], db_dt[i], stl_margin[i], k_alpha)
        limit = v_max[i] * speed_scale
        for j in range(speed_start, speed_stop):
            upper[r, j] = limit
            for col in range(3):
                A[r, j, col] = normals[j, 0] * G[0, col] + normals[j, 1] * G[1, col]
        for o in range(n_obstacles):
            # sqrt of the square, not hypot (its overflow guard costs a fifth of the pass;
            # positions are metres), h from the square itself
            dx, dy = p[i, 0] - obs_pos[i, o, 0], p[i, 1] - obs_pos[i, o, 1]
            square = dx * dx + dy * dy
            inv_dist = 1.0 / max(math.sqrt(square), CENTRE_RADIUS)
            n0, n1 = dx * inv_dist, dy * inv_dist
            h = square - keep_out2[i, o]
            h_obstacles[r, o] = h
            j = obstacle_start + o
            lower[r, j] = (n0 * obs_vel[i, o, 0] + n1 * obs_vel[i, o, 1]) - k_obstacle * h * (0.5 * inv_dist)
            for col in range(3):
                A[r, j, col] = n0 * G[0, col] + n1 * G[1, col]
        x, y = p[i, 0], p[i, 1]
        lower[r, wall_start] = k_wall * (x - walls[0])
        lower[r, wall_start + 1] = k_wall * (walls[1] - x)
        lower[r, wall_start + 2] = k_wall * (y - walls[2])
        lower[r, wall_start + 3] = k_wall * (walls[3] - y)
        for j in range(wall_start, wall_start + 4):
            for col in range(3):
                A[r, j, col] = normals[j, 0] * G[0, col] + normals[j, 1] * G[1, col]


@numba.njit(cache=True, nogil=True)
def _fill_stl_rows(robots, theta, b, db_dp, db_dt, stl_margin, G0, k_alpha, A, lower):
    """The STL row alone of robot ``robots[i]`` (k,) from entry i of theta (k,) rad, b
    (k,) m, db_dp (k, 2), db_dt (k,) m/s, stl_margin (k,) m/s (as :meth:`BatchRows.update`
    forms it; G0, k_alpha as its)."""
    G = np.empty((2, 3))
    for i in range(robots.shape[0]):
        _planar_G(theta[i], G0, G)
        _stl_row(A, lower, robots[i], G, b[i], db_dp[i, 0], db_dp[i, 1], db_dt[i], stl_margin[i], k_alpha)


@numba.njit(cache=True, nogil=True, inline="always")
def _planar_G(theta, G0, G):
    """``G = Rot(theta) G(0)`` (2, 3) from G(0)'s planar rows G0 (2, 3)."""
    c, s = math.cos(theta), math.sin(theta)
    for col in range(3):
        G[0, col] = c * G0[0, col] + (-s) * G0[1, col]
        G[1, col] = s * G0[0, col] + c * G0[1, col]


@numba.njit(cache=True, nogil=True, inline="always")
def _stl_row(A, lower, r, G, b, db_dx, db_dy, db_dt, stl_margin, k_alpha):
    """Robot r's STL row (row 0): ``A = db/dp G``, ``lower = -k_alpha b - db/dt + mu``; off
    (normal 0, no bound) where b = +inf (no active task)."""
    if b < np.inf:
        n0, n1 = db_dx, db_dy
        lower[r, 0] = -k_alpha * b - db_dt + stl_margin
    else:
        n0, n1 = 0.0, 0.0
        lower[r, 0] = -NO_BOUND
    for col in range(3):
        A[r, 0, col] = n0 * G[0, col] + n1 * G[1, col]
