"""The guided user (METHOD.md §11): a person who follows the robot, and the QP rows that
keep them in the camera's view, within the distance band and out of the robot's way.

Written once over arrays with a leading axis N (one user per robot): the single env
runs it with N = 1, the batched engine with N robots.

The model (:class:`GuidedUser`), at each step of ``dt``:

1. the user walks with the velocity ``qdot`` fixed at the end of the previous step, so
   the filter, which reads ``(q, qdot)`` like a moving person's, knows the user's motion
   over the coming step exactly;
2. the user aims at the point ``comfort_distance`` from the robot on the line from the
   robot to the user (the point "behind" the robot, on the user's side: a person who
   follows keeps a distance, not a bearing), with the desired velocity
   ``gain * (target - q)`` capped at ``speed_max``; zero while hesitating;
3. reaction lag: ``qdot`` moves towards the desired velocity as a first-order lag of
   time constant ``reaction_time`` (``qdot += min(1, dt / reaction_time) (v_des - qdot)``),
   capped at ``speed_max``;
4. avoidance of the static obstacles: where the next step would enter an obstacle's disc
   grown by the user's ``body_radius``, the inward part of ``qdot`` is removed (the user
   slides along the obstacle; a head-on approach turns left). A step that would still
   enter any disc, or cross a wall, is cancelled in that direction (``qdot = 0`` for an
   obstacle): the user never walks through a static obstacle or a wall. Moving people
   are not avoided (they pass each other).

Hesitation: stops of seeded start and length (:class:`~stlcbf_gym.scenario.Hesitation`),
drawn at reset from the episode's generator as a whole schedule, so that the user's
motion draws nothing per step and the single env and the batch agree.

The rows (:func:`user_rows`), each ``A u >= lower`` in m/s, linear in the wheel speeds u
through ``(v, omega) = g(theta) u``. With ``r = R(theta)^T (q - p)`` and the camera on
the body x-axis of half-angle alpha:

==============  ============================================  ===============================================
row             ``h``                                         condition
==============  ============================================  ===============================================
view left       ``h1 = sin a r_x - cos a r_y``                ``dh1/dt >= -k_fov h1``
view right      ``h2 = sin a r_x + cos a r_y``                ``dh2/dt >= -k_fov h2``
far             ``h_far = d_max^2 - d^2``                     ``dh/dt >= -k_band h``, divided by ``2 d``
near            ``h_near = d^2 - d_min^2``                    ``dh/dt >= -k_band h``, divided by ``2 d``
personal space  ``|q - p|^2 - (L + personal_space + m)^2``     ``dh/dt >= -k_obstacle h``, divided by ``2 d``
==============  ============================================  ===============================================

``dh_i/dt = a_i . rdot`` with ``rdot = -omega S r + R^T (qdot - v)``, ``S = [[0, -1], [1, 0]]``,
``a_1 = (sin a, -cos a)``, ``a_2 = (sin a, cos a)``; the band's ``dd^2/dt = 2 (q - p) . (qdot - v)``.
Without ``view_and_band_rows`` the first four rows are off (zero rows, bound ``-no_bound``).
The ``d`` the last three rows are divided by is ``max(|q - p|, CENTRE_RADIUS)`` (1 mm,
:mod:`~stlcbf_gym.core.geometry`): the same half-spaces, moderate bounds at ``q = p``.

Discrete time. ``h_far`` is concave in the robot's position: over a held step it falls
below its linear prediction by ``|D|^2``, with ``D`` the relative displacement,
``|D| <= (v_max + |qdot|) dt``. The far row asks for ``(v_max + |qdot|)^2 dt / (2 d)``
m/s more, so that ``d <= d_max`` holds at the samples, not only as ``dt -> 0``. The
near and personal-space barriers are convex (no such term). The view rows hold to
``O(dt^2)`` per step (the held twist bends the path; like the STL row's, their error
grows with ``|omega|``, which the view rows themselves may raise above the reference's).
"""
from __future__ import annotations

import math

import numpy as np

from ..scenario import UserSpec
from .geometry import CENTRE_RADIUS

