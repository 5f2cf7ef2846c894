"""The safety QP's rows and bounds for N robots at once (METHOD.md §5).

The batched twin of :class:`~stlcbf_gym.shield.constraints.ConstraintSet`, row for row
and float for float (its docstring gives the table of rows): STL (1), speed polygon
(n), obstacles (M), walls (4), the guided user's (5, if any; :mod:`stlcbf_gym.core.user`),
wheels (3), in physical units (m/s; wheel rows rad/s).
"""
from __future__ import annotations

import numba
import numpy as np

from ..robot import OmniRobot
from ..shield.constraints import NO_BOUND, ConstraintSet
from .user import UserRows, user_rows


#: robots whose rows are formed at once (the normals and g(theta) that form ``A`` live per chunk)
CHUNK = 4096


class BatchRows:
    """Preallocated ``A`` (N, m, 3) and hard bounds ``lower, upper`` (N, m) of N robots.

    The layout (``stl``, ``speed``, ``obstacle``, ``wall``, ``wheel`` slices), the fixed
    normals and the speed scale are those of a :class:`ConstraintSet` built with the same
    arguments (it is kept as ``template``). The row normals and g(theta), needed only to
    form ``A``, are not kept: :meth:`update` forms them for :data:`CHUNK` robots at a time.

    Args:
        n: robots. The rest as :class:`ConstraintSet`.
    """

    def __init__(self, n: int, robot: OmniRobot, n_sides: int, n_obstacles: int,
                 map_bounds: tuple[float, float, float, float], k_alpha: float, k_obstacle: float, k_wall: float,
                 margin: float, user: UserRows | None = None):
        t = ConstraintSet(robot, n_sides, n_obstacles, map_bounds, k_alpha, k_obstacle, k_wall, margin, user)
        self.template, self.robot, self.n = t, robot, n
        self.stl, self.speed, self.obstacle, self.wall, self.wheel = t.stl, t.speed, t.obstacle, t.wall, t.wheel
        self.user, self.user_rows = t.user, user
        self.n_planar, self.m = t.n_planar, t.m
        self.A = np.repeat(t.A[None], n, axis=0)          # (N, m, 3)
        self.lower = np.repeat(t.lower[None], n, axis=0)  # (N, m)
        self.upper = np.repeat(t.upper[None], n, axis=0)
        # scratch for one chunk: the planar rows' normals (k, n_planar, 2) and g(theta)'s planar rows (k, 2, 3)
        self._N = np.repeat(t.N[None], min(n, CHUNK), axis=0)
        self._G = np.empty((min(n, CHUNK), 2, 3))
        self.h_obstacles = np.zeros((n, n_obstacles))     # (N, M) m^2
        self.h_user = np.zeros((n, t.user.stop - t.user.start))  # (N, 5) m, m^2 (no user: (N, 0))
        self._G0 = t._G0

    def update(self, robots: np.ndarray | slice, p: np.ndarray, theta: np.ndarray, b: np.ndarray, db_dp: np.ndarray,
               db_dt: np.ndarray, v_max: np.ndarray, obs_pos: np.ndarray, obs_vel: np.ndarray,
               keep_out2: np.ndarray, stl_margin: np.ndarray, user_position: np.ndarray | None = None,
               user_velocity: np.ndarray | None = None) -> None:
        """Fill the rows of the robots ``robots`` (k,) int, or ``slice(None)`` for all
        (then in place), from their arrays (leading k).

        p (k, 2) m, theta (k,) rad, b (k,) m (+inf: STL row off), db_dp (k, 2),
        db_dt (k,) m/s, v_max (k,) m/s, obs_pos (k, M, 2) m, obs_vel (k, M, 2) m/s,
        keep_out2 (k, M) = (L + r_o + margin)^2 m^2, stl_margin (k,) m/s; with user rows
        the users' user_position (k, 2) m and user_velocity (k, 2) m/s.
        """
        k = len(p)
        if isinstance(robots, slice) and k != self.n:
            robots = np.arange(self.n)[robots]
        for start in range(0, k, CHUNK):
            part = slice(start, min(start + CHUNK, k))
            rows = part if isinstance(robots, slice) else robots[part]
            user = (None, None) if user_position is None else (user_position[part], user_velocity[part])
            self._update_chunk(rows, p[part], theta[part], b[part], db_dp[part], db_dt[part], v_max[part],
                               obs_pos[part], obs_vel[part], keep_out2[part], stl_margin[part], *user)

    def _update_chunk(self, robots, p, theta, b, db_dp, db_dt, v_max, obs_pos, obs_vel, keep_out2, stl_margin,
                      user_position, user_velocity) -> None:
        """:meth:`update` for at most :data:`CHUNK` robots ``robots`` (a slice or indices)."""
        t = self.template
        c, s = np.cos(theta), np.sin(theta)
        G = self._G[: len(p)]  # (k, 2, 3): G(theta) = Rot(theta) G(0), row by row
        g0x, g0y = self._G0
        np.subtract(c[:, None] * g0x, s[:, None] * g0y, out=G[:, 0])
        np.add(s[:, None] * g0x, c[:, None] * g0y, out=G[:, 1])
        N = self._N[: len(p)]  # the fixed normals stay; the STL and obstacle rows' are written below
        lower = self.lower[robots]  # a view for a slice, a copy for indices
        on = b < np.inf
        N[:, 0] = np.where(on[:, None], db_dp, 0.0)
        lower[:, 0] = np.where(on, -t.k_alpha * np.where(on, b, 0.0) - db_dt + stl_margin, -NO_BOUND)
        self.upper[robots, t.speed] = (v_max * t.speed_scale)[:, None]
        if t.n_obstacles:
            d = p[:, None, :] - obs_pos                                      # (k, M, 2)
            dist = np.hypot(d[..., 0], d[..., 1])
            centre = dist < 1e-12  # at an obstacle's centre any unit normal will do (the row is infeasible)
            if centre.any():
                d = np.where(centre[..., None], np.array([1e-12, 0.0]), d)
                dist = np.maximum(dist, 1e-12)
            n = N[:, t.obstacle]
            np.divide(d, dist[..., None], out=n)
            h = dist * dist - keep_out2
            self.h_obstacles[robots] = h
            closing = n[..., 0] * obs_vel[..., 0] + n[..., 1] * obs_vel[..., 1]
            lower[:, t.obstacle] = closing - t.k_obstacle * h / (2.0 * dist)
        x_low, x_high, y_low, y_high = t._walls
        x, y = p[:, 0], p[:, 1]
        k = -t.k_wall
        walls = lower[:, t.wall]
        walls[:, 0], walls[:, 1], walls[:, 2], walls[:, 3] = k * (x - x_low), k * (x_high - x), k * (y - y_low), k * (y_high - y)
        if not isinstance(robots, slice):
            self.lower[robots] = lower
        self.A[robots, : self.n_planar] = N @ G
        if self.user_rows is not None:
            k, m_user = len(p), self.user.stop - self.user.start
            A_user, low_user, h_user = np.empty((k, m_user, 3)), np.empty((k, m_user)), np.empty((k, m_user))
            user_rows(self.user_rows, p, theta, user_position, user_velocity, v_max, A_user, low_user, h_user)
            self.A[robots, self.user], self.lower[robots, self.user], self.h_user[robots] = A_user, low_user, h_user

    def violation(self, robots: np.ndarray, u: np.ndarray, rows: slice, tightening: float = 0.0) -> np.ndarray:
        """Largest violation (k,) (>= 0; NaN where ``A u`` is) of the bounds over ``rows``
        (a contiguous slice), narrowed by ``tightening`` on each side, by u (k, 3) of the
        robots ``robots`` (k,): ``max(lower + tightening - a u, a u - (upper - tightening))``.
        One compiled pass over the rows in place (no (k, m, 3) copy)."""
        start, stop, stride = rows.indices(self.m)
        if stride != 1:
            raise ValueError(f"rows must be a contiguous slice, got {rows!r}")
        out = np.empty(len(robots))
        _max_violation(self.A, self.lower, self.upper, np.asarray(robots, dtype=np.int64),
                       np.ascontiguousarray(u, dtype=float), start, stop, float(tightening), out)
        return out


@numba.njit(cache=True, nogil=True)
def _max_violation(A, lower, upper, robots, u, start, stop, tightening, out):
    """``out[i]``: robot ``robots[i]``'s largest violation over rows [start, stop) by ``u[i]``
    (see :meth:`BatchRows.violation`); NaN propagates as in ``np.maximum``."""
    for i in range(robots.shape[0]):
        r = robots[i]
        worst = 0.0
        for j in range(start, stop):
            au = A[r, j, 0] * u[i, 0] + A[r, j, 1] * u[i, 1] + A[r, j, 2] * u[i, 2]
            below, above = (lower[r, j] + tightening) - au, au - (upper[r, j] - tightening)
            if below != below or above != above or worst != worst:
                worst = np.nan
            else:
                worst = max(worst, below, above)
        out[i] = worst
