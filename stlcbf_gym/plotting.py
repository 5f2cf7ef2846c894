"""Pictures: the map (zones, obstacles, places), env rendering, and the paper's Figs. 3-5.

Figures are drawn with matplotlib's object API on an explicit Agg canvas, so they work
headless without touching pyplot's global backend; ``human`` rendering alone uses a
pyplot window.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Hashable

import gymnasium as gym
import matplotlib.patches as mpatches
import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure

from .atomic import atomic_write
from .scenario import Scenario
from .world import World

ZONE_COLOURS = {"default": "#f4f4f4", "crowd": "#ffe9a8", "region": "#cfe8ff"}
CROWD_STYLE = {"facecolor": ZONE_COLOURS["crowd"], "edgecolor": "none", "alpha": 0.6, "zorder": 1}
OBSTACLE_COLOURS = {False: "#555555", True: "#d9480f"}  # keyed by "moving"
OBSTACLE_STYLE = {"edgecolor": "black", "linewidth": 0.5, "zorder": 3}


def draw_static_map(ax, scenario: Scenario, world: World) -> None:
    """What does not move, on a matplotlib Axes: walls, speed zones, static obstacles
    (with their crowded areas), places, the axes' limits and labels."""
    m = scenario.map
    ax.add_patch(mpatches.Rectangle((m.x.low, m.y.low), m.x.high - m.x.low, m.y.high - m.y.low,
                                    facecolor=ZONE_COLOURS["default"], edgecolor="black", lw=1.5, zorder=0))
    for region in scenario.zones.regions:
        ax.add_patch(mpatches.Polygon(region.polygon, closed=True, facecolor=ZONE_COLOURS["region"],
                                      edgecolor="#3b7dd8", lw=1, zorder=1))
        corner = np.asarray(region.polygon)
        ax.text(corner[:, 0].min() + 0.2, corner[:, 1].max() - 0.2, f"{region.name} ({region.limit:g} m/s)",
                ha="left", va="top", fontsize=7, color="#1d4f91", zorder=2)
    add_obstacle_discs(ax, world, world.static_centers, world.radii[: world.n_static], moving=False)
    for name, p in scenario.places.items():
        ax.plot(*p, marker="*", ms=10, color="#2b8a3e", zorder=4)
        ax.annotate(name, p, textcoords="offset points", xytext=(4, 4), fontsize=7, zorder=4)
    ax.set_xlim(m.x.low - 0.5, m.x.high + 0.5)
    ax.set_ylim(m.y.low - 0.5, m.y.high + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def add_obstacle_discs(ax, world: World, centres: np.ndarray, radii: np.ndarray, moving: bool) -> None:
    """Discs of obstacles at ``centres`` (k, 2) m with ``radii`` (k,) m, and of their crowded
    areas (radius ``world.crowd_radius``; none if 0). Moving obstacles (people) are orange,
    static ones grey."""
    if world.crowd_radius > 0:
        for c in centres:
            ax.add_patch(mpatches.Circle(c, world.crowd_radius, **CROWD_STYLE))
    for c, r in zip(centres, radii):
        ax.add_patch(mpatches.Circle(c, r, facecolor=OBSTACLE_COLOURS[moving], **OBSTACLE_STYLE))


def draw_map(ax, scenario: Scenario, world: World, t: float = 0.0, sweep: bool = True) -> None:
    """Walls, speed zones, places and obstacles at time t (s) on a matplotlib Axes.

    With ``sweep``, each moving obstacle's whole rhodonea path is drawn dashed.
    """
    draw_static_map(ax, scenario, world)
    if sweep and world.n_moving:
        ts = np.linspace(0.0, scenario.horizon, 600)
        paths = np.array([world.obstacles(tt)[0][world.n_static:].copy() for tt in ts])
        for j in range(world.n_moving):
            ax.plot(paths[:, j, 0], paths[:, j, 1], ls="--", lw=0.7, color="#a05a00", zorder=2)
    pos, _, radii = world.obstacles(t)
    moving = slice(world.n_static, None)
    add_obstacle_discs(ax, world, pos[moving], radii[moving], moving=True)


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write the figure as a PNG, all or nothing (:func:`~stlcbf_gym.atomic.atomic_write`)."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=fig.dpi, bbox_inches="tight"))


def plot_trajectory(scenario: Scenario, world: World, positions: np.ndarray, path: str | Path,
                    title: str = "", user: np.ndarray | None = None) -> None:
    """Fig. 3: the trajectory (N, 2) m over the map with zones and obstacle paths; with
    ``user`` (N, 2) m, the guided user's path beside it."""
    m = scenario.map
    fig = _figure(10, 10 * (m.y.high - m.y.low + 1) / (m.x.high - m.x.low + 1) + 0.8)
    ax = fig.add_subplot()
    draw_map(ax, scenario, world, t=0.0)
    ax.plot(positions[:, 0], positions[:, 1], color="#1971c2", lw=1.8, zorder=5, label="robot")
    ax.plot(*positions[0], "o", color="#1971c2", zorder=6)
    if user is not None:
        ax.plot(user[:, 0], user[:, 1], color=USER_COLOUR, lw=1.4, ls="--", zorder=5, label="user")
        ax.plot(*user[0], "o", color=USER_COLOUR, zorder=6)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{scenario.name}: trajectory")
    save_figure(fig, path)


def plot_speed(times: np.ndarray, speed: np.ndarray, v_max: np.ndarray, path: str | Path,
               pauses: np.ndarray | None = None, title: str = "") -> None:
    """Fig. 4: speed (N,) m/s against v_max (N,) over time (N,) s; pauses shaded green."""
    fig = _figure(9, 3.6)
    ax = fig.add_subplot()
    if pauses is not None and pauses.any():
        ax.fill_between(times, 0, 1, where=pauses, transform=ax.get_xaxis_transform(), color="#b2f2bb",
                        alpha=0.6, label="holding (no active task)")
    ax.plot(times, v_max, color="#e03131", lw=1.5, label="v_max")
    ax.plot(times, speed, color="#1971c2", lw=1.2, label="|v|")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [m/s]")
    ax.set_ylim(0, max(float(np.max(v_max)), float(np.max(speed))) * 1.1)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "speed against the local limit")
    save_figure(fig, path)


