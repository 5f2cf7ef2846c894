"""Pictures: the map (zones, obstacles, places), env rendering, and the paper's Figs. 3-5.

Figures are drawn with matplotlib's object API on an explicit Agg canvas, so they work
headless without touching pyplot's global backend; ``human`` rendering alone uses a
pyplot window.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import matplotlib.patches as mpatches
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .atomic import atomic_write
from .scenario import Scenario
from .world import World

ZONE_COLOURS = {"default": "#f4f4f4", "crowd": "#ffe9a8", "region": "#cfe8ff"}


def draw_map(ax, scenario: Scenario, world: World, t: float = 0.0, sweep: bool = True) -> None:
    """Walls, speed zones, places and obstacles at time t (s) on a matplotlib Axes.

    With ``sweep``, each moving obstacle's whole rhodonea path is drawn dashed.
    """
    m = scenario.map
    ax.add_patch(mpatches.Rectangle((m.x.low, m.y.low), m.x.high - m.x.low, m.y.high - m.y.low,
                                    facecolor=ZONE_COLOURS["default"], edgecolor="black", lw=1.5, zorder=0))
    for region in scenario.zones.regions:
        ax.add_patch(mpatches.Polygon(region.polygon, closed=True, facecolor=ZONE_COLOURS["region"],
                                      edgecolor="#3b7dd8", lw=1, zorder=1))
        corner = np.asarray(region.polygon)
        ax.text(corner[:, 0].min() + 0.2, corner[:, 1].max() - 0.2, f"{region.name} ({region.limit:g} m/s)",
                ha="left", va="top", fontsize=7, color="#1d4f91", zorder=2)
    pos, _, radii = world.obstacles(t)
    if world.crowd_radius > 0:
        for c in pos:
            ax.add_patch(mpatches.Circle(c, world.crowd_radius, facecolor=ZONE_COLOURS["crowd"], edgecolor="none",
                                         alpha=0.6, zorder=1))
    if sweep and world.n_moving:
        ts = np.linspace(0.0, scenario.horizon, 600)
        paths = np.array([world.obstacles(tt)[0][world.n_static:].copy() for tt in ts])
        for j in range(world.n_moving):
            ax.plot(paths[:, j, 0], paths[:, j, 1], ls="--", lw=0.7, color="#a05a00", zorder=2)
        pos, _, radii = world.obstacles(t)
    for i, (c, r) in enumerate(zip(pos, radii)):
        colour = "#555555" if i < world.n_static else "#d9480f"
        ax.add_patch(mpatches.Circle(c, r, facecolor=colour, edgecolor="black", lw=0.5, zorder=3))
    for name, p in scenario.places.items():
        ax.plot(*p, marker="*", ms=10, color="#2b8a3e", zorder=4)
        ax.annotate(name, p, textcoords="offset points", xytext=(4, 4), fontsize=7, zorder=4)
    ax.set_xlim(m.x.low - 0.5, m.x.high + 0.5)
    ax.set_ylim(m.y.low - 0.5, m.y.high + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write the figure as a PNG, all or nothing (:func:`~stlcbf_gym.atomic.atomic_write`)."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=fig.dpi, bbox_inches="tight"))


def plot_trajectory(scenario: Scenario, world: World, positions: np.ndarray, path: str | Path,
                    title: str = "") -> None:
    """Fig. 3: the trajectory (N, 2) m over the map with zones and obstacle paths."""
    m = scenario.map
    fig = _figure(10, 10 * (m.y.high - m.y.low + 1) / (m.x.high - m.x.low + 1) + 0.8)
    ax = fig.add_subplot()
    draw_map(ax, scenario, world, t=0.0)
    ax.plot(positions[:, 0], positions[:, 1], color="#1971c2", lw=1.8, zorder=5, label="robot")
    ax.plot(*positions[0], "o", color="#1971c2", zorder=6)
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


class StationRenderer:
    """Draws env frames; ``human`` shows them in a pyplot window."""

    def __init__(self, scenario: Scenario, human: bool = False):
        self.scenario, self.human = scenario, human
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

    def draw(self, world: World, t: float, state: np.ndarray, trail: np.ndarray, mission) -> np.ndarray | None:
        """One frame at time t (s): map, robot (pose (3,)), trail (N, 2), current goal."""
        fig = self.fig
        fig.clear()
        ax = fig.add_subplot()
        draw_map(ax, self.scenario, world, t, sweep=False)
        ax.plot(trail[:, 0], trail[:, 1], color="#1971c2", lw=1.2, zorder=5)
        L = self.scenario.robot.body_radius
        ax.add_patch(mpatches.Circle(state[:2], L, facecolor="#1971c2", edgecolor="black", zorder=6))
        ax.plot([state[0], state[0] + 2 * L * np.cos(state[2])], [state[1], state[1] + 2 * L * np.sin(state[2])],
                color="white", lw=1.5, zorder=7)
        task = mission.current
        status = f"{task.name} {task.text}" if task is not None else "mission done"
        ax.set_title(f"t = {t:5.2f} s   {status}", fontsize=9)
        fig.canvas.draw()
        if self.human:
            self._plt.pause(self.scenario.dt)  # real time
            return None
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
