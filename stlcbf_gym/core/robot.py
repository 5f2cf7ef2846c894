"""The omnidirectional robot's kinematics for N robots at once (METHOD.md §1): the one
implementation, which :class:`~stlcbf_gym.robot.OmniRobot` and
:meth:`StationEnv.action_to_wheels <stlcbf_gym.envs.station.StationEnv.action_to_wheels>`
call with N = 1.

States are (N, 3) ``[p_x, p_y, theta]`` (m, m, rad), wheel speeds (N, 3) rad/s, twists
(N, 3) ``[v_x, v_y, omega]`` (m/s, m/s, rad/s) in the world frame. The body-frame maps
are the robot's constant ``g(0)`` (wheel speeds -> body twist) and its inverse
``B(0).T / R``; a world twist is the body twist turned by ``Rot(theta)``. Each map is one
compiled pass over the rows (no temporaries; a call with N = 1 costs about a microsecond).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    from ..robot import OmniRobot


@numba.njit(cache=True, nogil=True)
def _body_to_world(g0, theta, u, out):
    """``out[i] = Rot(theta[i]) g0 u[i]``: world twists (N, 3) of wheel speeds (N, 3)."""
    for i in range(u.shape[0]):
        bx = g0[0, 0] * u[i, 0] + g0[0, 1] * u[i, 1] + g0[0, 2] * u[i, 2]
        by = g0[1, 0] * u[i, 0] + g0[1, 1] * u[i, 1] + g0[1, 2] * u[i, 2]
        c, s = np.cos(theta[i]), np.sin(theta[i])
        out[i, 0] = c * bx - s * by
        out[i, 1] = s * bx + c * by
        out[i, 2] = g0[2, 0] * u[i, 0] + g0[2, 1] * u[i, 1] + g0[2, 2] * u[i, 2]
    return out


@numba.njit(cache=True, nogil=True)
def _world_to_wheels(g0_inv, theta, twist, scale, u_max, out):
    """``out[i] = g0_inv Rot(-theta[i]) (twist[i] * scale)``, the row scaled down as a
    whole where its fastest wheel exceeds ``u_max`` (``inf``: never)."""
    for i in range(twist.shape[0]):
        vx, vy, w = twist[i, 0] * scale[0], twist[i, 1] * scale[1], twist[i, 2] * scale[2]
        c, s = np.cos(theta[i]), np.sin(theta[i])
        bx, by = c * vx + s * vy, c * vy - s * vx
        peak = 0.0
        for j in range(3):
            out[i, j] = g0_inv[j, 0] * bx + g0_inv[j, 1] * by + g0_inv[j, 2] * w
            peak = max(peak, abs(out[i, j]))
        if peak > u_max:
            for j in range(3):
                out[i, j] *= u_max / peak
    return out


@numba.njit(cache=True, nogil=True)
def _integrate(g0, state, u, dt, out):
    """Exact zero-order-hold step of every row (``step_batch``)."""
    for i in range(state.shape[0]):
        vx = g0[0, 0] * u[i, 0] + g0[0, 1] * u[i, 1] + g0[0, 2] * u[i, 2]  # body twist, constant under ZOH
        vy = g0[1, 0] * u[i, 0] + g0[1, 1] * u[i, 1] + g0[1, 2] * u[i, 2]
        w = g0[2, 0] * u[i, 0] + g0[2, 1] * u[i, 1] + g0[2, 2] * u[i, 2]
        wdt = w * dt
        if abs(wdt) < 1e-9:  # sin(wdt)/w and (1 - cos wdt)/w to second order
            a = dt * (1.0 - wdt * wdt / 6.0)
            b = dt * wdt / 2.0
        else:
            a = np.sin(wdt) / w
            b = 2.0 * np.sin(wdt / 2.0) ** 2 / w  # (1 - cos wdt) / w without the cancellation of slow turns
        # Integral of Rot(th + w s) over s in [0, dt] = Rot(th) @ [[a, -b], [b, a]].
        dx, dy = a * vx - b * vy, b * vx + a * vy
        th = state[i, 2]
        c, s = np.cos(th), np.sin(th)
        out[i, 0] = state[i, 0] + c * dx - s * dy
        out[i, 1] = state[i, 1] + s * dx + c * dy
        out[i, 2] = (th + wdt + np.pi) % (2.0 * np.pi) - np.pi
    return out


_UNIT = np.ones(3)


def twist_batch(robot: OmniRobot, theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """World twists (N, 3) ``g(theta) u`` for headings theta (N,) rad and wheel speeds u (N, 3) rad/s."""
    u = np.asarray(u, dtype=float)
    return _body_to_world(robot.g0, np.asarray(theta, dtype=float), u, np.empty_like(u))


def body_twist_batch(robot: OmniRobot, u: np.ndarray) -> np.ndarray:
    """Body-frame twists ``g0 u`` (N, 3) in m/s, m/s, rad/s of wheel speeds u (N, 3) rad/s
    (the world twist at heading 0): the one pass both shields read the reference's turn
    rate and the planar speed from, so that the single filter's numbers are the batch's."""
    return twist_batch(robot, np.zeros(len(u)), u)


def wheel_speeds_batch(robot: OmniRobot, theta: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Wheel speeds (N, 3) rad/s giving the world twists (N, 3) at headings theta (N,) rad."""
    twist = np.asarray(twist, dtype=float)
    return _world_to_wheels(robot.g0_inv, np.asarray(theta, dtype=float), twist, _UNIT, np.inf,
                            np.empty_like(twist))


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
    clipped = np.clip(action, -1.0, 1.0)
    return _world_to_wheels(robot.g0_inv, np.asarray(theta, dtype=float), clipped,
                            np.asarray(twist_scale, dtype=float), robot.u_max, clipped)


def step_batch(robot: OmniRobot, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Exact zero-order-hold integration of ``xdot = g(theta) u`` over ``dt`` s, per row.

    Args:
        state: (N, 3) ``[p_x, p_y, theta]``. u: wheel speeds (N, 3) rad/s, held over the step.
    Returns:
        The next states (N, 3), theta wrapped to [-pi, pi).
    """
    state = np.asarray(state, dtype=float)
    return _integrate(robot.g0, state, np.asarray(u, dtype=float), float(dt), np.empty_like(state))
