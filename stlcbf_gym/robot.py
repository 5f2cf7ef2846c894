"""Three-wheeled omnidirectional robot (Lindemann & Dimarogonas 2018; METHOD.md §1).

State ``x = [p_x, p_y, theta]`` (m, m, rad), input ``u`` = the three wheel angular
speeds (rad/s), dynamics ``xdot = g(theta) u`` with ``f = 0`` and

    g(theta) = R * inv(B(theta).T),
    B(theta) = [[-sin th, -sin(pi/3 - th),  sin(pi/3 + th)],
                [ cos th, -cos(pi/3 - th), -cos(pi/3 + th)],
                [ L,       L,               L            ]].

Because the three wheels sit 120 degrees apart, ``g(theta) = Rot(theta) g(0)`` with
``Rot`` the planar rotation acting on ``(v_x, v_y)``, and ``g^-1(theta) = B(theta).T / R``
in closed form. Under a zero-order hold the body-frame twist is constant over a
step, so the pose is integrated exactly (the path is an arc, not a chord).

This class holds the parameters and the constant maps ``g0 = g(0)`` and ``g0_inv``;
the twist, the inverse map and the integration are :mod:`stlcbf_gym.core.robot`'s row
kernels, called here with N = 1 (the vector env calls them with N robots).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import finite_float, finite_vector
from .core.robot import step_batch, twist_batch, wheel_speeds_batch

_PI_3 = np.pi / 3.0


@dataclass(frozen=True)
class OmniRobot:
    """Kinematic parameters.

    Attributes:
        wheel_radius: R, m.
        body_radius: L, m (wheel distance from the centre; also the collision radius).
        u_max: wheel-speed bound, |u_i| <= u_max, rad/s.
        g0: ``g(0)`` (3, 3), wheel speeds -> body-frame twist (derived).
        g0_inv: its inverse ``B(0).T / R`` (3, 3) (derived).
    """

    wheel_radius: float = 0.02
    body_radius: float = 0.2
    u_max: float = 200.0

    def __post_init__(self):
        for name in ("wheel_radius", "body_radius", "u_max"):
            unit = "rad/s" if name == "u_max" else "m"
            object.__setattr__(self, name, finite_float(getattr(self, name), name, f"a finite number > 0 ({unit})",
                                                        positive=True))
        object.__setattr__(self, "g0", self.wheel_radius * np.linalg.inv(self.B(0.0).T))
        object.__setattr__(self, "g0_inv", self.B(0.0).T / self.wheel_radius)

    def B(self, theta: float) -> np.ndarray:
        """The wheel geometry matrix ``B(theta)``, shape (3, 3)."""
        s, c = np.sin(theta), np.cos(theta)
        s1, c1 = np.sin(_PI_3 - theta), np.cos(_PI_3 - theta)
        s2, c2 = np.sin(_PI_3 + theta), np.cos(_PI_3 + theta)
        L = self.body_radius
        return np.array([[-s, -s1, s2], [c, -c1, -c2], [L, L, L]])

    def g(self, theta: float) -> np.ndarray:
        """Input matrix, shape (3, 3): world twist ``[v_x, v_y, omega]`` = ``g @ u``.

        Computed as ``Rot(theta) @ g(0)`` (equal to ``R inv(B(theta).T)``, see the module
        docstring), which avoids a matrix inverse per call.
        """
        c, s = np.cos(theta), np.sin(theta)
        g0 = self.g0
        return np.array([c * g0[0] - s * g0[1], s * g0[0] + c * g0[1], g0[2]])

    def twist(self, theta: float, u) -> np.ndarray:
        """World twist ``g(theta) @ u`` (3,) in m/s, m/s, rad/s for wheel speeds u (3,) rad/s."""
        return twist_batch(self, _heading(theta), _three("u", u, "wheel speeds, rad/s"))[0]

    def wheel_speeds(self, theta: float, twist) -> np.ndarray:
        """Inverse map: wheel speeds (3,) rad/s for a world twist (3,) in m/s, m/s, rad/s."""
        return wheel_speeds_batch(self, _heading(theta), _three("twist", twist, "world twist v_x, v_y, omega"))[0]

    def max_planar_speed(self) -> float:
        """Largest planar speed (m/s) reachable in every direction with omega = 0.

        A row of ``B.T`` has planar norm 1, so ``|u_i| <= |v| / R``: speed ``R u_max``
        is reachable whatever the heading.
        """
        return self.wheel_radius * self.u_max

    def step(self, state: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Exact zero-order-hold integration of ``xdot = g(theta) u`` over ``dt`` seconds.

        Args:
            state: ``[p_x, p_y, theta]``, shape (3,).
            u: wheel speeds, shape (3,), rad/s (held constant over the step).
            dt: step, s.
        Returns:
            The next state, shape (3,), theta wrapped to [-pi, pi).
        Raises:
            ValueError: a state or u that is not 3 finite numbers, or dt not > 0.
        """
        state = finite_vector(state, "state", 3, "[p_x m, p_y m, theta rad]")
        u = finite_vector(u, "u", 3, "wheel speeds in rad/s")
        dt = finite_float(dt, "dt", "a finite step > 0 s", positive=True)
        return step_batch(self, state[None], u[None], dt)[0]


def _heading(theta) -> np.ndarray:
    """A heading (a real number, rad) as the (1,) array of the batch functions."""
    if isinstance(theta, np.ndarray) and theta.ndim == 0 and theta.dtype.kind in "iuf":
        theta = theta.item()
    if isinstance(theta, bool) or not isinstance(theta, (int, float, np.integer, np.floating)):
        raise ValueError(f"theta must be one heading in rad (a real number), got {type(theta).__name__} "
                         f"{theta!r:.60} (the batch functions of stlcbf_gym.core.robot take arrays)")
    return np.array([theta], dtype=float)


def _three(name: str, value, what: str) -> np.ndarray:
    """A (3,) vector as the (1, 3) array of the batch functions; ValueError naming ``name``."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers ({what}), got {value!r:.60}") from None
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,) ({what}), got shape {v.shape}")
    return v[None]
