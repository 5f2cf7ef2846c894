"""SB3 callbacks: mission and shield statistics per rollout, atomic checkpoints."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from ..atomic import write_json
from ..core.tasks import total_time
from .checkpoints import LATEST, save_model, save_vecnormalize, vecnormalize_path


class MissionStatsCallback(BaseCallback):
    """Per rollout, logs to the SB3 logger (tensorboard scalars):

    * ``mission/satisfaction_rate``, ``mission/collision_rate``, ``mission/mean_total_time``
      over the episodes that ended in the rollout (the env's own mission flags), and
      ``mission/episodes``;
    * ``shield/intervention_fraction`` (steps on which the shield changed the action),
      ``shield/mean_intervention_norm`` (rad/s), ``shield/fallback_fraction`` (ladder >= 1);
    * ``safety/cost_rate`` (mean ``info["cost"]`` per step);
    * ``reward/<term>``: the mean per step of each RL reward term.
    """

    def _on_rollout_start(self) -> None:
        self._steps = 0
        self._interventions = self._fallbacks = 0
        self._norm = self._cost = 0.0
        self._episodes = self._satisfied = self._collisions = 0
        self._times: list[float] = []
        self._terms: dict[str, float] = {}

    def _on_training_start(self) -> None:
        self._on_rollout_start()

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            self._steps += 1
            self._cost += info.get("cost", 0.0)
            sf = info.get("safety_filter")
            if sf is not None:
                self._interventions += bool(sf["intervened"])
                self._fallbacks += sf["ladder"] >= 1
                self._norm += sf["intervention_norm"]
            for k, v in info.get("reward_terms", {}).items():
                self._terms[k] = self._terms.get(k, 0.0) + v
            if done:
                self._episodes += 1
                self._satisfied += bool(info.get("mission_satisfied", False))
                self._collisions += bool(info.get("collision", False))
                total = total_time(info["tasks"]) if info.get("tasks") else None
                if total is not None:
                    self._times.append(total)
        return True

    def _on_rollout_end(self) -> None:
        n = max(self._steps, 1)
        log = self.logger.record
        log("shield/intervention_fraction", self._interventions / n)
        log("shield/mean_intervention_norm", self._norm / n)
        log("shield/fallback_fraction", self._fallbacks / n)
        log("safety/cost_rate", self._cost / n)
        log("mission/episodes", self._episodes)
        if self._episodes:
            log("mission/satisfaction_rate", self._satisfied / self._episodes)
            log("mission/collision_rate", self._collisions / self._episodes)
        if self._times:
            log("mission/mean_total_time", float(np.mean(self._times)))
        for k, v in self._terms.items():
            log(f"reward/{k}", v / n)


class AtomicCheckpointCallback(CheckpointCallback):
    """SB3's checkpoint callback, with every file written atomically and a pointer file.

    Every ``save_freq`` calls it writes ``<prefix>_<steps>_steps.zip`` and its
    ``..._vecnormalize.pkl`` (each to a temporary file, then renamed), then rewrites
    ``latest.json`` (atomically) to name them. A crash mid-save leaves at most a stray
    temporary file; ``latest.json`` still names the previous complete checkpoint.
    """

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_now()
        return True

    def save_now(self) -> Path:
        model_path = Path(self._checkpoint_path(extension="zip"))
        save_model(self.model, model_path)
        entry = {"model": model_path.name, "num_timesteps": int(self.model.num_timesteps)}
        vecnorm = self.model.get_vec_normalize_env()
        if vecnorm is not None:
            stats = vecnormalize_path(model_path)
            save_vecnormalize(vecnorm, stats)
            entry["vecnormalize"] = stats.name
        write_json(entry, Path(self.save_path) / LATEST)
        return model_path
