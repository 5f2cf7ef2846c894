"""Discrete-time study (issue 4, §4): clearance and barrier against the control step.

The CBF conditions of the filter hold in continuous time; the env holds each input for
``dt``. For every adversarial policy and every ``dt`` this runs shielded episodes on the
randomised train station (:mod:`stlcbf_gym.stress`; same seeds, so the same worlds, for
every ``dt``) with the default margins and prints, per cell: the minimum clearance
between the robot's and any obstacle's disc (m), the minimum distance to a wall beyond
the body (m), the minimum composite barrier ``b`` (m), collisions, speed violations
and the steps with ``b < 0`` (all, and those no reported fallback explains).

    python benchmarks/dt_study.py [--dts 0.005,0.01,0.02,0.05,0.1] [--seeds 3]
        [--policies chase_person,ram,flip,extremes] [--workers 2] [--horizon-scale 1]

The last line is one JSON object: ``{"rows": [...], "largest_safe_dt": {policy: dt}}``
where a cell is *safe* when it has no collision and no speed violation (clearance > 0
beyond the bodies, walls included).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from _arguments import at_least, positive

from stlcbf_gym.policies import ADVERSARIAL, POLICIES
from stlcbf_gym.scenario import ScenarioError
from stlcbf_gym.stress import DEFAULT_SEED_START, aggregate, randomised_station, run_episode

DTS = (0.005, 0.01, 0.02, 0.05, 0.1)


def _cell(args) -> dict:
    policy, dt, seeds, horizon_scale = args
    scenario = randomised_station(dt, horizon_scale)
    tic = time.perf_counter()
    results = [run_episode(scenario, policy, seed) for seed in seeds]
    agg = aggregate(results, time.perf_counter() - tic)
    p = agg["per_policy"][policy]
    return {"policy": policy, "dt": dt, "episodes": len(results), "min_clearance": p["min_clearance"],
            "min_wall_clearance": p["min_wall_clearance"], "min_b": p["min_b"], "collisions": agg["collisions"],
            "speed_violations": agg["speed_violations"], "negative_b_steps": agg["negative_b_steps"],
            "uncovered_negative_b_steps": agg["uncovered_negative_b_steps"], "exceptions": agg["exceptions"],
            "rate_past_rung_0": round(p["rate_steps_past_rung_0"], 5), "ladder_counts": p["ladder_counts"],
            "wall_s": agg["wall_s"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dts", default=",".join(map(str, DTS)),
                        help="comma-separated control steps, s (each > 0; default %(default)s)")
    parser.add_argument("--policies", default=",".join(ADVERSARIAL),
                        help="comma-separated policy names (default %(default)s)")
    parser.add_argument("--seeds", type=int, default=3, help="episodes per cell (>= 1; default %(default)s)")
    parser.add_argument("--seed-start", type=int, default=DEFAULT_SEED_START,
                        help="seed of each cell's first episode; every dt gets the same seeds (>= 0; default "
                             "%(default)s, disjoint from the tests' seeds)")
    parser.add_argument("--workers", type=int, default=2,
                        help="processes running the cells (>= 1; 1: in this process; default %(default)s)")
    parser.add_argument("--horizon-scale", type=float, default=1.0,
                        help="mission length, x the 60 s mission (> 0; default %(default)s)")
    args = parser.parse_args(argv)
    at_least(parser, args, 0, "--seed-start")
    at_least(parser, args, 1, "--workers")
    positive(parser, args, "--horizon-scale")
    try:
        dts = [float(v) for v in args.dts.split(",")]
    except ValueError:
        parser.error(f"--dts must be comma-separated numbers, got {args.dts!r}")
    if not dts or any(not dt > 0 for dt in dts):
        parser.error(f"--dts must be > 0 s, got {args.dts!r}")
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    unknown = [p for p in policies if p not in POLICIES]
    if unknown or not policies:
        parser.error(f"--policies: unknown {unknown}; allowed: {sorted(POLICIES)}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    for dt in dts:  # the stations the workers build, checked once here
        try:
            randomised_station(dt, args.horizon_scale)
        except ScenarioError as err:
            parser.error(f"--dts {dt} / --horizon-scale {args.horizon_scale} give an invalid station: {err}")
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    jobs = [(p, dt, seeds, args.horizon_scale) for p in policies for dt in dts]
    tic = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(_cell, jobs))
    else:
        rows = [_cell(j) for j in jobs]
    fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
    print(f"dt study: {args.seeds} episodes per cell, seeds {seeds[0]}..{seeds[-1]}, "
          f"mission x{args.horizon_scale}, {time.perf_counter() - tic:.0f} s")
    print(f"{'policy':14s} {'dt':>6s} {'min clear m':>12s} {'min wall m':>11s} {'min b m':>11s} {'coll':>5s} "
          f"{'speed':>6s} {'b<0':>6s} {'uncov':>6s} {'>rung0':>8s}")
    for r in rows:
        print(f"{r['policy']:14s} {r['dt']:6.3f} {fmt(r['min_clearance']):>12s} {fmt(r['min_wall_clearance']):>11s} "
              f"{fmt(r['min_b']):>11s} {r['collisions']:5d} {r['speed_violations']:6d} {r['negative_b_steps']:6d} "
              f"{r['uncovered_negative_b_steps']:6d} {100 * r['rate_past_rung_0']:7.3f}%")
    largest = {}
    for p in policies:
        safe = [r["dt"] for r in rows if r["policy"] == p and not r["collisions"] and not r["speed_violations"]
                and not r["exceptions"]]
        largest[p] = max(safe) if safe else None
    print(json.dumps({"rows": rows, "largest_safe_dt": largest}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
