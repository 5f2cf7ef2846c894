"""The world over time: obstacles (static circles, rhodonea movers) and speed zones.

Obstacles (METHOD.md §7): static circles, and people on rose curves
``p(t) = c + a cos(k s) [cos s, sin s]`` with ``s = w t + phase`` and the analytic
velocity ``dp/dt = a w [-k sin(ks) cos s - cos(ks) sin s, -k sin(ks) sin s + cos(ks) cos s]``.

Speed zones (METHOD.md §6): the default limit applies everywhere except inside a
region (e.g. the corridor), which overrides it; near an obstacle (within the crowd
radius of its centre) the crowd limit applies; where several apply, the lowest.
:meth:`World.speed_limit` with ``reach > 0`` returns the lowest limit of any place
within ``reach`` of the robot, so a step that moves at most ``reach`` metres never
enters a zone whose limit it exceeds (the look-ahead at zone edges).

The guided user (a scenario's ``user:`` section) walks in the world too:
:attr:`World.user` is a :class:`~stlcbf_gym.core.user.GuidedUser` of one user (None
without a section), avoiding this layout's static obstacles; random placement keeps the
obstacles off the user's start box as it keeps them off the places.

The polygons, the zone rule and the rose curves are :mod:`stlcbf_gym.core.geometry`'s,
which :class:`~stlcbf_gym.core.world.BatchWorld` calls for N robots; here N = 1.
"""
from __future__ import annotations

import numpy as np

from .core.geometry import Polygon, Regions, rose, speed_limits
from .core.user import GuidedUser
from .scenario import (MovingObstacle, ObstaclesSpec, Scenario, StaticObstacle, UserSpec, ZonesSpec, box_distance,
                       place_boxes, user_start_box)


