"""Episodes/s of the soak's workload on the local process pool and on Ray, same worker count.

    python benchmarks/bench_backends.py [--episodes 20] [--workers 2] [--repeats 3]
        [--dt 0.05] [--horizon-scale 0.25] [--address ADDR]

Each repeat runs the same soak (:func:`stlcbf_gym.stress.soak`: the randomised station,
the adversarial policies in turn, 5 episodes a task) three ways: in this process (no
pool: the episodes' own cost), on the local pool of ``--workers`` processes, and as Ray
tasks on ``--workers`` CPUs (Ray started here once, before the timings, or the cluster
at ``--address``). It prints, as medians over the repeats:

* episodes/s of each, and the serial cost of one episode (s);
* each backend's overhead per episode: ``workers * wall / episodes - serial cost``, the
  worker-seconds an episode takes beyond its own compute (start-up of the pool or of the
  tasks' workers, dispatch, idle workers at the end; 0 is perfect scaling);
* the per-task dispatch cost of each backend on no-op tasks (us), and Ray's start-up (s).

The episodes' counts are checked equal across the three runs. The figures depend on the
machine and its load: compare them within one run.
"""
from __future__ import annotations

import argparse
import statistics
import time

from _arguments import at_least, positive

from stlcbf_gym import stress
from stlcbf_gym.backends import make_backend
from stlcbf_gym.scenario import ScenarioError

COUNT_KEYS = ("episodes", "collisions", "steps", "ladder_counts", "per_policy")


def _noop(job: int) -> int:
    return job


def dispatch_us(backend, workers: int, tasks: int) -> float:
    """Wall time per no-op task (us), the backend's workers already started."""
    list(backend.run_unordered(_noop, range(2 * workers), workers))  # start the workers
    tic = time.perf_counter()
    assert sorted(backend.run_unordered(_noop, range(tasks), workers)) == list(range(tasks))
    return (time.perf_counter() - tic) / tasks * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per run (>= 1; default 20)")
    parser.add_argument("--workers", type=int, default=2, help="workers of both backends (>= 1; default 2)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; medians are printed (>= 1; default 3)")
    parser.add_argument("--dt", type=float, default=0.05, help="control step, s (> 0; default 0.05)")
    parser.add_argument("--horizon-scale", type=float, default=0.25,
                        help="mission length, x the 60 s mission (> 0; default 0.25)")
    parser.add_argument("--tasks", type=int, default=500, help="no-op tasks for the dispatch cost (>= 1; default 500)")
    parser.add_argument("--address", default=None, help="a Ray cluster to join (default: start Ray here)")
    args = parser.parse_args(argv)
    at_least(parser, args, 1, "--episodes", "--workers", "--repeats", "--tasks")
    positive(parser, args, "--dt", unit=" s")
    positive(parser, args, "--horizon-scale")
    try:  # the station every run builds, checked before Ray starts
        stress.randomised_station(args.dt, args.horizon_scale)
    except ScenarioError as err:
        parser.error(f"--dt {args.dt} / --horizon-scale {args.horizon_scale} give an invalid station: {err}")
    from stlcbf_gym.backends.ray import connect

    local, on_ray = make_backend("local"), make_backend("ray", args.address)
    tic = time.perf_counter()
    ray = connect(args.address, args.workers)
    ray_start = time.perf_counter() - tic
    soak = dict(dt=args.dt, horizon_scale=args.horizon_scale, seed_start=2_000_000)
    walls = {"serial": [], "local": [], "ray": []}
    for _ in range(args.repeats):
        runs = {"serial": stress.soak(args.episodes, workers=1, **soak),
                "local": stress.soak(args.episodes, workers=args.workers, runner=local.run_unordered, **soak),
                "ray": stress.soak(args.episodes, workers=args.workers, runner=on_ray.run_unordered, **soak)}
        counts = [{k: r[k] for k in COUNT_KEYS} for r in runs.values()]
        assert counts[0] == counts[1] == counts[2], "the backends' counts differ"
        for name, result in runs.items():
            walls[name].append(result["wall_s"])
    wall = {name: statistics.median(w) for name, w in walls.items()}
    per_episode = wall["serial"] / args.episodes
    print(f"soak workload: {args.episodes} episodes (dt {args.dt} s, mission x{args.horizon_scale}), "
          f"{args.workers} workers, median of {args.repeats}")
    print(f"serial: {args.episodes / wall['serial']:.3f} episodes/s, {per_episode:.3f} s per episode")
    for name in ("local", "ray"):
        overhead = args.workers * wall[name] / args.episodes - per_episode
        print(f"{name:6s}: {args.episodes / wall[name]:.3f} episodes/s, speed-up {wall['serial'] / wall[name]:.2f}x "
              f"on {args.workers} workers, overhead {overhead:.3f} worker-s per episode "
              f"({100 * overhead / per_episode:.0f}% of its cost)")
    print(f"dispatch per no-op task: local {dispatch_us(local, args.workers, args.tasks):.0f} us, "
          f"ray {dispatch_us(on_ray, args.workers, args.tasks):.0f} us; Ray start-up {ray_start:.1f} s")
    ray.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
