"""Scenario: typed, validated description of one navigation problem, loaded from YAML.

A scenario holds the named places, the STL mission as text, the robot, the speed
zones, the obstacles, the filter parameters, ``dt`` and the horizon. Files are read
with a ``yaml.SafeLoader`` that refuses duplicate keys (``config_files``) and validated
on load: every bad value raises :class:`ScenarioError`, whose message names the field,
the value given and what is allowed. No number may be NaN or infinite. Validation is
done with pydantic models (``extra="forbid"``, so unknown keys are errors too), plus
cross-field checks that pydantic cannot express (the formula parses, its places exist,
the horizon covers it, goals are clear of obstacles, ...).

Units: metres, seconds, radians; speeds m/s; wheel speeds rad/s.
"""
from __future__ import annotations

import math
import os
import sys
import warnings
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from .config_files import format_validation_errors, read_yaml_mapping
from .names import NAME_RULE, is_safe_name
from .stl import Formula, Predicate, STLParseError, parse, tasks

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]


class ScenarioError(ValueError):
    """A scenario file or dict is invalid; the message names the field and the allowed range."""


class ScenarioWarning(UserWarning):
    """A valid scenario in which one of the filter's guarantees cannot hold (the message
    says which, and the fields that decide it)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


#: Limits that keep the arithmetic far from overflow (float32 observations, the QP's
#: rows scaled by u_max): coordinates within 1e6 m, wheel speeds within 1e5 rad/s, and
#: episodes of at most 1e8 steps.
MAX_COORDINATE = 1e6
MAX_WHEEL_SPEED = 1e5
MAX_STEPS = 1e8


class Interval(_Model):
    """A closed interval ``[low, high]`` with ``low < high``."""

    low: float
    high: float

    @model_validator(mode="before")
    @classmethod
    def _from_pair(cls, value):
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise ValueError(f"an interval is a pair [low, high], got {len(value)} numbers")
            return {"low": value[0], "high": value[1]}
        return value

    @model_validator(mode="after")
    def _ordered(self):
        if not self.low < self.high:
            raise ValueError(f"interval [{self.low}, {self.high}] must have low < high")
        return self

    def contains(self, v: float) -> bool:
        return self.low <= v <= self.high


class MapSpec(_Model):
    """Rectangular map; its four sides are walls the robot may not cross.

    Attributes:
        x, y: extent along each axis, m.
    """

    x: Interval
    y: Interval

    @model_validator(mode="after")
    def _bounded(self):
        for axis in ("x", "y"):
            iv = getattr(self, axis)
            if max(abs(iv.low), abs(iv.high)) > MAX_COORDINATE:
                raise ValueError(f"field '{axis}' = [{iv.low}, {iv.high}] must lie within "
                                 f"[-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] m")
        return self

    def contains(self, p, margin: float = 0.0) -> bool:
        return self.x.low + margin <= p[0] <= self.x.high - margin and self.y.low + margin <= p[1] <= self.y.high - margin


class RobotSpec(_Model):
    """Robot parameters (METHOD.md §1).

    Attributes:
        wheel_radius: R, m. body_radius: L, m. u_max: wheel-speed bound, rad/s.
        start_place: the place the robot starts at. start_heading: initial theta, rad.
        start_perturbation: half-width of a uniform box (m) around the start position,
            drawn on reset from the env's seeded generator (0 = none).
        twist_scale: scale of the normalised action ``[-1, 1]^3`` to a world twist
            ``(v_x, v_y, omega)`` in (m/s, m/s, rad/s).
    """

    wheel_radius: PositiveFloat = 0.02
    body_radius: PositiveFloat = 0.2
    u_max: Annotated[float, Field(gt=0, le=MAX_WHEEL_SPEED)] = 200.0
    start_place: str
    start_heading: float = 0.0
    start_perturbation: NonNegativeFloat = 0.0
    twist_scale: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = (3.0, 3.0, 1.0)


class Region(_Model):
    """A polygonal speed zone (e.g. the corridor).

    Attributes:
        name: label. polygon: vertices (>= 3 distinct), m, in order; a last vertex equal
            to the first (a closed ring, as many tools write it) is dropped.
        limit: v_max inside, m/s.
        obstacle_free: random placement keeps obstacles (and their crowd) out of it.
    """

    name: str
    polygon: Annotated[list[Point], Field(min_length=3)]
    limit: PositiveFloat
    obstacle_free: bool = True

    @model_validator(mode="before")
    @classmethod
    def _open_ring(cls, value):
        ring = value.get("polygon") if isinstance(value, dict) else None
        if isinstance(ring, list) and len(ring) > 3 and ring[0] == ring[-1]:
            value = {**value, "polygon": ring[:-1]}
        return value

    @model_validator(mode="after")
    def _proper(self):
        pts = self.polygon
        for i, (a, b) in enumerate(zip(pts, pts[1:] + pts[:1])):
            if a == b:
                raise ValueError(f"field 'polygon': vertices {i} and {(i + 1) % len(pts)} are the same point {list(a)}")
        edges = list(zip(pts, pts[1:] + pts[:1]))
        for i in range(len(edges)):
            for j in range(i + 2, len(edges) - (1 if i == 0 else 0)):  # edges that share no vertex
                if _segments_meet(*edges[i], *edges[j]):
                    raise ValueError(f"field 'polygon' = {[list(p) for p in pts]} crosses itself: edges {i} and "
                                     f"{j} meet (the vertices must go round the zone once, in order)")
        area = 0.5 * abs(sum(ax * by - bx * ay for (ax, ay), (bx, by) in edges))
        if area <= 1e-9:
            raise ValueError(f"field 'polygon' = {[list(p) for p in pts]} encloses no area (collinear vertices)")
        return self


def _segments_meet(a, b, c, d) -> bool:
    """Whether the closed segments ab and cd (points (2,)) have a point in common."""
    def side(p, q, r):  # the sign of the turn p -> q -> r
        cross = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (cross > 0) - (cross < 0)

    def within(p, q, r):  # r, on the line pq, lies on the segment
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    s1, s2, s3, s4 = side(a, b, c), side(a, b, d), side(c, d, a), side(c, d, b)
    if s1 * s2 < 0 and s3 * s4 < 0:
        return True
    return any(s == 0 and within(p, q, r) for s, (p, q, r) in
               ((s1, (a, b, c)), (s2, (a, b, d)), (s3, (c, d, a)), (s4, (c, d, b))))


class Crowd(_Model):
    """Crowded area: within ``radius`` (m, from an obstacle's centre) the limit is ``limit`` m/s."""

    radius: PositiveFloat
    limit: PositiveFloat


class ZonesSpec(_Model):
    """Speed zones (METHOD.md §6). Regions override the default; the crowd and
    overlapping regions combine by the minimum."""

    default_limit: PositiveFloat
    crowd: Crowd | None = None
    regions: list[Region] = []


class StaticObstacle(_Model):
    """A circle. centre: m. radius: m."""

    center: Point
    radius: PositiveFloat


class MovingObstacle(_Model):
    """A person on a rhodonea curve: with ``s = angular_speed * t + phase``,
    ``p(t) = center + amplitude * cos(petals * s) * [cos s, sin s]`` (METHOD.md §7).

    Attributes:
        center: m. amplitude: m. petals: k (>0). angular_speed: rad/s. phase: rad. radius: m.
    """

    center: Point
    amplitude: NonNegativeFloat
    petals: PositiveFloat
    angular_speed: float
    phase: float = 0.0
    radius: PositiveFloat


class RandomPlacement(_Model):
    """Bounds of the seeded random placement drawn on every ``reset``.

    Centres are uniform in ``region``; radius, amplitude and angular speed uniform in
    their intervals, petals uniform among ``petals``, phases uniform in [0, 2 pi).
    A draw is rejected (and redrawn) when the obstacle's whole sweep, plus ``clearance``
    and the body radius, would reach a goal or any start in the start's perturbation
    box, or, plus the crowd radius and ``clearance``, an obstacle-free region. The
    people's defaults are the randomised station's (``configs/train_station_random.yaml``):
    at most ``1.2 * 0.25 * 3`` = 0.9 m/s, slower than the robot can move away near people
    at the station's limits (:class:`ScenarioWarning`).
    """

    region: MapSpec
    n_static: Annotated[int, Field(ge=0)] = 3
    n_moving: Annotated[int, Field(ge=0)] = 3
    radius: Interval = Interval(low=0.25, high=0.35)
    amplitude: Interval = Interval(low=0.8, high=1.2)
    petals: Annotated[list[PositiveFloat], Field(min_length=1)] = [2.0, 3.0]
    angular_speed: Interval = Interval(low=0.15, high=0.25)
    clearance: NonNegativeFloat = 0.5


class ObstaclesSpec(_Model):
    """Obstacles: the listed ones (``placement: fixed``) or seeded draws (``random``)."""

    placement: Literal["fixed", "random"] = "fixed"
    static: list[StaticObstacle] = []
    moving: list[MovingObstacle] = []
    random: RandomPlacement | None = None


class FilterSpec(_Model):
    """Safety-filter parameters (METHOD.md §3-5).

    Attributes:
        k_alpha: alpha(b) = k_alpha * b, 1/s.
        eta: smooth-minimum sharpness, 1/m.
        b0: barrier margin at each (re)build, gamma_0 = h(x(t_k)) - b0, m.
        P_i: initial percentage, [0.5, 1). P_r: reduction percentage, (0, 0.2).
        P_c_floor: P_i - P_r * P_c never goes below this, (0, P_i].
        polygon_sides: sides of the polygon inscribed in the speed circle, [4, 1024] (at
            1024 the polygon is within 5e-6 of the circle; more sides only add rows).
        k_obstacle: obstacle CBF gain, 1/s. obstacle_margin: extra clearance, m.
        k_wall: wall CBF gain, 1/s.
        tightening: every hard constraint is tightened by this much (in its own units,
            m/s after row normalisation) so that an accepted solution holds with room;
            below the slowest zone's speed polygon, and small enough that the opposite
            walls' tightened rows can hold together (:func:`check_tightening`).
        feasibility_tol: a solution counts only if no hard constraint is violated by more,
            [1e-9, 1e-3] (m/s, rad/s for the wheel rows): a larger one would accept inputs
            that break a speed limit or a barrier by more than rounding; a smaller one
            than the exact solver's own tolerance (1e-9) would reject correctly solved
            points for their rounding.
        slack_weight: weight of the STL slack when the STL constraint is relaxed.
        solver: ``"osqp"`` (OSQP, with the exact active-set solver deciding whenever OSQP
            does not deliver an accepted solution) or ``"exact"`` (the active-set solver alone).
        stall_time: s, (0, 60]: a robot stopped short of its active goal for this long is
            reported ``stalled`` (:mod:`stlcbf_gym.core.stall`). stall_speed: m/s, (0, 1]:
            below this planar speed it counts as stopped.
        stall_escape: add a tangential bias to the reference of a stalled robot, around
            the obstacle that blocks it (off by default: the paper's filter).
        escape_speed: m/s, (0, 3]: the bias's magnitude.
    """

    k_alpha: PositiveFloat = 1.0
    eta: PositiveFloat = 20.0
    b0: PositiveFloat = 0.5
    P_i: Annotated[float, Field(ge=0.5, lt=1.0)] = 0.9
    P_r: Annotated[float, Field(gt=0.0, lt=0.2)] = 0.025
    P_c_floor: PositiveFloat = 0.5
    polygon_sides: Annotated[int, Field(ge=4, le=1024)] = 32
    k_obstacle: PositiveFloat = 2.0
    obstacle_margin: NonNegativeFloat = 0.05
    k_wall: PositiveFloat = 2.0
    tightening: NonNegativeFloat = 1e-5
    feasibility_tol: Annotated[float, Field(ge=1e-9, le=1e-3)] = 1e-6
    slack_weight: PositiveFloat = 100.0
    solver: Literal["osqp", "exact"] = "osqp"
    stall_time: Annotated[float, Field(gt=0.0, le=60.0)] = 1.0
    stall_speed: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05
    stall_escape: bool = False
    escape_speed: Annotated[float, Field(gt=0.0, le=3.0)] = 0.5

    @model_validator(mode="after")
    def _floor(self):
        if self.P_c_floor > self.P_i:
            raise ValueError(f"field 'P_c_floor' = {self.P_c_floor} must lie in (0, P_i = {self.P_i}]")
        return self


class ObservationSpec(_Model):
    """k_nearest: how many nearest obstacles the observation lists."""

    k_nearest: Annotated[int, Field(ge=0, le=16)] = 3


class Hesitation(_Model):
    """The user's seeded hesitations: stops that start as a Poisson process of ``rate``
    per second and last a time uniform in ``duration`` (s). ``rate: 0`` (the default)
    never hesitates."""

    rate: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0
    duration: Interval = Interval(low=2.0, high=5.0)

    @model_validator(mode="after")
    def _positive(self):
        if self.duration.low <= 0.0:
            raise ValueError(f"field 'duration' = [{self.duration.low}, {self.duration.high}] s must have low > 0")
        return self


class UserSpec(_Model):
    """The guided user (METHOD.md §11): a person who follows the robot
    (:mod:`stlcbf_gym.core.user` documents the model) and the QP rows that keep them in
    the camera's view and within the distance band.

    Attributes:
        start: the user's start relative to the robot's start pose, in the robot's frame
            (x along the heading, the camera's axis), m. Default 1.5 m ahead of the
            camera, at the comfort distance; a start out of view makes the robot turn to
            the user first, through the emergency rung (the view rows cannot all hold).
        body_radius: the person's disc, m (kept off the static obstacles and the walls).
        personal_space: the user as an obstacle for the robot: the robot keeps
            ``L + personal_space + filter.obstacle_margin`` m from the user's centre, and
            a robot disc within ``personal_space`` of the centre is a collision.
        speed_max: walking speed bound, m/s, in (0, 3].
        comfort_distance: the user walks to the point this far from the robot, m.
        gain: desired walking speed per metre from that point, 1/s.
        reaction_time: time constant of the user's first-order velocity lag, s (0: none).
        hesitation: seeded stops (:class:`Hesitation`).
        fov_half_angle_deg: the camera's half-angle alpha, degrees, in (0, 90).
        k_fov: the field-of-view CBF gain, 1/s. k_band: the distance-band CBF gain, 1/s.
        d_min, d_max: the distance band, m, ``0 <= d_min < d_max``.
        view_and_band_rows: the filter adds the field-of-view and band rows (False: the
            user walks and counts as an obstacle, but the robot ignores view and band).
    """

    start: Point = (1.5, 0.0)
    body_radius: PositiveFloat = 0.25
    personal_space: PositiveFloat = 0.4
    speed_max: Annotated[float, Field(gt=0.0, le=3.0)] = 1.3
    comfort_distance: PositiveFloat = 1.5
    gain: PositiveFloat = 1.0
    reaction_time: NonNegativeFloat = 0.5
    hesitation: Hesitation = Hesitation()
    fov_half_angle_deg: Annotated[float, Field(gt=0.0, lt=90.0)] = 60.0
    k_fov: PositiveFloat = 1.0
    k_band: PositiveFloat = 1.0
    d_min: NonNegativeFloat = 0.8
    d_max: PositiveFloat = 2.5
    view_and_band_rows: bool = True

    @model_validator(mode="after")
    def _band(self):
        if not self.d_min < self.d_max:
            raise ValueError(f"field 'd_min' = {self.d_min} m must be < field 'd_max' = {self.d_max} m")
        if not self.d_min <= self.comfort_distance <= self.d_max:
            raise ValueError(f"field 'comfort_distance' = {self.comfort_distance} m must lie in the band "
                             f"[d_min, d_max] = [{self.d_min}, {self.d_max}] m")
        return self


def _file_name(name: str) -> str:
    if not is_safe_name(name):
        raise ValueError(f"must be one safe file-name component (it names the results folder): {NAME_RULE}")
    return name


class Scenario(_Model):
    """One navigation problem. See the module docstring and ``configs/train_station.yaml``.

    Attributes:
        name: label, also part of the results folder's name (:data:`names.NAME_RULE`).
        dt: control step, s. horizon: episode length, s (>= the formula's).
        map, robot, places (name -> (x, y) m), formula (STL text), zones, obstacles,
        filter, observation, user (None: no guided user, the paper's setting).
    """

    name: Annotated[str, AfterValidator(_file_name)]
    dt: Annotated[float, Field(gt=0, le=0.5)]
    horizon: PositiveFloat
    map: MapSpec
    robot: RobotSpec
    places: Annotated[dict[str, Point], Field(min_length=1)]
    formula: str
    zones: ZonesSpec
    obstacles: ObstaclesSpec = ObstaclesSpec()
    filter: FilterSpec = FilterSpec()
    observation: ObservationSpec = ObservationSpec()
    user: UserSpec | None = None

    _formula: Formula = PrivateAttr()

    @model_validator(mode="after")
    def _cross_checks(self):
        try:
            formula = parse(self.formula)
        except STLParseError as err:
            raise ValueError(f"field 'formula': {err}") from None
        try:
            m = self.map
            check_reach_tolerances(formula, max(abs(m.x.low), abs(m.x.high), abs(m.y.low), abs(m.y.high)),
                                   max([self.zones.default_limit] + [r.limit for r in self.zones.regions]), self.dt)
        except ValueError as err:
            raise ValueError(f"field 'formula': {err}") from None
        unknown = sorted(formula.places() - set(self.places))
        if unknown:
            raise ValueError(
                f"field 'formula' uses place(s) {unknown} that 'places' does not define (defined: {sorted(self.places)})"
            )
        if self.horizon < formula.horizon:
            raise ValueError(
                f"field 'horizon' = {self.horizon} s is shorter than the formula's horizon {formula.horizon} s"
            )
        if self.horizon / self.dt > MAX_STEPS:
            raise ValueError(f"fields 'horizon' = {self.horizon} s and 'dt' = {self.dt} s make "
                             f"{self.horizon / self.dt:.3g} steps; at most {MAX_STEPS:g} are allowed")
        if self.robot.start_place not in self.places:
            raise ValueError(
                f"field 'robot.start_place' = {self.robot.start_place!r} is not in 'places' ({sorted(self.places)})"
            )
        L = self.robot.body_radius
        m = self.map
        check_places_in_map(self.places, (m.x.low, m.x.high, m.y.low, m.y.high), L, self.filter.obstacle_margin)
        start, half = self.places[self.robot.start_place], self.robot.start_perturbation
        room = min(start[0] - self.map.x.low, self.map.x.high - start[0],
                   start[1] - self.map.y.low, self.map.y.high - start[1]) - L
        if half > room:
            raise ValueError(f"field 'robot.start_perturbation' = {half} m can start the robot outside the map: "
                             f"the start {list(start)} leaves room for at most {max(room, 0.0):.4g} m")
        _check_places_clear_of_obstacles(self)
        obs = self.obstacles
        if obs.placement == "random" and obs.random is None:
            raise ValueError("field 'obstacles.random' is required when 'obstacles.placement' is 'random'")
        if obs.placement == "fixed" and obs.random is not None:
            raise ValueError("field 'obstacles.random' is for 'obstacles.placement: random'; with 'fixed' the "
                             "obstacles are those listed under 'static' and 'moving' (it would be ignored)")
        if obs.placement == "random" and (obs.static or obs.moving):
            raise ValueError("fields 'obstacles.static' and 'obstacles.moving' are for 'obstacles.placement: fixed';"
                             " with 'random' the obstacles are drawn from 'obstacles.random' (they would be ignored)")
        _check_obstacles_reach_the_map(self)
        if obs.placement == "random":
            region, m = obs.random.region, self.map
            if not (m.x.low <= region.x.low and region.x.high <= m.x.high
                    and m.y.low <= region.y.low and region.y.high <= m.y.high):
                raise ValueError(f"field 'obstacles.random.region' = x {[region.x.low, region.x.high]}, y "
                                 f"{[region.y.low, region.y.high]} m must lie inside the map x "
                                 f"{[m.x.low, m.x.high]}, y {[m.y.low, m.y.high]} m")
        if self.robot.wheel_radius * self.robot.u_max < max(
            [self.zones.default_limit] + [r.limit for r in self.zones.regions]
        ):
            raise ValueError(
                f"field 'robot.u_max' = {self.robot.u_max} rad/s cannot reach the highest speed limit in every "
                f"direction: need u_max >= limit / wheel_radius"
            )
        _check_dt_against_margins(self)
        check_tightening(self.filter, self.zones, self.robot.u_max, L, (m.x.low, m.x.high, m.y.low, m.y.high))
        _warn_if_people_outrun_the_robot(self)
        if self.user is not None:
            _check_user_start(self)
        object.__setattr__(self, "_formula", formula)
        return self

    @property
    def stl(self) -> Formula:
        """The parsed mission formula."""
        return self._formula

    @property
    def tasks(self) -> tuple[Formula, ...]:
        """The temporal tasks of the top-level conjunction."""
        return tasks(self._formula)

    def place(self, name: str) -> np.ndarray:
        """Position of a named place, shape (2,), m."""
        return np.asarray(self.places[name], dtype=float)

    def with_solver(self, solver: Literal["osqp", "exact"]) -> "Scenario":
        """This scenario with the filter's QP solver ``solver`` (everything else the same)."""
        return self.model_copy(update={"filter": self.filter.model_copy(update={"solver": solver})})

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> "Scenario":
        """Validate a plain dict (as read from YAML); raise :class:`ScenarioError`."""
        if not isinstance(data, dict):
            raise ScenarioError(f"scenario {source}: expected a mapping at the top level, got {type(data).__name__}")
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise ScenarioError(f"scenario {source}:\n" + format_validation_errors(err, cls)) from None


def place_boxes(places: dict[str, Point], start_place: str | None, start_perturbation: float):
    """Where the robot may stand at each place: names (n,), centres (n, 2) m, half-widths (n,) m.

    The start place is the box of half-width ``start_perturbation`` that ``reset`` draws
    the start from; every other place (a goal) is a point (half-width 0).
    """
    names = list(places)
    centres = np.array([places[n] for n in names], dtype=float).reshape(-1, 2)
    half = np.array([start_perturbation if n == start_place else 0.0 for n in names], dtype=float)
    return names, centres, half


def box_distance(point, centres: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance (m) from ``point`` (2,) to each axis-aligned square of centre ``centres``
    (n, 2) and half-width ``half`` (n,), 0 inside: the exact worst case over the square."""
    gap = np.maximum(np.abs(np.asarray(point, dtype=float) - centres) - half[:, None], 0.0)
    return np.hypot(gap[:, 0], gap[:, 1])


def user_start_box(sc: "Scenario") -> tuple[np.ndarray, float]:
    """Where the guided user may start: the centre (2,) m (the start place plus
    ``user.start`` turned by the start heading) and the half-width (m) of its box (the
    robot's start perturbation moves the user with the robot)."""
    c, s = math.cos(sc.robot.start_heading), math.sin(sc.robot.start_heading)
    dx, dy = sc.user.start
    x, y = sc.places[sc.robot.start_place]
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy]), sc.robot.start_perturbation


def _check_user_start(sc: "Scenario") -> None:
    """Reject a user start outside the map, inside the robot's keep-out or on a listed obstacle."""
    u = sc.user
    centre, half = user_start_box(sc)
    r = u.body_radius
    if not sc.map.contains(centre, margin=r + half):
        raise ValueError(f"field 'user.start' = {list(u.start)} m puts the user at {centre.tolist()} m, within "
                         f"{r + half:.4g} m (user body radius plus start perturbation) of the walls or outside the map")
    distance = math.hypot(*u.start)
    need = sc.robot.body_radius + u.personal_space
    if distance <= need:
        raise ValueError(f"field 'user.start' = {list(u.start)} m is {distance:.4g} m from the robot: it must be "
                         f"> robot.body_radius + user.personal_space = {need:.4g} m")
    keep_out = need + sc.filter.obstacle_margin
    if u.comfort_distance <= keep_out:
        raise ValueError(f"field 'user.comfort_distance' = {u.comfort_distance} m must be > robot.body_radius + "
                         f"user.personal_space + filter.obstacle_margin = {keep_out:.4g} m (else the user walks "
                         f"into the robot's keep-out)")
    obstacles = [(f"obstacles.static[{i}]", o.center, o.radius) for i, o in enumerate(sc.obstacles.static)]
    obstacles += [(f"obstacles.moving[{i}]", o.center, o.radius + o.amplitude) for i, o in enumerate(sc.obstacles.moving)]
    for name, c, reach in obstacles:
        gap = float(box_distance(c, centre[None], np.array([half]))[0]) - reach - r
        if gap <= 0.0:
            raise ValueError(f"field 'user.start' = {list(u.start)} m can put the user on '{name}' "
                             f"(centre {list(c)}, reach {reach:.3g} m): worst-case gap {gap:.3g} m, must be > 0")


def check_places_in_map(places: dict, map_bounds: tuple[float, float, float, float], L: float, margin: float,
                        prefix: str = "filter.") -> None:
    """ValueError unless every place (name -> (x, y) m) lies within the map ``(x_low,
    x_high, y_low, y_high)`` less ``L + margin`` (m; the robot keeps that far from the
    walls), or where no point does; ``prefix`` the fields' names' (``filter.`` in a scenario)."""
    x_low, x_high, y_low, y_high = map_bounds
    keep = L + margin  # the walls keep the obstacles' margin
    half = min(x_high - x_low, y_high - y_low) / 2.0
    if keep >= half:  # the body radius alone, or with the margin
        field, value, bound = (("robot.body_radius", L, half) if L >= half else
                               (f"{prefix}obstacle_margin", margin, half - L))
        raise ValueError(
            f"field '{field}' = {value} m leaves no room in the map ({x_high - x_low:g} m x {y_high - y_low:g} m): "
            f"the robot keeps body radius {L} m + obstacle_margin {margin} m from each wall, so it must be "
            f"< {bound:.4g} m"
        )
    for name, p in places.items():
        if not (x_low + keep <= p[0] <= x_high - keep and y_low + keep <= p[1] <= y_high - keep):
            raise ValueError(
                f"field 'places.{name}' = {[float(v) for v in p]} lies outside the map x in [{x_low + keep:.4g}, "
                f"{x_high - keep:.4g}], y in [{y_low + keep:.4g}, {y_high - keep:.4g}] "
                f"(map less body radius and {prefix}obstacle_margin: the robot keeps that far from the walls)"
            )


def _check_obstacles_reach_the_map(sc: "Scenario") -> None:
    """Reject a listed obstacle whose disc, grown by its path's reach (``amplitude``),
    lies wholly outside the map: it could never meet the robot (a typo, such as
    ``[100, 10]`` for ``[10, 10]``, would silently remove it)."""
    m = sc.map
    for kind, obstacles in (("static", sc.obstacles.static), ("moving", sc.obstacles.moving)):
        for i, ob in enumerate(obstacles):
            reach = ob.radius + getattr(ob, "amplitude", 0.0)
            x, y = ob.center
            gap = math.hypot(max(m.x.low - x, 0.0, x - m.x.high), max(m.y.low - y, 0.0, y - m.y.high))
            if gap >= reach:
                raise ValueError(
                    f"field 'obstacles.{kind}[{i}]' (centre {list(ob.center)}, radius {ob.radius} m, path reach "
                    f"{reach - ob.radius:.3g} m) lies wholly outside the map x in [{m.x.low:g}, {m.x.high:g}], "
                    f"y in [{m.y.low:g}, {m.y.high:g}] ({gap:.3g} m from it): it can never meet the robot"
                )


def _check_places_clear_of_obstacles(sc: "Scenario") -> None:
    """Reject a listed obstacle that can touch the robot at a place.

    A person's whole path lies within ``amplitude`` of its centre (``|cos(k s)| <= 1``),
    so every place must be clear of that disc grown by the obstacle's radius and the body
    radius ``L``: the robot may wait at a place for as long as it likes, and every start
    that ``robot.start_perturbation`` can draw is clear of every obstacle at every time
    (at ``t = 0`` included). The start is checked over its whole perturbation box, exactly.
    """
    L = sc.robot.body_radius
    names, centres, half = place_boxes(sc.places, sc.robot.start_place, sc.robot.start_perturbation)
    for kind, obstacles in (("static", sc.obstacles.static), ("moving", sc.obstacles.moving)):
        for i, ob in enumerate(obstacles):
            reach = ob.radius + getattr(ob, "amplitude", 0.0)
            clearance = box_distance(ob.center, centres, half) - reach - L
            bad = np.flatnonzero(clearance <= 0.0)
            if not len(bad):
                continue
            j = int(bad[0])
            where = f"'places.{names[j]}' = {list(sc.places[names[j]])}"
            if half[j] > 0.0:
                where = f"a start within 'robot.start_perturbation' = {half[j]} m of {where}"
            raise ValueError(
                f"field 'obstacles.{kind}[{i}]' (centre {list(ob.center)}, radius {ob.radius} m, path reach "
                f"{reach - ob.radius:.3g} m) covers {where}: worst-case clearance {clearance[j]:.3g} m with "
                f"body radius {L} m; the clearance must be > 0 m"
            )


def check_reach_tolerances(formula: Formula, coordinate_bound: float, v_max: float, dt: float) -> None:
    """ValueError unless every ``dist(place) <= eps`` (or ``<``) of ``formula`` has ``eps``
    at least the resolution of one step, ``2^-52 (C + v_max dt)`` m.

    A step moves the robot by at most ``v_max dt`` m (``v_max``: the highest speed limit,
    m/s; ``dt``: s) from coordinates of at most ``C = coordinate_bound`` m in magnitude.
    Float64 spaces numbers of that size at most ``2^-52 (C + v_max dt)`` apart, and one
    step's rounding is of that order: a tolerance below it can be met only by the luck of
    the rounding, never by steering. It also rules out ``eps = 0`` (the barrier needs
    ``h_opt = eps > 0``). Tolerances above it are accepted even where a step at full
    speed is longer than the goal disc: the robot may slow down.
    """
    bound = 2.0**-52 * (coordinate_bound + v_max * dt)
    tight = sorted({str(pred) for pred in _predicates(formula) if pred.is_upper_bound and pred.threshold < bound})
    if tight:
        raise ValueError(f"the tolerance eps of {tight} must be > 0 m and at least {bound:.3g} m, what one step "
                         f"resolves: 2^-52 (C + v_max dt) with coordinates up to C = {coordinate_bound:g} m, "
                         f"v_max = {v_max:g} m/s and dt = {dt:g} s; below it only rounding, not steering, "
                         f"can meet it")


def _predicates(formula: Formula) -> list[Predicate]:
    """Every predicate in a formula tree."""
    if isinstance(formula, Predicate):
        return [formula]
    children = [getattr(formula, name) for name in ("child", "left", "right") if hasattr(formula, name)]
    children += list(getattr(formula, "children", ()))
    return [pred for child in children for pred in _predicates(child)]


def discrete_time_bounds(sc: "Scenario", margin: float | None = None) -> dict:
    """:func:`step_bounds` of a scenario (its robot turns at up to ``twist_scale[2]``)."""
    return step_bounds(*_step_args(sc), margin)


def _step_args(sc: "Scenario") -> tuple:
    """:func:`step_bounds`' arguments for a scenario, up to ``margin``."""
    m = sc.map
    return (sc.dt, sc.filter, sc.zones, sc.obstacles, sc.robot.body_radius, sc.robot.twist_scale[2],
            (m.x.low, m.x.high, m.y.low, m.y.high))


def step_bounds(dt: float, params: "FilterSpec", zones: "ZonesSpec", obs: "ObstaclesSpec", L: float, turn: float,
                map_bounds: tuple[float, float, float, float], margin: float | None = None) -> dict:
    """The quantities behind :func:`check_step` (SI units), for a step ``dt`` (s), the
    filter's ``params``, the zones and obstacles, the robot's body radius ``L`` (m) and
    largest turn rate ``turn`` (rad/s) in a map ``(x_low, x_high, y_low, y_high)`` (m).

    Returns ``gains`` (name -> 1/s), ``obstacle_accel`` (largest |p''| of a person,
    ``a w^2 (1 + k^2)``, m/s^2; 0 where a wall's drift is the larger), ``robot_speed``
    (largest speed near an obstacle, or near a wall where a wall's drift is the larger, m/s),
    ``robot_turn`` (``turn``, rad/s), ``step_error`` (the second-order drift per step at
    ``dt``, m: the larger of an obstacle's and a wall's)
    ``dt_max`` (the largest dt that passes, s: 0 where none does) and ``drift_source``
    (``"people"`` or ``"wall"``, whose drift ``step_error`` is); for
    ``params.obstacle_margin`` = ``margin`` where given (m).
    """
    margin = params.obstacle_margin if margin is None else margin
    gains = {"k_alpha": params.k_alpha, "k_obstacle": params.k_obstacle, "k_wall": params.k_wall}
    if obs.placement == "random" and obs.random is not None:
        r = obs.random
        w = max(abs(r.angular_speed.low), abs(r.angular_speed.high))
        accel = r.amplitude.high * w**2 * (1.0 + max(r.petals) ** 2) if r.n_moving else 0.0
        r_max, any_obstacle = r.radius.high, r.n_static + r.n_moving > 0
    else:
        accel = max([m.amplitude * m.angular_speed**2 * (1.0 + m.petals**2) for m in obs.moving], default=0.0)
        r_max = max([o.radius for o in obs.static] + [o.radius for o in obs.moving], default=0.0)
        any_obstacle = bool(obs.static or obs.moving)
    highest = max([zones.default_limit] + [reg.limit for reg in zones.regions])
    near = L + r_max + margin
    speed = zones.crowd.limit if zones.crowd is not None and zones.crowd.radius >= near else highest
    person = (accel + speed * turn) / 2.0 if any_obstacle else 0.0  # m / s^2
    # At a wall, the robot's own arc at the highest limit it can have near one: the default
    # zone's, or a region's once it comes within reach of a wall (its vertex nearest the
    # wall lines within L, two margins - the band where a wall row can be crossed - and
    # one step at the highest limit): a region counts from the step ``counts_from`` on.
    x_low, x_high, y_low, y_high = map_bounds
    counts_from: dict[float, float] = {}  # a region's limit -> the step (s) from which it counts
    for reg in zones.regions:
        gap = min(min(x - x_low, x_high - x, y - y_low, y_high - y) for x, y in reg.polygon)
        start = max(0.0, (gap - L - 2.0 * margin) / highest)
        counts_from[reg.limit] = min(counts_from.get(reg.limit, math.inf), start)

    def terms(dt: float) -> tuple[float, float, float]:
        """(drift m/s^2, person accel m/s^2, robot speed m/s) at step dt: the larger of a person's and a wall's."""
        wall = max([zones.default_limit] + [v for v, t in counts_from.items() if dt >= t])
        return (person, accel, speed) if person >= wall * turn / 2.0 else (wall * turn / 2.0, 0.0, wall)

    drift, accel, speed = terms(dt)
    source = "people" if drift == person and any_obstacle else "wall"
    # the largest dt that passes: the drift is a step function of dt, constant between the
    # steps where another region starts to count, and the step error drift dt^2 grows with dt
    dt_max = min(1.0 / g for g in gains.values())
    edges = sorted({0.0, *counts_from.values()})
    for lo, hi in zip(edges, edges[1:] + [math.inf]):
        d = terms(lo)[0]
        fits = math.sqrt(margin / d) if d > 0.0 else math.inf
        if fits < lo:
            break
        passes = fits if fits < hi else math.nextafter(hi, 0.0)  # from hi on the next region counts
        if fits < hi:
            break
    dt_max = min(dt_max, passes)
    return {"gains": gains, "obstacle_accel": accel, "robot_speed": speed, "robot_turn": turn,
            "step_error": drift * dt**2, "dt_max": dt_max, "drift_source": source}


def _check_dt_against_margins(sc: "Scenario") -> None:
    """:func:`check_step` of a scenario."""
    check_step(*_step_args(sc))


def check_step(dt: float, params: "FilterSpec", zones: "ZonesSpec", obs: "ObstaclesSpec", L: float, turn: float,
               map_bounds: tuple[float, float, float, float], prefix: str = "filter.") -> None:
    """Reject (``ValueError``) a step ``dt`` too large for the CBF margins; arguments as
    :func:`step_bounds`', ``prefix`` the parameters' field names' (``filter.`` in a
    scenario).

    The filter enforces each CBF condition ``dh/dt >= -k h`` at the start of a step and
    the env holds the input for ``dt``. Two things are needed for the held input to keep
    the clearance positive:

    * ``k dt <= 1`` for every gain (``k_alpha``, ``k_obstacle``, ``k_wall``): with a
      larger step the linear prediction ``h + dt dh/dt >= (1 - k dt) h`` itself may
      jump past zero (the wall and static-obstacle rows are then exact along a straight
      step: their ``h`` is linear or convex along it);
    * the second-order drift of one step, ``(a_o + v w) dt^2 / 2`` - a person's
      acceleration ``a_o = a w_o^2 (1 + k^2)`` (the filter assumes a constant velocity)
      plus the bend of the robot's arc at speed ``v`` (the crowd limit near people) and
      turn rate ``w`` (``turn``) - must fit in ``filter.obstacle_margin``; so
      must the arc's bend at a wall, ``v w dt^2 / 2`` at the highest limit a robot can
      have near one (the walls keep the same margin).

    The STL barrier has no such threshold (its discrete-time error is O(dt) at every
    dt; see ``benchmarks/dt_study.py``), so it is not part of this rule.
    """
    args = (dt, params, zones, obs, L, turn, map_bounds)
    bounds = step_bounds(*args)
    for name, k in bounds["gains"].items():
        if k * dt > 1.0:
            raise ValueError(
                f"field 'dt' = {dt} s is too large for field '{prefix}{name}' = {k} 1/s: the discrete-time CBF "
                f"step needs {name} * dt <= 1; use dt <= {_down(1.0 / k)} s or lower the gain"
            )
    margin = params.obstacle_margin
    if bounds["step_error"] > margin:
        # the margin that passes: a larger margin brings more of the fast zones within reach
        # of a wall, so its drift grows with it (a step function: a few rounds)
        need = bounds["step_error"]
        while step_bounds(*args, need)["step_error"] > need:
            need = step_bounds(*args, need)["step_error"]
        if bounds["drift_source"] == "people":
            terms = (f"(person accel {bounds['obstacle_accel']:.3g} m/s^2 + robot speed {bounds['robot_speed']:.3g} "
                     f"m/s * turn rate {bounds['robot_turn']:.3g} rad/s) * dt^2 / 2")
        else:
            terms = (f"robot speed {bounds['robot_speed']:.3g} m/s * turn rate {bounds['robot_turn']:.3g} rad/s "
                     f"* dt^2 / 2, the arc of a turning robot near a wall")
        fix = (f"use dt <= {_down(bounds['dt_max'])} s or raise" if bounds["dt_max"] > 0.0 else
               "no dt passes with this margin (the held step's arc always bends): raise")
        raise ValueError(
            f"field 'dt' = {dt} s is too large for field '{prefix}obstacle_margin' = {margin} m: one step can "
            f"drift {bounds['step_error']:.4g} m past an obstacle's or a wall's CBF ({terms}); {fix} "
            f"'{prefix}obstacle_margin' to >= {_up(need)} m"
        )


def check_tightening(params: "FilterSpec", zones: "ZonesSpec", u_max: float, L: float,
                     map_bounds: tuple[float, float, float, float], prefix: str = "filter.") -> None:
    """Reject (``ValueError``) a ``tightening`` (m/s; rad/s on the wheel rows) under which
    the hard rows can hold nowhere, so that every step would fall to the emergency rung:

    * the speed polygon tightened on every side is empty unless ``tightening`` is below its
      inscribed radius, ``limit cos(pi / polygon_sides)``, at the slowest zone's limit (a
      robot stands in every zone some time), and the wheel rows unless it is below ``u_max``;
    * the two opposite walls' rows, ``+-v_x >= -k_wall (distance - L - margin) +
      tightening``, add up to ``k_wall (width - 2 (L + margin)) >= 2 tightening``: with
      less, no velocity holds both anywhere in the map (and likewise along y).
    """
    tight, sides = params.tightening, params.polygon_sides
    limits = [zones.default_limit] + [reg.limit for reg in zones.regions]
    limits += [zones.crowd.limit] if zones.crowd is not None else []
    polygon = min(limits) * math.cos(math.pi / sides)
    if tight >= polygon or tight >= u_max:
        raise ValueError(
            f"field '{prefix}tightening' = {tight} must be below the slowest zone's speed polygon, {polygon:.4g} m/s "
            f"(its limit {min(limits):g} m/s times cos(pi / {prefix}polygon_sides)), and the wheel limit u_max = "
            f"{u_max:g} rad/s: with more, no input holds the tightened rows")
    x_low, x_high, y_low, y_high = map_bounds
    span = min(x_high - x_low, y_high - y_low) - 2.0 * (L + params.obstacle_margin)
    if params.k_wall * span <= 2.0 * tight:
        raise ValueError(
            f"field '{prefix}k_wall' = {params.k_wall} 1/s is too small for field '{prefix}tightening' = {tight}: "
            f"the opposite walls' tightened rows hold together only where k_wall * {span:.4g} m (the map's "
            f"narrower side less the body radius and margin at both walls) > 2 * tightening; use k_wall > "
            f"{_up(2.0 * tight / span) if tight > 0 else 0} 1/s or a smaller tightening")


def fastest_person(sc: "Scenario") -> tuple[float, str, float]:
    """The highest speed (m/s) a moving obstacle of ``sc`` can reach, the field it comes
    from and its radius (m; a random placement's smallest). On the rose ``p = c + a
    cos(ks) e^{is}``, ``s = w t + phase``, the speed is ``|a w| sqrt(cos^2 ks + k^2 sin^2
    ks)``, whose maximum is ``|a w| max(1, k)``; a random placement's, that of its largest
    amplitude, angular speed and petals. (0.0, "", 0.0) without movers."""
    obs = sc.obstacles
    if obs.placement == "random" and obs.random is not None:
        r = obs.random
        if not r.n_moving:
            return 0.0, "", 0.0
        w = max(abs(r.angular_speed.low), abs(r.angular_speed.high))
        return r.amplitude.high * w * max(1.0, max(r.petals)), "obstacles.random", r.radius.low
    speeds = [m.amplitude * abs(m.angular_speed) * max(1.0, m.petals) for m in obs.moving]
    if not speeds:
        return 0.0, "", 0.0
    i = int(np.argmax(speeds))
    return speeds[i], f"obstacles.moving[{i}]", obs.moving[i].radius


def _warn_if_people_outrun_the_robot(sc: "Scenario") -> None:
    """Warn (:class:`ScenarioWarning`) where a person can walk faster than the robot can
    move away near people: then a person closing in head-on makes the obstacle row
    infeasible together with the speed rows, the ladder relaxes them (rung 3) and the
    robot can be hit, so the no-collision guarantee does not hold. Near people the limit
    is the crowd's (the lower of it and the default) where the crowd reaches the robot
    touching the person (``crowd.radius >= L + r + filter.obstacle_margin``), else the
    default's (a region a person walks through is not looked at), and the robot's speed
    in any direction reaches the speed polygon's inscribed radius, ``limit cos(pi /
    sides)``. A warning, not an error: such scenarios are valid stress tests of the
    fallbacks. The guided user is not looked at: they walk to a point ``comfort_distance``
    from the robot, not at it, and whether their reaction lag carries them into the
    personal space depends on ``gain`` and ``reaction_time``, not on ``speed_max`` alone
    (the shipped guided stations' 1.3 m/s user is faster than the 1.04 m/s near people)."""
    speed, field, radius = fastest_person(sc)
    zones, sides = sc.zones, sc.filter.polygon_sides
    touching = sc.robot.body_radius + radius + sc.filter.obstacle_margin
    crowd = zones.crowd is not None and zones.crowd.radius >= touching
    limit = min(zones.default_limit, zones.crowd.limit) if crowd else zones.default_limit
    escape = limit * math.cos(math.pi / sides)
    if speed > escape:
        warnings.warn(
            f"field '{field}': a person can walk at up to {speed:.3g} m/s (amplitude * |angular_speed| * "
            f"max(1, petals)), faster than the robot can move away near people, {escape:.3g} m/s (the speed "
            f"limit there, {limit:g} m/s, times cos(pi / filter.polygon_sides)): a person closing in head-on "
            f"can then hit the robot (the filter's no-collision guarantee assumes people slower than that)",
            ScenarioWarning, stacklevel=_outside_stacklevel())


def _outside_stacklevel() -> int:
    """``warnings.warn``'s stacklevel from :func:`_warn_if_people_outrun_the_robot` to the
    first caller outside this package, pydantic and gymnasium: the user's code that built
    the scenario (the validator runs under pydantic's ``model_validate``, reached from
    ``from_dict``, ``load_scenario``, an env or ``gym.make``)."""
    libraries = [sys.modules[name] for name in (__package__, "pydantic", "gymnasium") if name in sys.modules]
    dirs = tuple(str(Path(module.__file__).parent) + os.sep for module in libraries)
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(dirs):
        frame, level = frame.f_back, level + 1
    return level


def _down(value: float) -> str:
    """``value`` > 0 to 4 significant digits, rounded down (a limit that still passes)."""
    scale = 10.0 ** (math.floor(math.log10(value)) - 3)
    return f"{math.floor(value / scale * (1 - 1e-12)) * scale:.4g}"


def _up(value: float) -> str:
    """``value`` > 0 to 4 significant digits, rounded up (a minimum that passes)."""
    scale = 10.0 ** (math.floor(math.log10(value)) - 3)
    return f"{math.ceil(value / scale * (1 + 1e-12)) * scale:.4g}"


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file (a ``yaml.SafeLoader``: no Python objects).

    Raises:
        ScenarioError: a missing, empty, non-UTF-8 or non-mapping file, a YAML syntax
            error or duplicate key (with its line), or any invalid field.
    """
    data = read_yaml_mapping(path, "scenario file", ScenarioError)
    return Scenario.from_dict(data, source=repr(str(path)))
