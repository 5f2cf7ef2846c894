"""Training curves: tensorboard scalars read back and plotted."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def read_scalars(logdir: str | Path, tags: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Tensorboard scalars of every event file under ``logdir``: tag -> (steps, values), by step."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list] = {tag: [] for tag in tags}
    for events in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in tags:
            if tag in acc.Tags()["scalars"]:
                out[tag] += [(e.step, e.value) for e in acc.Scalars(tag)]
    result = {}
    for tag, rows in out.items():
        rows = sorted(dict(rows).items())  # a resumed run may repeat a step: keep the last
        result[tag] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
    return result


def plot_training_curves(logdir: str | Path, path: str | Path, title: str = "") -> dict:
    """PNG of the intervention fraction, satisfaction rate, mission time and cost per rollout
    (from the tensorboard data). Returns the curves (tag -> (steps, values))."""
    from ..plotting import _figure, save_figure

    tags = ["shield/intervention_fraction", "mission/satisfaction_rate", "mission/mean_total_time",
            "safety/cost_rate"]
    curves = read_scalars(logdir, tags)
    fig = _figure(10, 7)
    for i, tag in enumerate(tags):
        ax = fig.add_subplot(2, 2, i + 1)
        steps, values = curves[tag]
        ax.plot(steps, values, color="#1971c2", lw=1.0)
        if len(values) >= 5:
            k = max(len(values) // 20, 1)
            smooth = np.convolve(values, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1:], smooth, color="#e03131", lw=1.5, label=f"mean of {k}")
            ax.legend(fontsize=8)
        ax.set_title(tag, fontsize=9)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    fig.suptitle(title or "training, per rollout")
    fig.subplots_adjust(hspace=0.45, wspace=0.25)
    save_figure(fig, path)
    return curves