#: The user's rows, in order: view left, view right, far, near, personal space.
ROWS = ("view_left", "view_right", "far", "near", "personal_space")
N_ROWS = len(ROWS)


class GuidedUser:
    """N users, one per robot, as arrays.

    Args:
        spec: the scenario's ``user`` section. n: users N. dt: step, s. horizon: episode, s.
        map_bounds: ``(x_low, x_high, y_low, y_high)``, m.

    Attributes:
        position (N, 2) m, velocity (N, 2) m/s: world frame; the velocity is the one the
            user walks with over the coming step.
        hesitation (N, K, 2): each user's stops ``[start, end)``, s.
        static_centers (N, S, 2) m, static_radii (N, S) m: the obstacles the user avoids.
    """

    def __init__(self, spec: UserSpec, n: int, dt: float, horizon: float,
                 map_bounds: tuple[float, float, float, float]):
        self.spec, self.n, self.dt = spec, int(n), float(dt)
        rate = spec.hesitation.rate
        # enough stops to cover the horizon at all but negligible odds (mean + 6 sd + 1)
        mean = rate * horizon
        self.n_stops = 0 if rate == 0.0 else int(math.ceil(mean + 6.0 * math.sqrt(mean) + 1.0))
        self.position = np.zeros((self.n, 2))
        self.velocity = np.zeros((self.n, 2))
        self.hesitation = np.full((self.n, self.n_stops, 2), np.inf)
        self.static_centers = np.zeros((self.n, 0, 2))
        self.static_radii = np.zeros((self.n, 0))
        x0, x1, y0, y1 = map_bounds
        r = spec.body_radius
        self._walls = (x0 + r, x1 - r, y0 + r, y1 - r)

    def set_obstacles(self, centers: np.ndarray, radii: np.ndarray) -> None:
        """The static obstacles of every user: centres (N, S, 2) m, radii (N, S) m."""
        self.static_centers = np.array(centers, dtype=float).reshape(self.n, -1, 2)
        self.static_radii = np.array(radii, dtype=float).reshape(self.n, -1)

    def reset(self, index: np.ndarray, robot_states: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Start users ``index`` (k,) at ``user.start`` in the frame of the robots' start
        poses (k, 3), at rest; ``rngs[j]`` draws user ``index[j]``'s hesitation schedule
        (nothing without hesitation)."""
        dx, dy = self.spec.start
        th = robot_states[:, 2]
        c, s = np.cos(th), np.sin(th)
        self.position[index] = robot_states[:, :2] + np.column_stack([c * dx - s * dy, s * dx + c * dy])
        self.velocity[index] = 0.0
        if self.n_stops:
            rate, span = self.spec.hesitation.rate, self.spec.hesitation.duration
            for i, rng in zip(np.asarray(index).tolist(), rngs):
                gaps = rng.exponential(1.0 / rate, size=self.n_stops)
                lengths = rng.uniform(span.low, span.high, size=self.n_stops)
                starts = np.cumsum(gaps) + np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
                self.hesitation[i, :, 0], self.hesitation[i, :, 1] = starts, starts + lengths

    def hesitating(self, t: np.ndarray) -> np.ndarray:
        """(N,) bool: each user is in one of their stops at time t (N,) s."""
        if not self.n_stops:
            return np.zeros(self.n, dtype=bool)
        t = np.asarray(t, dtype=float)[:, None]
        return np.any((self.hesitation[..., 0] <= t) & (t < self.hesitation[..., 1]), axis=1)

    def step(self, robot_position: np.ndarray, t: np.ndarray) -> None:
        """Advance every user by one step: walk with ``velocity``, then choose the next
        velocity from the robot positions (N, 2) m and times (N,) s at the step's end."""
        spec, dt = self.spec, self.dt
        q = self.position
        q += self.velocity * dt
        rel = q - robot_position
        d = np.hypot(rel[:, 0], rel[:, 1])
        away = rel / np.maximum(d, 1e-12)[:, None]
        target = robot_position + spec.comfort_distance * away
        desired = _capped(spec.gain * (target - q), spec.speed_max)
        desired[self.hesitating(t)] = 0.0
        lag = 1.0 if spec.reaction_time == 0.0 else min(1.0, dt / spec.reaction_time)
        v = _capped(self.velocity + lag * (desired - self.velocity), spec.speed_max)
        self.velocity = self._avoid(q, v)

    def _avoid(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The velocity (N, 2) m/s with the steps into static obstacles and walls removed
        (the module docstring, item 4), for users at q (N, 2) m (clear of every disc)."""
        dt = self.dt
        grown = self.static_radii + self.spec.body_radius  # (N, S)
        for j in range(self.static_centers.shape[1]):
            c, R = self.static_centers[:, j], grown[:, j]
            entering = np.hypot(*(q + v * dt - c).T) < R
            if not entering.any():
                continue
            off = q - c
            n = off / np.maximum(np.hypot(off[:, 0], off[:, 1]), 1e-12)[:, None]
            inward = np.minimum(np.sum(v * n, axis=1), 0.0)
            slide = v - inward[:, None] * n
            head_on = np.hypot(slide[:, 0], slide[:, 1]) < 1e-9
            left = np.column_stack([-n[:, 1], n[:, 0]]) * np.hypot(v[:, 0], v[:, 1])[:, None]
            slide = np.where(head_on[:, None], left, slide)
            v = np.where(entering[:, None], slide, v)
        nxt = q + v * dt
        if self.static_centers.shape[1]:
            gaps = np.hypot(*np.moveaxis(nxt[:, None, :] - self.static_centers, -1, 0)) - grown
            v = np.where(np.any(gaps < 0.0, axis=1)[:, None], 0.0, v)
            nxt = q + v * dt
        x0, x1, y0, y1 = self._walls
        v[:, 0] = np.where((nxt[:, 0] < x0) | (nxt[:, 0] > x1), 0.0, v[:, 0])
        v[:, 1] = np.where((nxt[:, 1] < y0) | (nxt[:, 1] > y1), 0.0, v[:, 1])
        return v


def _capped(v: np.ndarray, limit: float) -> np.ndarray:
    """v (N, 2) scaled down where its norm exceeds ``limit``."""
    speed = np.hypot(v[:, 0], v[:, 1])
    return v * np.minimum(1.0, limit / np.maximum(speed, 1e-300))[:, None]


class UserRows:
    """The rows' constants: from the scenario's ``user`` section, the robot and the filter.

    Args:
        spec: the ``user`` section. body_radius: L, m. k_obstacle: 1/s. margin: the
            filter's obstacle margin, m. g0: ``g(0)`` (3, 3) of the robot.
        no_bound: the lower bound of a row that is off (the QP's infinity). dt: step, s.
    """

    def __init__(self, spec: UserSpec, body_radius: float, k_obstacle: float, margin: float, g0: np.ndarray,
                 no_bound: float, dt: float):
        a = math.radians(spec.fov_half_angle_deg)
        self.sin_a, self.cos_a = math.sin(a), math.cos(a)
        self.k_fov, self.k_band, self.k_obstacle = spec.k_fov, spec.k_band, k_obstacle
        self.d_min2, self.d_max2 = spec.d_min**2, spec.d_max**2
        self.keep_out2 = (body_radius + spec.personal_space + margin) ** 2
        self.view_and_band = spec.view_and_band_rows
        self.g0 = np.asarray(g0, dtype=float)
        self.no_bound, self.dt = no_bound, dt


def user_rows(rows: UserRows, p: np.ndarray, theta: np.ndarray, q: np.ndarray, qdot: np.ndarray,
              v_max: np.ndarray, A: np.ndarray, lower: np.ndarray, h: np.ndarray) -> None:
    """Write the user's rows (the module docstring's table) into ``A`` (N, 5, 3) (per rad/s
    of wheel speed, m/s), ``lower`` (N, 5) m/s and the barrier values ``h`` (N, 5) (m for
    the view rows, m^2 for the others).

    Args:
        p (N, 2) m, theta (N,) rad: the robots. q (N, 2) m, qdot (N, 2) m/s: the users.
        v_max (N,) m/s: the robots' speed limits (the far row's discrete-time margin).
    """
    c, s = np.cos(theta), np.sin(theta)
    rel = q - p
    rx = c * rel[:, 0] + s * rel[:, 1]   # r = R^T (q - p)
    ry = -s * rel[:, 0] + c * rel[:, 1]
    coeff = np.zeros((len(p), N_ROWS, 3))  # coefficients of (v_x, v_y, omega), world frame
    sa, ca = rows.sin_a, rows.cos_a
    for i, sign in ((0, -1.0), (1, 1.0)):
        ax, ay = sa, sign * ca                 # a_i in the body frame
        wx, wy = c * ax - s * ay, s * ax + c * ay  # R a_i in the world frame
        h[:, i] = ax * rx + ay * ry
        a_S_r = -ax * ry + ay * rx             # a_i . (S r)
        coeff[:, i] = np.column_stack([-wx, -wy, -a_S_r])
        lower[:, i] = -rows.k_fov * h[:, i] - (wx * qdot[:, 0] + wy * qdot[:, 1])
    d2 = rel[:, 0] ** 2 + rel[:, 1] ** 2
    d = np.maximum(np.sqrt(d2), CENTRE_RADIUS)
    n = rel / d[:, None]                       # unit vector robot -> user (shorter within CENTRE_RADIUS)
    closing = n[:, 0] * qdot[:, 0] + n[:, 1] * qdot[:, 1]
    h[:, 2], h[:, 3], h[:, 4] = rows.d_max2 - d2, d2 - rows.d_min2, d2 - rows.keep_out2
    coeff[:, 2, :2] = n                        # far:  n . v >= n . qdot - k h / (2 d)
    reach = (v_max + np.hypot(qdot[:, 0], qdot[:, 1])) * rows.dt  # the step's largest relative displacement, m
    lower[:, 2] = closing - rows.k_band * h[:, 2] / (2.0 * d) + reach * reach / (rows.dt * 2.0 * d)
    for i, k in ((3, rows.k_band), (4, rows.k_obstacle)):  # near, personal space: -n . v >= -n . qdot - k h / (2 d)
        coeff[:, i, :2] = -n
        lower[:, i] = -closing - k * h[:, i] / (2.0 * d)
    if not rows.view_and_band:
        coeff[:, :4] = 0.0
        lower[:, :4] = -rows.no_bound
    g0 = rows.g0  # g(theta) = [Rot(theta) g0[:2]; g0[2]]
    Gx = c[:, None] * g0[0] - s[:, None] * g0[1]
    Gy = s[:, None] * g0[0] + c[:, None] * g0[1]
    A[:] = coeff[..., 0:1] * Gx[:, None] + coeff[..., 1:2] * Gy[:, None] + coeff[..., 2:3] * g0[2]


def user_report(spec: UserSpec, p: np.ndarray, theta: np.ndarray, q: np.ndarray, qdot: np.ndarray,
                body_radius: float) -> dict[str, np.ndarray]:
    """Where each user stands for its robot, arrays (N,) (positions (N, 2)):

    ``position`` (m) and ``velocity`` (m/s), world frame; ``distance`` ``|q - p|`` (m);
    ``bearing`` (rad, in (-pi, pi], from the robot's heading, counter-clockwise);
    ``in_view`` (``|bearing| <= alpha``, i.e. ``h1 >= 0`` and ``h2 >= 0``); ``in_band``
    (``d_min <= distance <= d_max``); ``collision`` (the robot's disc, radius L =
    ``body_radius``, reaches within ``personal_space`` of the user's centre).
    """
    rel = q - p
    c, s = np.cos(theta), np.sin(theta)
    rx, ry = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    distance = np.hypot(rel[:, 0], rel[:, 1])
    a = math.radians(spec.fov_half_angle_deg)
    sa, ca = math.sin(a), math.cos(a)
    return {
        "position": q.copy(), "velocity": qdot.copy(), "distance": distance, "bearing": np.arctan2(ry, rx),
        "in_view": (sa * rx - ca * ry >= 0.0) & (sa * rx + ca * ry >= 0.0),
        "in_band": (spec.d_min <= distance) & (distance <= spec.d_max),
        "collision": distance < body_radius + spec.personal_space,
    }
