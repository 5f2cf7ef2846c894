"""The world of N robots at once: obstacles on rose curves and speed zones with the look-ahead.

:class:`BatchWorld` holds one obstacle layout per robot (every robot its own random
placement, all with the scenario's obstacle count ``M = n_static + n_moving``) and answers
:class:`~stlcbf_gym.world.World`'s per-step queries for all robots in one call, with a
leading batch axis N: obstacle positions and velocities at each robot's own time
(METHOD.md §7), the speed limit with the look-ahead (§6), the clearance and the walls.
Layouts are drawn by :meth:`World.reset <stlcbf_gym.world.World.reset>` itself with each
robot's generator, so a robot and a single env seeded alike get the same layout.
With a guided user (the scenario's ``user:`` section), :attr:`BatchWorld.user` is the
:class:`~stlcbf_gym.core.user.GuidedUser` of all N robots, each avoiding its own layout.

The polygons, the zone rule and the rose curves are :mod:`stlcbf_gym.core.geometry`'s,
which the single robot's World calls with N = 1.
"""
from __future__ import annotations

import numpy as np

from ..scenario import MovingObstacle, Scenario, StaticObstacle
from .geometry import inside_walls, rose, speed_limits
from .user import GuidedUser
from ..world import World


def robot_index(index, n: int) -> np.ndarray:
    """``index`` (a bool mask (n,) or robot indices (k,)) as an int array (k,)."""
    index = np.asarray(index)
    if index.dtype == bool:
        if index.shape != (n,):
            raise ValueError(f"a robot mask must have shape ({n},), got {index.shape}")
        return np.flatnonzero(index)
    if index.ndim != 1 or index.dtype.kind not in "iu" or (len(index) and not (0 <= index.min() and index.max() < n)):
        raise ValueError(f"robot indices must be a 1-d integer array within [0, {n}), got {index!r}")
    return index.astype(np.int64, copy=False)


