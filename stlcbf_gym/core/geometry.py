"""The world's geometry, written once for one point or N: polygons (the speed zones'
regions), the zone rule (METHOD.md §6), the movers' rose curves (METHOD.md §7) and the
walls' test.

:class:`~stlcbf_gym.world.World` (one robot) and
:class:`~stlcbf_gym.core.world.BatchWorld` (N robots) both call these; the polygon
queries and the zone rule are compiled passes over the points (a call for one point
costs about a microsecond), the rose curves numpy over any leading shape.
"""
from __future__ import annotations

import math

import numba
import numpy as np

#: m: a disc's barrier row (an obstacle's, the guided user's band and personal space),
#: ``d|p - c|^2/dt >= -k h``, is divided by ``2 max(|p - c|, CENTRE_RADIUS)`` to be in m/s:
#: the same half-space, with bounds that stay moderate at the centre, where the row's
#: normal shrinks to 0 (:mod:`~stlcbf_gym.core.rows`)
CENTRE_RADIUS = 1e-3


@numba.njit(cache=True, nogil=True)
def _polygon_queries(edges, p, inside, distance):
    """Ray-casting containment and boundary distance of points p (N, 2) m against the
    polygon's edges (E, 5) ``(a_x, a_y, d_x, d_y, |d|^2)``; writes inside (N,), distance (N,)."""
    for i in range(p.shape[0]):
        x, y = p[i, 0], p[i, 1]
        crossed = False
        best = math.inf
        for e in range(edges.shape[0]):
            ax, ay, dx, dy, dd = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3], edges[e, 4]
            by = ay + dy
            if (ay > y) != (by > y) and x < ax + (y - ay) * dx / dy:  # a horizontal edge never crosses
                crossed = not crossed
            s = min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / dd))
            best = min(best, math.hypot(x - ax - s * dx, y - ay - s * dy))
        inside[i] = crossed
        distance[i] = best


class Polygon:
    """A simple polygon with vertices (E, 2) m, queried at one point p (2,) (answers are a
    bool and floats) or at N points p (N, 2) (answers (N,) arrays)."""

    def __init__(self, vertices):
        self.vertices = np.asarray(vertices, dtype=float)
        pts = [tuple(map(float, v)) for v in self.vertices]
        self._edges = np.array([(ax, ay, bx - ax, by - ay, (bx - ax) ** 2 + (by - ay) ** 2)
                                for (ax, ay), (bx, by) in zip(pts, pts[1:] + pts[:1])])

    def _query(self, p):
        p = np.asarray(p, dtype=float)
        rows = p.reshape(-1, 2)
        inside, distance = np.empty(len(rows), dtype=np.bool_), np.empty(len(rows))
        _polygon_queries(self._edges, rows, inside, distance)
        return (bool(inside[0]), float(distance[0])) if p.ndim == 1 else (inside, distance)

    def contains(self, p):
        """Point-in-polygon by ray casting: bool for p (2,), (N,) bool for p (N, 2) m."""
        return self._query(p)[0]

    def boundary_distance(self, p):
        """Distance (m) from p (2,) or each of p (N, 2) to the polygon's boundary."""
        return self._query(p)[1]

    def signed_distance(self, p):
        """Signed distance (m) of p (2,) or each of p (N, 2): negative inside, positive outside."""
        inside, distance = self._query(p)
        if isinstance(inside, bool):
            return -distance if inside else distance
        return np.where(inside, -distance, distance)


@numba.njit(cache=True, nogil=True)
def _signed_distances(edges, starts, p, out):
    """Signed distances ``out`` (R, N) m of points p (N, 2) to R polygons whose edges are
    ``edges[starts[r]:starts[r + 1]]`` (rows as in :func:`_polygon_queries`)."""
    inside, distance = np.empty(p.shape[0], dtype=np.bool_), np.empty(p.shape[0])
    for r in range(len(starts) - 1):
        _polygon_queries(edges[starts[r]:starts[r + 1]], p, inside, distance)
        for i in range(p.shape[0]):
            out[r, i] = -distance[i] if inside[i] else distance[i]
    return out


class Regions:
    """The speed zones' regions (R polygons) queried together: :meth:`signed_distances`."""

    def __init__(self, polygons: list[Polygon]):
        self.polygons = list(polygons)
        edges = [poly._edges for poly in self.polygons]
        self._edges = np.vstack(edges) if edges else np.zeros((0, 5))
        self._starts = np.cumsum([0] + [len(e) for e in edges]).astype(np.int64)

    def signed_distances(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (R, N) m of points p (N, 2) m to every region (negative inside)."""
        p = np.asarray(p, dtype=float)
        return _signed_distances(self._edges, self._starts, p, np.empty((len(self.polygons), len(p))))


@numba.njit(cache=True, nogil=True)
def speed_limits(signed, region_limits, default_limit, nearest, crowd_radius, crowd_limit, reach, obstacle_reach,
                 out):
    """The zone rule for N points: ``out`` (N,) m/s, the lowest limit of any place within
    ``reach[i]`` m of point i.

    A region (its signed distances ``signed`` (R, N) m, limits ``region_limits`` (R,))
    applies where the reach disc touches it (the closed region); the default applies
    unless the disc lies strictly inside a region (a boundary point is in both zones);
    the crowd limit applies where the nearest obstacle centre (``nearest`` (N,) m, inf for
    none) is closer than ``crowd_radius + reach + obstacle_reach`` (the obstacles' reach
    (N,) m widens the crowd). Returns ``out``.
    """
    for i in range(out.shape[0]):
        limit = math.inf
        fully_inside_region = False
        for r in range(signed.shape[0]):
            if signed[r, i] <= reach[i]:
                limit = min(limit, region_limits[r])
            if signed[r, i] < -reach[i]:
                fully_inside_region = True
        if not fully_inside_region:
            limit = min(limit, default_limit)
        if nearest[i] < crowd_radius + reach[i] + obstacle_reach[i]:
            limit = min(limit, crowd_limit)
        out[i] = limit
    return out


def rose(centre, amplitude, amp_speed, petals, angular_speed, phase, t):
    """Movers on rose curves at time t s (METHOD.md §7), complex ``x + iy``, any leading shape:
    ``p = c + a cos(ks) e^{is}``, ``dp/dt = a w e^{is} (i cos(ks) - k sin(ks))``, s = w t + phase.

    Args: centre (complex), amplitude a m, amp_speed ``a w`` m/s, petals k, angular_speed w
    rad/s, phase rad, t s, all broadcast together. Returns (positions, velocities), complex.
    """
    s = angular_speed * t + phase
    e = np.exp(1j * s)
    ks = petals * s
    ck = np.cos(ks)
    return centre + amplitude * ck * e, amp_speed * e * (1j * ck - petals * np.sin(ks))


def inside_walls(p: np.ndarray, bounds: tuple[float, float, float, float], body_radius: float) -> np.ndarray:
    """Whether the robot's disc (centre p (..., 2) m, radius ``body_radius`` m) lies inside
    the walls ``bounds = (x_low, x_high, y_low, y_high)`` m: bool (...,)."""
    x0, x1, y0, y1 = bounds
    x, y = (float(p[0]), float(p[1])) if np.ndim(p) == 1 else (p[..., 0], p[..., 1])  # one point: plain floats
    return (x0 + body_radius <= x) & (x <= x1 - body_radius) & (y0 + body_radius <= y) & (y <= y1 - body_radius)