class World:
    """Obstacles and zones, with the seeded placement of the current episode.

    Args:
        zones: the speed zones. obstacles: the obstacle list or random-placement bounds.
        places: name -> (x, y) m; random placement keeps clear of them.
        body_radius: robot radius L, m (random placement keeps L clear of the places).
        rng: generator for random placement (``obstacles.placement: random``); ignored
            for fixed placement. Call :meth:`reset` to redraw.
        start_place, start_perturbation: the place the robot starts at and the half-width
            (m) of the box its start is drawn from; random placement keeps clear of the
            whole box.
        user: the guided user, or None; with it ``user_start`` (the centre (2,) m and
            half-width m of the user's start box), ``dt`` and ``horizon`` (s) and
            ``map_bounds`` ``(x_low, x_high, y_low, y_high)`` m.
    """

    def __init__(self, zones: ZonesSpec, obstacles: ObstaclesSpec, places: dict | None = None,
                 body_radius: float = 0.2, rng: np.random.Generator | None = None,
                 start_place: str | None = None, start_perturbation: float = 0.0, user: UserSpec | None = None,
                 user_start: tuple[np.ndarray, float] | None = None, dt: float = 0.01, horizon: float = 0.0,
                 map_bounds: tuple[float, float, float, float] | None = None):
        self.zones, self.obstacle_spec = zones, obstacles
        self.places = dict(places or {})
        _, self._place_centres, self._place_half = place_boxes(self.places, start_place, start_perturbation)
        self.user = None if user is None else GuidedUser(user, 1, dt, horizon, map_bounds)
        if user is not None:  # keep obstacles off the user's start box (its body radius in place of L)
            centre, half = user_start
            self._place_centres = np.vstack([self._place_centres, centre])
            self._place_half = np.append(self._place_half, half + max(0.0, user.body_radius - body_radius))
        self.body_radius = body_radius
        self.default_limit = zones.default_limit
        self.crowd_radius = zones.crowd.radius if zones.crowd else 0.0
        self.crowd_limit = zones.crowd.limit if zones.crowd else np.inf
        self.regions = [Polygon(r.polygon) for r in zones.regions]
        self._regions = Regions(self.regions)
        self.region_limits = [r.limit for r in zones.regions]
        self._region_limits = np.array(self.region_limits, dtype=float)
        self._reaches = np.zeros(3)  # speed_limit's reach, obstacle reach and answer (m, m, m/s)
        self.highest_limit = max([self.default_limit] + self.region_limits)
        self.reset(rng)

    @classmethod
    def from_scenario(cls, scenario: Scenario, rng: np.random.Generator | None = None) -> "World":
        r, m = scenario.robot, scenario.map
        user_start = None if scenario.user is None else user_start_box(scenario)
        return cls(scenario.zones, scenario.obstacles, scenario.places, r.body_radius, rng,
                   r.start_place, r.start_perturbation, scenario.user, user_start, scenario.dt, scenario.horizon,
                   (m.x.low, m.x.high, m.y.low, m.y.high))

    # ----------------------------------------------------------------- placement
    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Set the obstacles: the scenario's list, or a fresh seeded draw."""
        spec = self.obstacle_spec
        if spec.placement == "random":
            static, moving = self._draw(rng if rng is not None else np.random.default_rng(0))
        else:
            static, moving = spec.static, spec.moving
        self._set(static, moving)

    def _set(self, static: list[StaticObstacle], moving: list[MovingObstacle]) -> None:
        self.static_centers = np.array([o.center for o in static], dtype=float).reshape(-1, 2)
        m = np.array(
            [[*o.center, o.amplitude, o.petals, o.angular_speed, o.phase] for o in moving], dtype=float
        ).reshape(-1, 6)
        self.mov_center, self.mov_amp, self.mov_k, self.mov_w, self.mov_phase = (
            m[:, 0:2], m[:, 2], m[:, 3], m[:, 4], m[:, 5]
        )
        self.radii = np.array([o.radius for o in static] + [o.radius for o in moving], dtype=float)
        self.n_static, self.n_moving = len(static), len(moving)
        self.static_obstacles, self.moving_obstacles = list(static), list(moving)
        # Positions and velocities live in complex buffers (x + iy); the (N, 2) float
        # arrays handed out are views of them.
        self._z = np.zeros(self.n_obstacles, dtype=complex)
        self._z[: self.n_static] = self.static_centers[:, 0] + 1j * self.static_centers[:, 1]
        self._zv = np.zeros(self.n_obstacles, dtype=complex)
        self._bind_views()
        self._mov_c = self.mov_center[:, 0] + 1j * self.mov_center[:, 1]
        self._mov_aw = self.mov_amp * self.mov_w
        self._obstacles_t = None
        self._geometry_cache: dict = {}
        self._max_obstacle_speed = (
            float(np.max(np.abs(self.mov_amp * self.mov_w) * np.sqrt(1.0 + self.mov_k**2))) if self.n_moving else 0.0
        )
        if self.user is not None:
            self.user.set_obstacles(self.static_centers[None], self.radii[None, : self.n_static])

    def _bind_views(self) -> None:
        """The (M, 2) float views of the complex buffers handed out by :meth:`obstacles`."""
        self._positions = self._z.view(np.float64).reshape(-1, 2)
        self._velocities = self._zv.view(np.float64).reshape(-1, 2)

    def __setstate__(self, state: dict) -> None:
        """A copy's (or an unpickled world's) views are of its own buffers, not copies."""
        self.__dict__.update(state)
        self._bind_views()

    @property
    def n_obstacles(self) -> int:
        return self.n_static + self.n_moving

    def _draw(self, rng: np.random.Generator) -> tuple[list[StaticObstacle], list[MovingObstacle]]:
        """Rejection-sample the obstacles within ``obstacles.random`` (see RandomPlacement).

        An obstacle's sweep (radius plus path amplitude) plus ``L`` plus ``clearance``
        must stay off every goal and off the start's whole perturbation box.
        """
        spec = self.obstacle_spec.random
        keep_out = [poly for poly, r in zip(self.regions, self.zones.regions) if r.obstacle_free]
        L = self.body_radius
        placed: list[tuple[np.ndarray, float]] = []

        def sample(extent: float, radius: float) -> np.ndarray:
            for _ in range(10_000):
                c = np.array([rng.uniform(spec.region.x.low, spec.region.x.high),
                              rng.uniform(spec.region.y.low, spec.region.y.high)])
                reach = extent + radius
                if np.any(box_distance(c, self._place_centres, self._place_half) <= reach + L + spec.clearance):
                    continue
                if any(poly.contains(c) or poly.boundary_distance(c) <= reach + self.crowd_radius + spec.clearance
                       for poly in keep_out):
                    continue
                if any(np.linalg.norm(c - c2) <= reach + r2 + spec.clearance for c2, r2 in placed):
                    continue
                placed.append((c, reach))
                return c
            raise RuntimeError(
                "random obstacle placement found no free spot in 10000 draws: widen 'obstacles.random.region' "
                "or lower 'clearance', 'amplitude' or the obstacle counts"
            )

        static, moving = [], []
        for _ in range(spec.n_static):
            r = rng.uniform(spec.radius.low, spec.radius.high)
            static.append(StaticObstacle(center=tuple(sample(0.0, r)), radius=r))
        for _ in range(spec.n_moving):
            r = rng.uniform(spec.radius.low, spec.radius.high)
            a = rng.uniform(spec.amplitude.low, spec.amplitude.high)
            moving.append(MovingObstacle(
                center=tuple(sample(a, r)), amplitude=a, petals=float(rng.choice(spec.petals)),
                angular_speed=rng.uniform(spec.angular_speed.low, spec.angular_speed.high) * rng.choice([-1.0, 1.0]),
                phase=rng.uniform(0.0, 2.0 * np.pi), radius=r,
            ))
        return static, moving

    # ------------------------------------------------------------------ obstacles
    def obstacles(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Obstacles at time t (s): positions (N, 2) m, velocities (N, 2) m/s, radii (N,) m.

        Static obstacles come first. The returned arrays are reused buffers: copy them
        to keep them past the next call (repeated calls at the same t cost nothing).
        """
        if self.n_moving and t != self._obstacles_t:
            self._obstacles_t = t
            self._z[self.n_static:], self._zv[self.n_static:] = rose(
                self._mov_c, self.mov_amp, self._mov_aw, self.mov_k, self.mov_w, self.mov_phase, t)
        return self._positions, self._velocities, self.radii

    # ----------------------------------------------------------------------- user
    def reset_user(self, robot_state: np.ndarray, rng: np.random.Generator) -> None:
        """Start the user beside the robot's start pose (3,); ``rng`` draws its hesitations."""
        self.user.reset(np.array([0]), robot_state[None], [rng])

    def user_state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The user's position (2,) m and velocity over the coming step (2,) m/s, world
        frame; (None, None) without a user."""
        if self.user is None:
            return None, None
        return self.user.position[0], self.user.velocity[0]

    # ---------------------------------------------------------------------- zones
    def speed_limit(self, p: np.ndarray, t: float, reach: float = 0.0, obstacle_reach: float = 0.0) -> float:
        """v_max (m/s): the lowest limit of any place within ``reach`` m of p (2,).

        Args:
            p: robot position, m. t: time, s.
            reach: how far the robot may move before the limit is next evaluated, m.
            obstacle_reach: how far any obstacle may move meanwhile, m (widens the crowd).
        """
        signed, nearest = self._geometry(float(p[0]), float(p[1]), t)
        reaches = self._reaches
        reaches[0], reaches[1] = reach, obstacle_reach
        return float(speed_limits(signed, self._region_limits, self.default_limit, nearest, self.crowd_radius,
                                  self.crowd_limit, reaches[:1], reaches[1:], reaches[2:])[0])

    def _geometry(self, x: float, y: float, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (R, 1) m to every region and the distance (1,) m to the nearest
        obstacle centre (inf if none, or no crowd zone), cached for the last few points:
        the env and the filter ask about the same point with different reaches."""
        key = (x, y, t)
        cached = self._geometry_cache.get(key)
        if cached is not None:
            return cached
        signed = self._regions.signed_distances(np.array([[x, y]]))
        nearest = np.full(1, np.inf)
        if self.n_obstacles and self.crowd_radius > 0.0:
            positions, _, _ = self.obstacles(t)
            nearest[0] = np.min(np.hypot(positions[:, 0] - x, positions[:, 1] - y))
        if len(self._geometry_cache) > 16:
            self._geometry_cache.clear()
        self._geometry_cache[key] = result = (signed, nearest)
        return result

    def max_obstacle_speed(self) -> float:
        """An upper bound of any obstacle's speed, m/s (|a w| sqrt(1 + k^2))."""
        return self._max_obstacle_speed
