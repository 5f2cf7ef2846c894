"""Evaluate a controller on a scenario: Table I, summary.json and the paper's Figs. 3-5.

Example (the paper's train-station result on the nominal controller):

    python agents/evaluate.py --config configs/train_station.yaml --controller nominal

``nominal`` is the paper's minimum-norm controller: the safety filter applied to a zero
reference. The summary and three PNGs (trajectory, speed, barrier: of the first episode)
go to ``--out`` (default ``results/<scenario>_<controller>_<mode>``). Ctrl-C keeps the
finished episodes in a summary marked ``"partial": true``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from stlcbf_gym import ScenarioError, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.evaluation import episode_metrics, format_table_one, run_episode, summarize, write_json
from stlcbf_gym.plotting import plot_barrier, plot_speed, plot_trajectory

CONTROLLERS = ("nominal",)
OUTPUTS = ("summary.json", "trajectory.png", "speed.png", "barrier.png")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="scenario YAML file (e.g. configs/train_station.yaml)")
    parser.add_argument("--compare", nargs="+", type=Path, metavar="SUMMARY",
                        help="print a comparison table of these summary.json files and exit")
    parser.add_argument("--controller", choices=CONTROLLERS, default="nominal",
                        help="nominal = the paper's minimum-norm controller (u_ref = 0 through the filter)")
    parser.add_argument("--mode", choices=("adaptive", "fixed"), default="adaptive",
                        help="adaptive = the paper's t*_new; fixed = Lindemann 2018 (t* = b)")
    parser.add_argument("--episodes", type=int, default=1, help="number of episodes (>= 1)")
    parser.add_argument("--seed-start", type=int, default=0, help="seed of the first episode (>= 0)")
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--overwrite", action="store_true", help="replace results already in --out")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    if args.compare is None and args.config is None:
        parser.error("--config is required (or --compare SUMMARY ...)")
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed_start < 0:
        parser.error(f"--seed-start must be >= 0, got {args.seed_start}")
    return args


def compare(paths: list[Path]) -> int:
    """Print one row per summary: rates, mission time, barrier, fallbacks."""
    rows = []
    for path in paths:
        try:
            rows.append(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as err:
            print(f"error: cannot read summary {path}: {err}", file=sys.stderr)
            return 2
    head = (f"{'scenario':14s} {'controller':10s} {'mode':9s} {'episodes':>8s} {'satisfied':>9s} {'collision':>9s} "
            f"{'speed viol.':>11s} {'total time':>10s} {'min b':>8s} {'first fallback':>14s} {'ladder 0/1/2/3':>18s}  missed")
    print(head)
    for r in rows:
        first = r["per_episode"][0]
        ladder = "/".join(str(r["ladder_counts"][k]) for k in ("0", "1", "2", "3"))
        missed = ", ".join(f"{t['name']} (window ends {t['window'][1]:g} s)" for t in first["tasks"]
                           if t["satisfied_at"] is None) or "-"
        print(f"{r['scenario']:14s} {r['controller']:10s} {str(r['mode']):9s} {r['episodes']:8d} "
              f"{r['satisfaction_rate']:9.3f} {r['collision_rate']:9.3f} {r['speed_violation_rate']:11.3f} "
              f"{_fmt(r['mean_total_time']):>10s} {_fmt(r['min_barrier']):>8s} "
              f"{_fmt(first['first_fallback_at']):>14s} {ladder:>18s}  {missed}")
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.compare is not None:
        return compare(args.compare)
    try:
        scenario = load_scenario(args.config)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out or Path("results") / f"{scenario.name}_{args.controller}_{args.mode}"
    existing = [name for name in OUTPUTS if (out / name).exists()]
    if existing and not args.overwrite:
        print(f"error: {out} already holds {', '.join(existing)}; pass --overwrite to replace them",
              file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)

    env = ShieldWrapper(StationEnv(scenario), mode=args.mode)
    base = env.unwrapped
    policy = lambda obs: np.zeros(3, dtype=np.float32)  # noqa: E731  (nominal: u_ref = 0)

    episodes, records, filter_times = [], [], []
    seeds = range(args.seed_start, args.seed_start + args.episodes)
    partial = False
    try:
        for seed in tqdm(seeds, desc=f"{scenario.name} {args.controller}/{args.mode}", unit="episode",
                         disable=args.no_progress):
            record = run_episode(env, policy, seed)
            if not records:
                records.append(record)  # the first episode is plotted
            episodes.append(episode_metrics(record, base))
            filter_times.append(record.filter_time)
    except KeyboardInterrupt:
        partial = True
        print(f"\ninterrupted: keeping the {len(episodes)} finished episode(s)", file=sys.stderr)
    if not episodes:
        print("error: no episode finished; nothing written", file=sys.stderr)
        return 130
    summary = summarize(episodes, scenario.name, args.controller, args.mode,
                        np.concatenate(filter_times), partial=partial)
    write_json(summary, out / "summary.json")

    first, rec = episodes[0], records[0]
    env.reset(seed=rec.seed)  # the world of the plotted episode
    tag = f"{scenario.name}, {args.controller}, {args.mode}, seed {rec.seed}"
    plot_trajectory(scenario, base.world, rec.states[:, :2], out / "trajectory.png", title=f"trajectory ({tag})")
    pauses = ~np.isfinite(rec.b)
    plot_speed(rec.times[:-1], rec.speed, rec.v_max_filter, out / "speed.png", pauses=pauses,
               title=f"speed against v_max ({tag})")
    plot_barrier(rec.times[:-1], rec.b, out / "barrier.png", title=f"b(x, t) ({tag})")

    print(f"\nTable I ({tag})")
    print(format_table_one(first, scenario.horizon))
    print(f"\nepisodes {summary['episodes']}: satisfaction {summary['satisfaction_rate']:.3f}, "
          f"collisions {summary['collision_rate']:.3f}, speed violations {summary['speed_violation_rate']:.3f}")
    print(f"first episode: robustness {first['robustness']:.4f} m, min b {_fmt(first['min_barrier'])} m, "
          f"max speed / v_max {first['max_speed_ratio']:.4f}, min clearance {_fmt(first['min_clearance'])} m")
    print(f"ladder counts {summary['ladder_counts']}; first fallback at {_fmt(first['first_fallback_at'])} s; "
          f"filter time median {summary['filter_time_us']['median']:.0f} us, p99 "
          f"{summary['filter_time_us']['p99']:.0f} us")
    print(f"wrote {out / 'summary.json'} and {', '.join(OUTPUTS[1:])}")
    return 0


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.4g}"


if __name__ == "__main__":
    sys.exit(main())
