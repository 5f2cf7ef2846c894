"""``stlcbf-soak`` (``benchmarks/soak.py``): many shielded episodes on the randomised
station, counted by the plant (:mod:`stlcbf_gym.stress`).

    stlcbf-soak --episodes 10000 --workers 2 [--dt 0.01] [--horizon-scale 1]
        [--policies random,chase_person,ram,flip,extremes] [--mode adaptive]
        [--seed-start 1000000] [--fast-people] [--progress] [--journal results/soak/journal.jsonl]
        [--num-envs 1] [--solver osqp|exact] [--report [--replay N]] [--plot soak.png]
        [--backend local|ray [--address ADDR]]

With ``--journal`` every finished episode is recorded at once, and the same command run
again resumes where an interrupt (Ctrl-C, a lost session) left off; the 10,000-episode
soak at dt = 0.01 takes about 4 h on two cores. Ctrl-C prints the summary of the finished
episodes with ``"partial": true`` and exits with 130. ``--backend ray`` runs the episodes as
Ray tasks (:mod:`stlcbf_gym.backends`), here or on the cluster at ``--address``: the same
counts, the same journal, resumable from either backend.

The last line printed is one JSON object with the keys ``episodes``, ``collisions``,
``speed_violations``, ``uncovered_negative_b_steps``, ``ladder_counts``, ``exceptions``
and ``wall_s`` (plus details). Exit status: 0 clean, 1 a collision, speed violation,
uncovered ``b < 0`` step or exception, 2 bad arguments or an unusable journal, 130 partial.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from ..policies import POLICIES
from ..scenario import ScenarioError
from .. import stress
from ..backends import add_backend_arguments, backend_from_args
from ..barrier import MODES
from ..stress import DEFAULT_POLICIES, DEFAULT_SEED_START, SOAK_DT, engine_of, solver_of

MAX_NUM_ENVS = 65_536


def _policy_list(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in POLICIES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"--policies: unknown {unknown or '(empty)'}; allowed: {sorted(POLICIES)}")
    return names


def build_parser() -> argparse.ArgumentParser:
    """The soak's command line."""
    parser = argparse.ArgumentParser(description="Safety soak: many shielded episodes on the randomised "
                                     "train station, counted by the plant.")
    parser.add_argument("--episodes", type=int, default=10_000, help="number of episodes (>= 1)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (>= 1)")
    parser.add_argument("--dt", type=float, default=None, help=f"control step, s (default {SOAK_DT}, the paper's)")
    parser.add_argument("--horizon-scale", type=float, default=1.0,
                        help="scale the mission's windows and horizon (1 = 60 s; 0.5 = 30 s)")
    parser.add_argument("--policies", type=_policy_list, default=DEFAULT_POLICIES,
                        help=f"comma-separated, round-robin (default {','.join(DEFAULT_POLICIES)})")
    parser.add_argument("--mode", choices=MODES, default="adaptive", help="the shield's barrier mode")
    parser.add_argument("--seed-start", type=int, default=DEFAULT_SEED_START,
                        help=f"seed of episode 0 (default {DEFAULT_SEED_START}, disjoint from the tests' seeds)")
    parser.add_argument("--fast-people", action="store_true",
                        help="people up to 1.86 m/s (faster than the robot may move near them)")
    parser.add_argument("--num-envs", type=int, default=1,
                        help="episodes stepped at once per worker (>= 1): 1 = one env per episode; N > 1 = the "
                             "vector env (exact solver)")
    parser.add_argument("--solver", choices=("osqp", "exact"), default=None,
                        help="the filter's QP solver (default: osqp with --num-envs 1; --num-envs N > 1 is exact)")
    parser.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    add_backend_arguments(parser)
    parser.add_argument("--journal", type=Path, default=None,
                        help="record each finished episode in this JSON-lines file and skip, on a re-run with the "
                             "same arguments and code, those already recorded (a long soak survives Ctrl-C)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write a PNG of per-episode min clearance and min b, and the rung shares, per policy")
    parser.add_argument("--replay", type=int, default=0, metavar="N",
                        help="with --report: re-run N of the journal's episodes with this code and check that every "
                             "recorded count is identical (a journal written by other code)")
    parser.add_argument("--report", action="store_true",
                        help="with --journal: run nothing, summarise the episodes the journal holds (while a soak "
                             "writes it, too)")
    return parser


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse bad arguments by name (``parser.error``: exit 2) before any episode runs."""
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if not 1 <= args.num_envs <= MAX_NUM_ENVS:
        parser.error(f"--num-envs must lie in [1, {MAX_NUM_ENVS}], got {args.num_envs}")
    if args.num_envs > 1 and args.solver == "osqp":
        parser.error(f"--num-envs {args.num_envs} runs the vector env, whose solver is exact: --solver osqp needs "
                     f"--num-envs 1")
    if args.seed_start < 0:
        parser.error(f"--seed-start must be >= 0, got {args.seed_start}")
    if args.dt is not None and not args.dt > 0:
        parser.error(f"--dt must be > 0 s, got {args.dt}")
    if not 0 < args.horizon_scale < math.inf:
        parser.error(f"--horizon-scale must be a finite number > 0, got {args.horizon_scale}")
    try:  # the scenario every worker builds, checked once here
        stress.randomised_station(args.dt, args.horizon_scale, args.fast_people)
    except ScenarioError as err:
        parser.error(f"--dt {args.dt} / --horizon-scale {args.horizon_scale} give an invalid station: {err}")
    if args.plot is not None and not args.plot.parent.is_dir():
        parser.error(f"--plot {args.plot}: folder {args.plot.parent} does not exist")
    if args.report and args.journal is None:
        parser.error("--report needs --journal")
    if args.replay and not args.report:
        parser.error("--replay needs --report (it re-runs a journal's episodes)")
    if args.replay < 0:
        parser.error(f"--replay must be >= 0, got {args.replay}")


def print_result(args: argparse.Namespace, result: dict) -> None:
    """The human-readable lines, then the one-line JSON summary (last)."""
    dt = args.dt if args.dt is not None else SOAK_DT
    print(f"soak: {result['episodes']} episodes ({result['steps']} steps), dt {dt} s, mission x{args.horizon_scale}, "
          f"mode {args.mode}, {engine_of(args.num_envs)} engine ({args.num_envs} env(s) per worker, solver "
          f"{solver_of(args.num_envs, args.solver)}), {args.workers} workers, {result['wall_s']:.1f} s")
    print(f"collisions {result['collisions']}, speed violations {result['speed_violations']}, "
          f"uncovered b < 0 steps {result['uncovered_negative_b_steps']} (all b < 0 steps {result['negative_b_steps']}), "
          f"exceptions {result['exceptions']}, solver faults {result['solver_faults']}")
    print(f"ladder counts {result['ladder_counts']}")
    for name, p in result["per_policy"].items():
        print(f"  {name:14s} {p['episodes']:6d} ep  past rung 0: {100 * p['rate_steps_past_rung_0']:.3f}% of steps, "
              f"{p['episodes_past_rung_0']} ep  ladder {p['ladder_counts']}  min clearance {p['min_clearance']} m  "
              f"min b {p['min_b']} m  max speed ratio {p['max_speed_ratio']}")
    for e in result["exception_list"]:
        print(f"  exception {e['policy']} seed {e['seed']}: {e['error'].splitlines()[0]}")
    if args.plot is not None and result["episode_results"]:
        stress.plot_soak(result["episode_results"], args.plot)
        print(f"plot: {args.plot}")
    summary = {k: result[k] for k in ("episodes", "collisions", "speed_violations", "uncovered_negative_b_steps",
                                      "ladder_counts", "exceptions", "wall_s", "steps", "negative_b_steps",
                                      "solver_faults", "satisfied_episodes")}
    summary["per_policy_rate_past_rung_0"] = {k: round(p["rate_steps_past_rung_0"], 6)
                                              for k, p in result["per_policy"].items()}
    summary["partial"] = result["partial"]
    print(json.dumps(summary))


def main(argv: list[str] | None = None) -> int:
    """Run the soak command line; returns the exit status (module docstring)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_args(parser, args)
    backend = backend_from_args(parser, args)
    try:
        result = stress.soak(args.episodes, workers=args.workers, dt=args.dt, horizon_scale=args.horizon_scale,
                             policies=args.policies, mode=args.mode, seed_start=args.seed_start,
                             fast_people=args.fast_people, progress=args.progress, journal=args.journal,
                             report_only=args.report, num_envs=args.num_envs, solver=args.solver,
                             runner=backend.run_unordered)
        if args.report and result["journal_code"] != (code := stress.code_fingerprint()):
            print(f"note: the journal was written by code {result['journal_code']}; this code is {code}",
                  file=sys.stderr)
        if args.replay and result["episode_results"]:
            differ = stress.replay(result["episode_results"], args.replay, dt=args.dt,
                                   horizon_scale=args.horizon_scale, fast_people=args.fast_people, mode=args.mode,
                                   num_envs=args.num_envs, solver=args.solver)
            replayed = min(args.replay, len(result["episode_results"]))
            print(f"replay: {replayed - len(differ)} of {replayed} episodes identical with this code"
                  + (f"; differ: seeds {differ}" if differ else ""))
    except ValueError as err:  # a journal written with other arguments or code
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    print_result(args, result)
    if result["partial"] and not args.report:
        print(f"partial: {result['episodes']} of {args.episodes} episodes"
              + (f"; re-run the same command to resume from {args.journal}" if args.journal else ""), file=sys.stderr)
        return 130
    clean = not (result["collisions"] or result["speed_violations"] or result["uncovered_negative_b_steps"]
                 or result["exceptions"])
    return 0 if clean else 1
