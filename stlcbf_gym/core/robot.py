"""The omnidirectional robot's kinematics for N robots at once (METHOD.md §1).

Row for row the maps of :class:`~stlcbf_gym.robot.OmniRobot`: ``g(theta)``, the world
twist, its inverse (wheel speeds), the exact zero-order-hold integration, and
:meth:`StationEnv.action_to_wheels <stlcbf_gym.envs.station.StationEnv.action_to_wheels>`.
States are (N, 3) ``[p_x, p_y, theta]`` (m, m, rad), wheel speeds (N, 3) rad/s, twists
(N, 3) ``[v_x, v_y, omega]`` (m/s, m/s, rad/s) in the world frame.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..robot import OmniRobot


@lru_cache(maxsize=16)
def _body_maps(robot: OmniRobot) -> tuple[np.ndarray, np.ndarray]:
    """``g(0)`` (3, 3), wheel speeds -> body twist, and its inverse ``B(0).T / R``."""
    return robot.g(0.0), robot.B(0.0).T / robot.wheel_radius


def _rotate(theta: np.ndarray, vx: np.ndarray, vy: np.ndarray, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """``Rot(sign * theta) @ [vx, vy]`` for (N,) arrays: the body <-> world change of frame."""
    c, s = np.cos(theta), sign * np.sin(theta)
    return c * vx - s * vy, s * vx + c * vy


def planar_G(robot: OmniRobot, theta: np.ndarray) -> np.ndarray:
    """The first two rows of ``g(theta)``, (N, 2, 3): planar velocity (m/s) per wheel speed (rad/s)."""
    g0 = _body_maps(robot)[0]
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.stack([c * g0[0] - s * g0[1], s * g0[0] + c * g0[1]], axis=1)


def twist_batch(robot: OmniRobot, theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """World twists (N, 3) ``g(theta) u`` for headings theta (N,) rad and wheel speeds u (N, 3) rad/s."""
    body = u @ _body_maps(robot)[0].T
    vx, vy = _rotate(theta, body[:, 0], body[:, 1], 1.0)
    return np.column_stack([vx, vy, body[:, 2]])


def wheel_speeds_batch(robot: OmniRobot, theta: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Wheel speeds (N, 3) rad/s giving the world twists (N, 3) at headings theta (N,) rad."""
    bx, by = _rotate(theta, twist[:, 0], twist[:, 1], -1.0)
    return np.column_stack([bx, by, twist[:, 2]]) @ _body_maps(robot)[1].T


def action_to_wheels_batch(robot: OmniRobot, twist_scale: np.ndarray, theta: np.ndarray,
                           action: np.ndarray) -> np.ndarray:
    """Normalised world twists (N, 3) -> wheel speeds (N, 3) rad/s, as StationEnv.action_to_wheels.

    The action is clipped to [-1, 1], scaled by ``twist_scale`` (3,) (m/s, m/s, rad/s),
    mapped to wheel speeds at headings theta (N,) rad; a row whose fastest wheel would
    exceed ``u_max`` is scaled down as a whole (direction kept). A non-finite entry
    raises ValueError naming the robot.
    """
    action = np.asarray(action, dtype=float)
    if action.ndim != 2 or action.shape[1] != 3:
        raise ValueError(f"action must have shape (N, 3) (normalised world twist v_x, v_y, omega per robot), "
                         f"got shape {action.shape}")
    if not np.isfinite(action).all():
        i = int(np.flatnonzero(~np.isfinite(action).all(axis=1))[0])
        raise ValueError(f"action must be finite (normalised world twist v_x, v_y, omega; clipped to [-1, 1]), "
                         f"got {action[i].tolist()} for robot {i}")
    u = wheel_speeds_batch(robot, theta, np.clip(action, -1.0, 1.0) * twist_scale)
    size = np.abs(u)
    peak = np.maximum(np.maximum(size[:, 0], size[:, 1]), size[:, 2])  # the fastest wheel of each row
    over = peak > robot.u_max
    u[over] *= (robot.u_max / peak[over])[:, None]
    return u


def step_batch(robot: OmniRobot, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Exact zero-order-hold integration of ``xdot = g(theta) u`` over ``dt`` s, per row.

    Args:
        state: (N, 3) ``[p_x, p_y, theta]``. u: wheel speeds (N, 3) rad/s, held over the step.
    Returns:
        The next states (N, 3), theta wrapped to [-pi, pi).
    """
    body = u @ _body_maps(robot)[0].T  # body-frame twist, constant under ZOH
    vx, vy, w = body[:, 0], body[:, 1], body[:, 2]
    wdt = w * dt
    small = np.abs(wdt) < 1e-9
    w_turning = np.where(small, 1.0, w)
    # sin(wdt)/w and (1 - cos wdt)/w; to second order where the turn is tiny.
    a = np.where(small, dt * (1.0 - wdt * wdt / 6.0), np.sin(wdt) / w_turning)
    b = np.where(small, dt * wdt / 2.0, 2.0 * np.sin(wdt / 2.0) ** 2 / w_turning)  # no cancellation in slow turns
    # Integral of Rot(th + w s) over s in [0, dt] = Rot(th) @ [[a, -b], [b, a]].
    dx_b, dy_b = a * vx - b * vy, b * vx + a * vy
    th = state[:, 2]
    c, s = np.cos(th), np.sin(th)
    th_next = (th + wdt + np.pi) % (2.0 * np.pi) - np.pi
    return np.column_stack([state[:, 0] + c * dx_b - s * dy_b, state[:, 1] + s * dx_b + c * dy_b, th_next])
