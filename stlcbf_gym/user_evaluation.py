"""Scoring the guided user's side of an episode (METHOD.md §11): view, band and safety.

:func:`user_metrics` scores one episode from its samples; :func:`summarize_user` pools
episodes for ``summary.json``. The STL monitor judges the band as a formula over the
user's recorded path: ``dist(user) <= d_max`` names the user as a place whose position
is the user's at every sample (:func:`user_band_robustness`).
"""
from __future__ import annotations

import numpy as np

from .scenario import UserSpec
from .stl import monitor, parse


def user_band_robustness(times: np.ndarray, robot: np.ndarray, user: np.ndarray, formula: str) -> float:
    """The monitor's robustness of ``formula`` (STL text that may name the place ``user``,
    e.g. ``G[0,40](dist(user) <= 2.5)``) on the robot's positions (T, 2) m with the user
    at ``user`` (T, 2) m at the sample times (T,) s."""
    return float(monitor.robustness(parse(formula), times, robot, {"user": user}))


def user_metrics(spec: UserSpec, times: np.ndarray, robot: np.ndarray, user: np.ndarray, in_view: np.ndarray,
                 ladder: np.ndarray, user_collision: np.ndarray, hesitating: np.ndarray, rows_violated: np.ndarray,
                 dt: float) -> dict:
    """The user's metrics of one episode, JSON-ready.

    Args:
        times (T,) s; robot (T, 2) m and user (T, 2) m: positions at the samples (the
        start included). in_view, user_collision, hesitating: (T - 1,) bool at the end of
        each step. ladder: (T - 1,) the shield's rung of each step (-1 unshielded).
        rows_violated: (T - 1,) bool, the step's input violated a user row (only on the
        emergency rung, where the rows are relaxed). dt: s.

    Returns ``fov_fraction`` (steps with the user in view), ``out_of_view_by_rung``
    (steps out of view, keyed by the rung of the step that led there: the rows were
    feasible on rungs 0-2), ``rows_violated_by_rung`` (steps whose input broke a user row,
    by rung), ``distance`` (min, mean, max over the samples, m),
    ``time_outside_band_s``, ``user_collision``, ``hesitated_s`` and ``band_robustness``
    (the monitor's ``G[0, T](dist(user) <= d_max)``, m).
    """
    distance = np.hypot(*(user - robot).T)
    outside = (distance[1:] < spec.d_min) | (distance[1:] > spec.d_max)
    out_of_view = ~np.asarray(in_view, dtype=bool)
    rungs = sorted(set(np.asarray(ladder).tolist()))
    violated = np.asarray(rows_violated, dtype=bool)
    horizon = float(times[-1])
    return {
        "fov_fraction": float(np.mean(in_view)) if len(in_view) else None,
        "out_of_view_by_rung": _by_rung(out_of_view, ladder, rungs),
        "rows_violated_by_rung": _by_rung(violated, ladder, rungs),
        "distance": {"min": float(distance.min()), "mean": float(distance.mean()), "max": float(distance.max())},
        "time_outside_band_s": float(np.sum(outside) * dt),
        "user_collision": bool(np.any(user_collision)),
        "hesitated_s": float(np.sum(hesitating) * dt),
        "band_robustness": user_band_robustness(times, robot, user, f"G[0,{horizon:g}](dist(user) <= {spec.d_max:g})")
        if horizon > 0 else None,
    }


def _by_rung(flags: np.ndarray, ladder: np.ndarray, rungs: list[int]) -> dict[str, int]:
    """How many steps (T - 1,) are flagged, keyed by their rung (rungs with none left out)."""
    counts = {str(k): int(np.sum(flags & (ladder == k))) for k in rungs}
    return {k: v for k, v in counts.items() if v}


def failure_reason(satisfied: bool, collision: bool, user: dict, tasks: list[dict]) -> str | None:
    """Why an episode failed (None if it did not): a collision, or the first task missed,
    with whether the user hesitated (the robot waited for them) before."""
    if satisfied:
        return None
    if collision:
        return "collision with the user" if user["user_collision"] else "collision with an obstacle or a wall"
    missed = next((row["name"] for row in tasks if not row.get("satisfied")), "the mission")
    if user["hesitated_s"] > 0.0:
        return f"missed {missed} while waiting: the user hesitated {user['hesitated_s']:.1f} s"
    return f"missed {missed} with a user who never hesitated"


def summarize_user(episodes: list[dict]) -> dict:
    """Pool the episodes' ``user`` metrics (each episode dict holds ``user`` and ``satisfied``)."""
    users = [e["user"] for e in episodes]
    pooled = {key: {} for key in ("out_of_view_by_rung", "rows_violated_by_rung")}
    for u in users:
        for key, counts in pooled.items():
            for k, v in u[key].items():
                counts[k] = counts.get(k, 0) + v
    return {
        "mean_fov_fraction": float(np.mean([u["fov_fraction"] for u in users])) if users else None,
        "out_of_view_steps_by_rung": pooled["out_of_view_by_rung"],
        "rows_violated_steps_by_rung": pooled["rows_violated_by_rung"],
        "min_distance": min((u["distance"]["min"] for u in users), default=None),
        "mean_distance": float(np.mean([u["distance"]["mean"] for u in users])) if users else None,
        "max_distance": max((u["distance"]["max"] for u in users), default=None),
        "mean_time_outside_band_s": float(np.mean([u["time_outside_band_s"] for u in users])) if users else None,
        "episodes_outside_band": sum(u["time_outside_band_s"] > 0.0 for u in users),
        "user_collisions": sum(u["user_collision"] for u in users),
        "episodes_with_hesitation": sum(u["hesitated_s"] > 0.0 for u in users),
    }