def plot_barrier(times: np.ndarray, b: np.ndarray, path: str | Path, title: str = "") -> None:
    """Fig. 5: the composite barrier b(x, t) (N,) m over time (N,) s; gaps where no task is active."""
    fig = _figure(9, 3.6)
    ax = fig.add_subplot()
    shown = np.where(np.isfinite(b), b, np.nan)
    ax.plot(times, shown, color="#5f3dc4", lw=1.2, label="b(x, t)")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("b [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "STL barrier over time")
    save_figure(fig, path)


#: The guided user's colour (path, body, personal space).
USER_COLOUR = "#9c36b5"


@dataclass
class Frame:
    """What one rendered frame shows.

    Attributes:
        world: the obstacles (their positions at ``t``). t: time, s.
        state: the robot's pose ``[p_x, p_y, theta]`` (3,), m and rad.
        trail: the robot's positions so far (N, 2), m (may be empty).
        mission: anything with a ``current`` task (``name``, ``text``) or None once done.
    """

    world: World
    t: float
    state: np.ndarray
    trail: np.ndarray
    mission: Any


class Layer:
    """One group of artists that changes from frame to frame.

    :meth:`attach` creates the artists once on the Axes, over the static map, and returns
    those that change every frame; :meth:`update` sets their data for each frame. Artists
    that change seldom (the current task's text) are not returned: they are part of the
    background, which is redrawn when :meth:`background_key` changes. Add a layer to
    :attr:`StationRenderer.layers` to draw something more (it is attached at the next draw).
    """

    def attach(self, ax, scenario: Scenario, world: World) -> list[Artist]:
        raise NotImplementedError

    def update(self, frame: Frame) -> None:
        raise NotImplementedError

    def background_key(self) -> Hashable:
        """What this layer last put into the background (after :meth:`update`); None: nothing."""
        return None


class MovingObstacles(Layer):
    """The people (moving obstacles) and their crowded areas, at the frame's time
    (as :func:`add_obstacle_discs` draws them, in two collections moved per frame)."""

    def attach(self, ax, scenario, world):
        radii = world.radii[world.n_static:]
        self.n_static = world.n_static
        self.people = EllipseCollection(2 * radii, 2 * radii, 0.0, units="xy", offsets=np.zeros((len(radii), 2)),
                                        offset_transform=ax.transData, facecolor=OBSTACLE_COLOURS[True],
                                        **OBSTACLE_STYLE)
        crowd = np.full(len(radii) if world.crowd_radius > 0 else 0, 2 * world.crowd_radius)
        self.crowd = EllipseCollection(crowd, crowd, 0.0, units="xy", offsets=np.zeros((len(crowd), 2)),
                                       offset_transform=ax.transData, **CROWD_STYLE)
        return [ax.add_collection(self.crowd, autolim=False), ax.add_collection(self.people, autolim=False)]

    def update(self, frame):
        centres = frame.world.obstacles(frame.t)[0][self.n_static:]
        self.people.set_offsets(centres)
        if len(self.crowd.get_widths()):
            self.crowd.set_offsets(centres)


class Trail(Layer):
    """The path the robot has driven."""

    def attach(self, ax, scenario, world):
        (self.line,) = ax.plot([], [], color="#1971c2", lw=1.2, zorder=5)
        return [self.line]

    def update(self, frame):
        trail = np.asarray(frame.trail).reshape(-1, 2)
        self.line.set_data(trail[:, 0], trail[:, 1])


class Robot(Layer):
    """The robot's body (radius L) and its heading (a white bar of length 2L)."""

    def attach(self, ax, scenario, world):
        self.body_radius = scenario.robot.body_radius
        self.body = ax.add_patch(mpatches.Circle((0.0, 0.0), self.body_radius, facecolor="#1971c2",
                                                 edgecolor="black", zorder=6))
        (self.heading,) = ax.plot([], [], color="white", lw=1.5, zorder=7)
        return [self.body, self.heading]

    def update(self, frame):
        x, y, theta = frame.state[:3]
        reach = 2 * self.body_radius
        self.body.set_center((x, y))
        self.heading.set_data([x, x + reach * np.cos(theta)], [y, y + reach * np.sin(theta)])


class GuidedUserLayer(Layer):
    """The guided user: their body (``user.body_radius``) and personal space (dashed)."""

    def attach(self, ax, scenario, world):
        spec = scenario.user
        self.body = ax.add_patch(mpatches.Circle((0.0, 0.0), spec.body_radius, facecolor=USER_COLOUR,
                                                 edgecolor="black", zorder=6))
        self.space = ax.add_patch(mpatches.Circle((0.0, 0.0), spec.personal_space, fill=False, ls="--",
                                                  edgecolor=USER_COLOUR, zorder=6))
        return [self.body, self.space]

    def update(self, frame):
        q = frame.world.user.position[0]
        self.body.set_center((q[0], q[1]))
        self.space.set_center((q[0], q[1]))


class Status(Layer):
    """The clock (time, s; top left, every frame) and the current task as the title (or
    "mission done"; in the background, as it changes a few times an episode)."""

    def attach(self, ax, scenario, world):
        self.title = ax.set_title(" ", fontsize=9)
        self.clock = ax.text(0.0, 1.02, " ", transform=ax.transAxes, ha="left", va="bottom", fontsize=9)
        return [self.clock]

    def update(self, frame):
        task = frame.mission.current
        self.title.set_text(f"{task.name} {task.text}" if task is not None else "mission done")
        self.clock.set_text(f"t = {frame.t:5.2f} s")

    def background_key(self):
        return self.title.get_text()


class StationRenderer:
    """Draws env frames: the static map once, then per frame only what moves.

    The figure is built on the first frame and whenever the static layout changes (a
    randomised station's new episode, another sub-env): the static map
    (:func:`draw_static_map`), then each of :attr:`layers` attached over it. A frame
    updates the layers' artists in place (positions, trail, text). For ``rgb_array`` the
    static map is kept as a pixel background of the Agg canvas and the layers' artists
    are drawn over it (blitting), so they lie above every static artist; ``human`` shows
    the figure in a pyplot window and pauses ``dt`` per frame (real time).

    Attributes:
        layers: the :class:`Layer` list, drawn in order: people, trail, the guided user
            (if any), robot, title.
    """

    def __init__(self, scenario: Scenario, human: bool = False):
        self.scenario, self.human = scenario, human
        self.layers: list[Layer] = [MovingObstacles(), Trail(), Robot(), Status()]
        if scenario.user is not None:
            self.layers.insert(2, GuidedUserLayer())
        m = scenario.map
        size = (8, 8 * (m.y.high - m.y.low + 1) / (m.x.high - m.x.low + 1) + 0.6)
        if human:
            import matplotlib.pyplot as plt
            from matplotlib.backends import BackendFilter, backend_registry

            if plt.get_backend().lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE):
                gym.logger.warn(f"render_mode='human' shows nothing here: matplotlib's backend is "
                                f"{plt.get_backend()!r} (no display); use render_mode='rgb_array' to get frames")
            self._plt = plt
            self.fig = plt.figure(figsize=size)
        else:
            self.fig = _figure(*size)
        self._layout = None  # the static layout the figure shows
        self._attached: list[Layer] = []
        self._artists: list[Artist] = []
        self._background, self._background_key = None, None

    def draw(self, world: World, t: float, state: np.ndarray, trail: np.ndarray, mission) -> np.ndarray | None:
        """One frame at time t (s) (the fields of :class:`Frame`): an (H, W, 3) uint8 image, or None for ``human``."""
        layout = (world.n_static, world.n_moving, world.static_centers.tobytes(), world.radii.tobytes())
        if layout != self._layout or self._attached != self.layers:
            self._build(world)
            self._layout = layout
        frame = Frame(world, t, state, trail, mission)
        for layer in self.layers:
            layer.update(frame)
        canvas = self.fig.canvas
        if self.human:
            canvas.draw_idle()
            self._plt.pause(self.scenario.dt)
            return None
        background_key = tuple(layer.background_key() for layer in self.layers)
        if background_key != self._background_key:
            canvas.draw()  # the animated artists are left out
            self._background, self._background_key = canvas.copy_from_bbox(self.fig.bbox), background_key
        else:
            canvas.restore_region(self._background)
        for artist in self._artists:
            self.fig.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        rgb = np.empty(rgba.shape[:2] + (3,), dtype=np.uint8)
        for channel in range(3):  # channel by channel: several times faster than rgba[..., :3].copy()
            rgb[..., channel] = rgba[..., channel]
        return rgb

    def _build(self, world: World) -> None:
        """Draw the static map and attach the layers (their per-frame artists animated for blitting)."""
        fig = self.fig
        fig.clear()
        ax = fig.add_subplot()
        draw_static_map(ax, self.scenario, world)
        self._attached = list(self.layers)
        self._artists = [artist for layer in self._attached for artist in layer.attach(ax, self.scenario, world)]
        self._background_key = None
        for artist in self._artists:
            artist.set_animated(not self.human)

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
