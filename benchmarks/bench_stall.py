"""The CBF local-minimum stall and its escape, measured (prints figures; not a test).

Two workloads, each with the escape off (the paper's filter) and on (``filter.stall_escape``):

* ``readme``: the README's standalone example, one obstacle on the straight line from the
  start to the goal (``F[0,10](dist(goal) <= 0.2)``, OSQP, the nominal controller). Per
  setting: whether the task was met and when (s), the first stalled step's time (s), the
  final position (m) and the largest STL slack (m/s).
* ``random``: the randomised station (``configs/train_station_random.yaml``), the nominal
  controller (zero action) on the held-out seeds, on the vector env (exact solver). Per
  setting: satisfaction rate, stalled episodes (and how many of them were still met),
  collisions, speed violations, the mean mission time over the episodes met, and the
  wall time (the machine may be shared: compare the two settings of one run only).

The last line is one JSON object with every figure.

    python benchmarks/bench_stall.py [--seeds 200] [--seed-start 100000] [--num-envs 200] [--workload both]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import yaml
from _arguments import at_least
from tqdm import tqdm

from stlcbf_gym import CONFIG_DIR, OmniRobot, SafetyFilter, StationEnv, World
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.evaluation import HELD_OUT_SEEDS, episode_metrics, run_batched, summarize, zero_policy
from stlcbf_gym.scenario import FilterSpec, ObstaclesSpec, ZonesSpec


def readme_case(escape: bool, steps: int = 1100) -> dict:
    """The README's standalone example, run as written there (dt = 0.01 s)."""
    world = World(ZonesSpec(default_limit=1.5), ObstaclesSpec(static=[{"center": (5, 5), "radius": 0.3}]))
    shield = SafetyFilter(OmniRobot(), "F[0,10](dist(goal) <= 0.2)", {"goal": (8.0, 5.0)}, world,
                          map_bounds=(0, 10, 0, 10), dt=0.01, params=FilterSpec(stall_escape=escape))
    state, dt = np.array([1.0, 5.0, 0.0]), 0.01
    first_stall, max_slack = None, 0.0
    for k in range(steps):
        t = k * dt
        u, info = shield(state, t, np.zeros(3))
        if info["stalled"] and first_stall is None:
            first_stall = t
        if info["b"] < np.inf:
            max_slack = max(max_slack, info["stl_slack"])
        state = shield.robot.step(state, u, dt)
        if shield.mission.decided:
            break
    task = shield.mission.tasks[0]
    return {"escape": escape, "satisfied": shield.mission.satisfied, "satisfied_at": task.satisfied_at,
            "first_stalled_at": first_stall, "final_position": state[:2].round(3).tolist(),
            "max_stl_slack": max_slack}


def random_station(escape: bool, seeds: list[int], num_envs: int) -> dict:
    """The nominal controller on the randomised station's ``seeds``."""
    data = yaml.safe_load((CONFIG_DIR / "train_station_random.yaml").read_text())
    data.setdefault("filter", {}).update(solver="exact", stall_escape=escape)
    n = min(num_envs, len(seeds))
    venv = StationVectorEnv(n, data, shield="adaptive")
    base = StationEnv(data)
    episodes = []
    tic = time.perf_counter()
    for seed, record in tqdm(run_batched(venv, zero_policy(n), seeds), total=len(seeds),
                             desc=f"random station, escape {'on' if escape else 'off'}", leave=False):
        base.reset(seed=seed)  # the episode's layout, for the metrics
        episodes.append(episode_metrics(record, base))
    wall = time.perf_counter() - tic
    episodes.sort(key=lambda e: e["seed"])
    s = summarize(episodes, "train_station_random", "nominal", "adaptive", np.zeros(0))
    return {"escape": escape, "episodes": s["episodes"], "satisfaction_rate": s["satisfaction_rate"],
            "stalled_episodes": s["stalled_episodes"],
            "stalled_and_satisfied": sum(e["stalled"] and e["satisfied"] for e in episodes),
            "collision_rate": s["collision_rate"], "speed_violation_rate": s["speed_violation_rate"],
            "mean_mission_time": s["mean_mission_time"], "mission_time_episodes": s["mission_time_episodes"],
            "stalled_seeds": [e["seed"] for e in episodes if e["stalled"]], "wall_s": round(wall, 1)}


def _seconds(t: float | None) -> str:
    return "-" if t is None else f"{t:.2f} s"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=200, help="episodes on the random station (>= 1; default 200)")
    ap.add_argument("--seed-start", type=int, default=HELD_OUT_SEEDS[0],
                    help="first seed (>= 0; default: the held-out range's first, %(default)s)")
    ap.add_argument("--num-envs", type=int, default=200, help="sub-envs of the vector env (>= 1; default 200)")
    ap.add_argument("--workload", choices=("readme", "random", "both"), default="both",
                    help="readme: the README's one-obstacle example; random: the randomised station; both "
                         "(default %(default)s)")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.num_envs < 1:
        ap.error(f"--seeds and --num-envs must be >= 1, got {args.seeds} and {args.num_envs}")
    at_least(ap, args, 0, "--seed-start")
    out: dict = {}
    if args.workload in ("readme", "both"):
        out["readme"] = [readme_case(escape) for escape in (False, True)]
        for row in out["readme"]:
            print(f"readme  escape={'on ' if row['escape'] else 'off'}  satisfied={row['satisfied']}  "
                  f"at={_seconds(row['satisfied_at'])}  first stalled at={_seconds(row['first_stalled_at'])}  "
                  f"final={row['final_position']}  max slack={row['max_stl_slack']:.3g} m/s")
    if args.workload in ("random", "both"):
        seeds = list(range(args.seed_start, args.seed_start + args.seeds))
        out["random"] = [random_station(escape, seeds, args.num_envs) for escape in (False, True)]
        for row in out["random"]:
            time_text = "-" if row["mean_mission_time"] is None else f"{row['mean_mission_time']:.2f} s"
            print(f"random  escape={'on ' if row['escape'] else 'off'}  satisfied {row['satisfaction_rate']:.3f}  "
                  f"stalled {row['stalled_episodes']}/{row['episodes']} (met anyway {row['stalled_and_satisfied']})  "
                  f"collisions {row['collision_rate']:.3f}  mission time {time_text} "
                  f"over {row['mission_time_episodes']}  wall {row['wall_s']} s")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