class BatchWorld:
    """Obstacles and speed zones of N robots, each with its own layout.

    Every robot starts with the layout a fresh :class:`World` of the scenario has (the
    scenario's list, or for random placement the draw of ``default_rng(0)``); call
    :meth:`reset` to draw new ones.

    Attributes:
        n: robots N. n_static, n_moving, n_obstacles: obstacle counts (shared); static first.
        highest_limit: the highest zone limit, m/s. body_radius: L, m.
        max_obstacle_speed: (N,) m/s, an upper bound of each robot's obstacle speeds,
            ``max |a w| sqrt(1 + k^2)`` (0 without movers).
        static_centers (N, S, 2) m; radii (N, M) m; mov_center (N, Mm, 2) m; mov_amp (N, Mm) m;
        mov_k (N, Mm); mov_w (N, Mm) rad/s; mov_phase (N, Mm) rad: the layouts.
    """

    def __init__(self, scenario: Scenario, n: int):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n (the number of robots) must be an integer >= 1, got {n!r}")
        self.scenario, self.n = scenario, int(n)
        self._template = World.from_scenario(scenario)  # draws random layouts with World.reset itself
        w = self._template
        self.n_static, self.n_moving = w.n_static, w.n_moving
        self.n_obstacles = w.n_obstacles
        self.highest_limit = w.highest_limit
        self.default_limit, self.region_limits = w.default_limit, list(w.region_limits)
        self.crowd_radius, self.crowd_limit = w.crowd_radius, w.crowd_limit
        self.regions, self._regions, self._region_limits = w.regions, w._regions, w._region_limits  # the zones
        self.body_radius = w.body_radius
        m = scenario.map
        self.map_bounds = (m.x.low, m.x.high, m.y.low, m.y.high)
        N, S, Mm, M = self.n, self.n_static, self.n_moving, self.n_obstacles
        # Positions and velocities live in complex buffers (x + iy), as in World; the
        # (N, M, 2) float arrays handed out are views of them, and so are the static centres
        # (the positions' first S columns) and the movers' centres (bound again in a copy).
        self._z = np.zeros((N, M), dtype=complex)
        self._zv = np.zeros((N, M), dtype=complex)
        self._mov_c = np.zeros((N, Mm), dtype=complex)
        self._bind_views()
        self.radii = np.zeros((N, M))
        self.mov_amp, self.mov_k, self.mov_w, self.mov_phase = (np.zeros((N, Mm)) for _ in range(4))
        self.max_obstacle_speed = np.zeros(N)
        self._mov_aw = np.zeros((N, Mm))
        # centre distances obstacle-major (M, N), so that minima over obstacles run across N
        self._centre, self._centre_scratch = np.zeros((M, N)), np.zeros((M, N))
        self.user = None
        if scenario.user is not None:
            self.user = GuidedUser(scenario.user, N, scenario.dt, scenario.horizon, self.map_bounds)
            self.user.set_obstacles(np.zeros((N, S, 2)), np.zeros((N, S)))
        self._copy_layout(np.arange(N), w)

    def _bind_views(self) -> None:
        """The (N, M, 2) float views of the complex buffers, the static centres (the
        positions' first S columns) and the movers' centres."""
        N, M = self.n, self.n_obstacles
        self._positions = self._z.view(np.float64).reshape(N, M, 2)
        self._velocities = self._zv.view(np.float64).reshape(N, M, 2)
        self.static_centers = self._positions[:, :self.n_static]
        self.mov_center = self._mov_c.view(np.float64).reshape(N, self.n_moving, 2)

    def __setstate__(self, state: dict) -> None:
        """A copy's (or an unpickled world's) views are of its own buffers, not copies."""
        self.__dict__.update(state)
        self._bind_views()

    # ----------------------------------------------------------------- layouts
    def reset(self, index, rngs: list[np.random.Generator]) -> None:
        """Draw the layouts of robots ``index`` (bool mask (N,) or indices (k,)).

        ``rngs[j]`` draws robot ``index[j]``'s layout by ``World.reset(rngs[j])``: the same
        draws in the same order as a single env's reset with that generator. Fixed
        placement draws nothing and restores the scenario's list.
        """
        index = robot_index(index, self.n)
        if len(rngs) != len(index):
            raise ValueError(f"rngs must hold one generator per robot reset: {len(index)} robots, got {len(rngs)}")
        w = self._template
        if self.scenario.obstacles.placement != "random":
            w.reset()
            self._copy_layout(index, w)
            return
        for i, rng in zip(index.tolist(), rngs):
            w.reset(rng)
            self._copy_layout(np.array([i]), w)

    def set_from_worlds(self, index, worlds: list[World]) -> None:
        """Copy robot ``index[j]``'s layout from ``worlds[j]`` (single-robot Worlds of this scenario)."""
        index = robot_index(index, self.n)
        if len(worlds) != len(index):
            raise ValueError(f"worlds must hold one World per robot: {len(index)} robots, got {len(worlds)}")
        for j, (i, w) in enumerate(zip(index.tolist(), worlds)):
            if (w.n_static, w.n_moving) != (self.n_static, self.n_moving):
                raise ValueError(f"worlds[{j}] has {w.n_static} static and {w.n_moving} moving "
                                 f"obstacles; this batch has {self.n_static} and {self.n_moving}")
            self._copy_layout(np.array([i]), w)

    def _copy_layout(self, index: np.ndarray, w: World) -> None:
        """Give robots ``index`` (k,) the layout of ``w``; forget cached answers."""
        self.static_centers[index] = w.static_centers
        self.radii[index] = w.radii
        self.mov_center[index] = w.mov_center
        self.mov_amp[index], self.mov_k[index] = w.mov_amp, w.mov_k
        self.mov_w[index], self.mov_phase[index] = w.mov_w, w.mov_phase
        self.max_obstacle_speed[index] = w.max_obstacle_speed()
        self._mov_aw[index] = w.mov_amp * w.mov_w
        if self.user is not None:
            self.user.static_centers[index] = w.static_centers
            self.user.static_radii[index] = w.radii[: w.n_static]
        self._obstacles_t = None
        self._geometry_key = None

    def world(self, i: int) -> World:
        """Robot ``i``'s layout as a single-robot :class:`World` (rendering, reports, policies)."""
        w = World.from_scenario(self.scenario)
        static = [StaticObstacle(center=tuple(c), radius=r)
                  for c, r in zip(self.static_centers[i].tolist(), self.radii[i, : self.n_static].tolist())]
        moving = [MovingObstacle(center=tuple(c), amplitude=a, petals=k, angular_speed=om, phase=ph, radius=r)
                  for c, a, k, om, ph, r in zip(self.mov_center[i].tolist(), self.mov_amp[i].tolist(),
                                                self.mov_k[i].tolist(), self.mov_w[i].tolist(),
                                                self.mov_phase[i].tolist(), self.radii[i, self.n_static:].tolist())]
        w._set(static, moving)
        if self.user is not None:
            w.user.position[0], w.user.velocity[0] = self.user.position[i], self.user.velocity[i]
            w.user.hesitation[0] = self.user.hesitation[i]
        return w

    def start_states(self, index, rngs: list[np.random.Generator]) -> np.ndarray:
        """Start states (k, 3) ``[p_x, p_y, theta]`` of robots ``index``, drawn as StationEnv.reset does.

        ``rngs[j]`` perturbs robot ``index[j]``'s start uniformly within
        ``+-robot.start_perturbation`` m around the start place; call it after :meth:`reset`
        with the same generators (the single env draws the layout first). A start in
        collision at t = 0 or outside the walls is a bug (validation and placement exclude
        it) and raises RuntimeError.
        """
        index = robot_index(index, self.n)
        if len(rngs) != len(index):
            raise ValueError(f"rngs must hold one generator per robot reset: {len(index)} robots, got {len(rngs)}")
        r = self.scenario.robot
        start = np.tile(np.asarray(self.scenario.places[r.start_place], dtype=float), (len(index), 1))
        if r.start_perturbation > 0:
            for j, rng in enumerate(rngs):
                start[j] += rng.uniform(-1.0, 1.0, size=2) * r.start_perturbation
        clearance = self.clearance(start, np.zeros(len(index)), index)
        bad = np.flatnonzero((clearance < 0.0) | ~self.inside_walls(start))
        if len(bad):
            j = int(bad[0])
            raise RuntimeError(
                f"robot {int(index[j])} would start in collision at {start[j].tolist()} m (clearance "
                f"{clearance[j]:.4g} m, inside the walls: {bool(self.inside_walls(start[j:j + 1])[0])}); scenario "
                "validation and obstacle placement should make this impossible: please report it as a bug")
        return np.column_stack([start, np.full(len(index), r.start_heading)])

    # --------------------------------------------------------------- obstacles
    def obstacles(self, t: np.ndarray, index=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Obstacles at each robot's time t (N,) s: positions (N, M, 2) m, velocities (N, M, 2) m/s, radii (N, M) m.

        Static obstacles come first. Without ``index`` the arrays are reused buffers (copy
        them to keep them past the next call; a repeated call at the same t costs a
        comparison). With ``index`` (mask or indices, k robots) and t (k,), fresh arrays
        of those robots only.
        """
        if index is not None:
            index = robot_index(index, self.n)
            k = len(index)
            t = np.asarray(t, dtype=float)
            if t.shape not in ((), (k,)):
                raise ValueError(f"t must be a scalar or an array of shape ({k},) (the time of each robot in index, s), "
                                 f"got shape {t.shape}")
            z = self._z[index]
            zv = self._zv[index]
            self._rose(index, np.broadcast_to(t, (k,)), z, zv)
            return z.view(np.float64).reshape(k, -1, 2), zv.view(np.float64).reshape(k, -1, 2), self.radii[index]
        t = self._times(t)
        if self.n_moving and not (self._obstacles_t is not None and np.array_equal(t, self._obstacles_t)):
            self._rose(slice(None), t, self._z, self._zv)
            self._obstacles_t = t.copy()
        return self._positions, self._velocities, self.radii

    def _rose(self, rows, t: np.ndarray, z: np.ndarray, zv: np.ndarray) -> None:
        """Write the movers of robots ``rows`` at times t into z, zv (complex, (k, M)):
        p = c + a cos(ks) e^{is}, dp/dt = a w e^{is} (i cos(ks) - k sin(ks))."""
        z[:, self.n_static:], zv[:, self.n_static:] = rose(
            self._mov_c[rows], self.mov_amp[rows], self._mov_aw[rows], self.mov_k[rows], self.mov_w[rows],
            self.mov_phase[rows], t[:, None])

    def _times(self, t) -> np.ndarray:
        """t as a float array (N,): each robot's time, s (a scalar is every robot's)."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            return np.full(self.n, float(t))
        if t.shape != (self.n,):
            raise ValueError(f"t must be a scalar or an array of shape ({self.n},) (each robot's time, s), "
                             f"got shape {t.shape}")
        return t

    def obstacle_distances(self, p: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Distances (N, M) m from each robot's position p (N, 2) m to its obstacles' centres
        at time t (N,) s: a view of a reused buffer, kept for the last (p, t) like
        :meth:`speed_limit`'s geometry."""
        return self._geometry(p, t)[1].T

    def clearance(self, p: np.ndarray, t: np.ndarray, index=None) -> np.ndarray:
        """Smallest gap (N,) m between each robot's disc (centre p (N, 2) m, radius L) and
        its obstacles' discs at time t (N,) s; +inf without obstacles. ``index``: as
        :meth:`obstacles`, with p (k, 2) and t (k,)."""
        if not self.n_obstacles:
            return np.full(len(p), np.inf)
        if index is None:
            centre, radii = self._geometry(p, t)[1], self.radii
        else:
            pos, _, radii = self.obstacles(t, index)
            k = len(index)
            centre = _centre_distances(pos, p, np.empty((self.n_obstacles, k)), np.empty((self.n_obstacles, k)))
        return np.min(centre - radii.T, axis=0) - self.body_radius

    def inside_walls(self, p: np.ndarray) -> np.ndarray:
        """(N,) bool: each robot's disc (centre p (N, 2) m, radius L) lies inside the map's walls."""
        return inside_walls(p, self.map_bounds, self.body_radius)

    # ------------------------------------------------------------------- zones
    def speed_limit(self, p: np.ndarray, t: np.ndarray, reach: float | np.ndarray = 0.0,
                    obstacle_reach: float | np.ndarray = 0.0) -> np.ndarray:
        """v_max (N,) m/s: for each robot the lowest limit of any place within ``reach`` m of p (N, 2) m.

        Args:
            p: positions (N, 2), m. t: times (N,) s.
            reach: how far each robot may move before the limit is next evaluated, m (scalar or (N,)).
            obstacle_reach: how far any obstacle may move meanwhile, m (scalar or (N,); widens the crowd).
        """
        signed, centre = self._geometry(p, t)
        if self.n_obstacles and self.crowd_radius > 0.0:
            nearest = np.min(centre, axis=0)
        else:
            nearest = np.full(self.n, np.inf)
        n = self.n
        return speed_limits(signed, self._region_limits, self.default_limit, nearest, self.crowd_radius,
                            self.crowd_limit, np.broadcast_to(np.asarray(reach, dtype=float), (n,)),
                            np.broadcast_to(np.asarray(obstacle_reach, dtype=float), (n,)), np.empty(n))

    def _geometry(self, p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (R, N) m to the R regions and the distances (M, N) m of each
        robot's obstacle centres, kept for the last (p, t): the env, the filter and the
        observation ask about the same points with different reaches."""
        t = self._times(t)
        if np.shape(p) != (self.n, 2):
            raise ValueError(f"p must have shape ({self.n}, 2) (each robot's position, m), got shape {np.shape(p)}")
        key = self._geometry_key
        if key is not None and np.array_equal(key[0], p) and np.array_equal(key[1], t):
            return self._geometry_value
        signed = self._regions.signed_distances(p)
        centre = _centre_distances(self.obstacles(t)[0], p, self._centre_scratch, self._centre)
        self._geometry_key = (np.array(p, dtype=float), t.copy())
        self._geometry_value = (signed, centre)
        return self._geometry_value


def _centre_distances(pos: np.ndarray, p: np.ndarray, scratch: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Distances (M, k) m from points p (k, 2) to obstacle centres pos (k, M, 2), formed as
    World forms them, written into ``out`` (M, k) with ``scratch`` (M, k)."""
    np.subtract(pos[..., 0].T, p[:, 0], out=out)
    np.subtract(pos[..., 1].T, p[:, 1], out=scratch)
    return np.hypot(out, scratch, out=out)
