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
from _arguments import at_least

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.evaluation import HELD_OUT_SEEDS, EpisodeRecorder, run_batched, zero_policy
from stlcbf_gym.scenario import Scenario, ScenarioError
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


def station(rate: float) -> dict:
    """``configs/train_station_guided_random.yaml`` with the user's hesitation ``rate`` (stops/s)."""
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided_random.yaml").read_text())
    data["user"]["hesitation"]["rate"] = rate
    return data


def measure(rate: float, episodes: int, envs: int) -> dict:
    venv = StationVectorEnv(envs, station(rate), shield="adaptive")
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
    parser.add_argument("--episodes", type=int, default=200,
                        help="episodes per setting, on the seeds from %d on (>= 1; default %%(default)s)"
                             % HELD_OUT_SEEDS[0])
    parser.add_argument("--envs", type=int, default=50,
                        help="sub-envs of the vector env, episodes stepped at once (>= 1; default %(default)s)")
    parser.add_argument("--hesitation-rate", type=float, default=0.05,
                        help="stops per s of the hesitating user (the scenario allows 0 to 10; default %(default)s)")
    args = parser.parse_args()
    at_least(parser, args, 1, "--episodes", "--envs")
    try:  # the scenario the second setting builds, checked before the first one runs
        Scenario.from_dict(station(args.hesitation_rate))
    except ScenarioError as err:
        parser.error(f"--hesitation-rate {args.hesitation_rate} gives an invalid scenario: {err}")
    for rate in (0.0, args.hesitation_rate):
        report = measure(rate, args.episodes, args.envs)
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
