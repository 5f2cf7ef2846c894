"""The guided station's targets (issue 12), measured on held-out seeds with the batched engine.

Shielded nominal controller (zero action, the adaptive filter with the exact solver) on
``configs/train_station_guided_random.yaml``, seeds 100000-100199 by default, once with
a user who never hesitates and once with ``--hesitation-rate`` stops per second. Prints
the episodes with a collision (obstacle, wall or user) or a speed violation, the user
collisions, the steps out of view by rung (rungs 0-2: the user rows were feasible), band
violations, the satisfaction rate and each failure's reason.

    python benchmarks/guided_user.py [--episodes 200] [--envs 50] [--hesitation-rate 0.05]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import yaml

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.evaluation import HELD_OUT_SEEDS, EpisodeRecorder, run_batched, zero_policy
from stlcbf_gym.user_evaluation import failure_reason, summarize_user, user_metrics


class GuidedRecorder(EpisodeRecorder):
    """:class:`EpisodeRecorder` whose result is the user's metrics, the rungs and the verdict."""

    def finish(self, i, seed, info):
        record = super().finish(i, seed, info)
        u = record.user
        user = user_metrics(self.venv.scenario.user, record.times, record.states[:, :2], u["positions"], u["in_view"],
                            record.ladder, u["collision"], u["hesitating"], u["rows_violated"], self.venv.dt)
        satisfied = bool(info["final_info"]["mission_satisfied"][i])
        collision = bool(np.any(record.cost > 0.0)) or user["user_collision"]  # cost > 0: a collision or speeding
        return {"seed": seed, "satisfied": satisfied, "collision": collision, "user": user,
                "rungs": np.bincount(record.ladder, minlength=4).tolist(),
                "reason": failure_reason(satisfied, collision, user, record.tasks)}


def measure(rate: float, episodes: int, envs: int) -> dict:
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided_random.yaml").read_text())
    data["user"]["hesitation"]["rate"] = rate
    venv = StationVectorEnv(envs, data, shield="adaptive")
    seeds = range(HELD_OUT_SEEDS[0], HELD_OUT_SEEDS[0] + episodes)
    tic = time.perf_counter()
    results = sorted((r for _, r in run_batched(venv, zero_policy(envs), seeds, GuidedRecorder(venv))),
                     key=lambda r: r["seed"])
    pooled = summarize_user(results)
    failures = [(r["seed"], r["reason"]) for r in results if not r["satisfied"]]
    return {"hesitation_rate": rate, "episodes": len(results),
            "satisfaction_rate": sum(r["satisfied"] for r in results) / len(results),
            "collision_or_speeding_episodes": sum(r["collision"] for r in results), **pooled,
            "rung_steps": np.sum([r["rungs"] for r in results], axis=0).tolist(),
            "failures": failures, "wall_s": time.perf_counter() - tic}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--envs", type=int, default=50)
    parser.add_argument("--hesitation-rate", type=float, default=0.05, help="stops per s of the hesitating user")
    args = parser.parse_args()
    for rate in (0.0, args.hesitation_rate):
        report = measure(rate, args.episodes, args.envs)
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
