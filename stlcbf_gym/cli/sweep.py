"""``stlcbf-sweep`` (``agents/sweep.py``): sweep the safety filter's parameters, dt and
PPO against mission time on Ray Tune (:mod:`stlcbf_gym.sweep`).

    stlcbf-sweep --config configs/sweep.yaml [--out results/sweep] [--workers 2]
        [--address ADDR]

Writes ``results.csv``, ``results.md`` and ``mission_time_vs_satisfaction.png`` into
``--out`` (default ``results/sweep/<name>``); the same command again resumes an
interrupted sweep from Tune's state there. ``--address`` joins a running Ray cluster
(``auto``, ``HOST:PORT``; refused if nothing answers there within
``stlcbf_gym.backends.ADDRESS_TIMEOUT_S`` = 5 s); without it Ray starts on this machine
with ``--workers`` CPUs. ``--config NAME.yaml`` or ``configs/NAME.yaml`` that does not exist
here is the shipped file of that name (:func:`stlcbf_gym.cli.resolve_config`).
At most ``--workers`` trials run at once. Needs the ray extra (``pip install
'stlcbf_gym[ray]'``); ``--help`` and the config's checks work without it (Ray is imported
only to run). Exit status: 0 done, 1 a trial failed, 2 bad input, 130 interrupted (rerun
to resume).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..backends import ADDRESS_TIMEOUT_S


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, required=True, help="sweep YAML (e.g. configs/sweep.yaml; NAME.yaml or configs/NAME.yaml that is not here: the "
                             "shipped file of that name)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default results/sweep/<name>)")
    parser.add_argument("--workers", type=int, default=2, help="trials at once (>= 1)")
    parser.add_argument("--address", default=None,
                        help=f"Ray cluster to join (auto, HOST:PORT, ray://HOST:10001; refused if nothing answers "
                             f"there within {ADDRESS_TIMEOUT_S:g} s)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    from ..backends import check_address
    from ..sweep import SweepError, load_sweep, run_sweep
    from . import resolve_config

    try:
        args.config = resolve_config(args.config)  # as given, or the shipped file of that name
        config, _ = load_sweep(args.config)
        import ray  # noqa: F401  (a clear error before any work)
        if args.address is not None:  # refused at once, not after minutes of Ray's retries
            check_address(args.address, "--address")
    except ImportError:
        print("error: the sweep runs on Ray Tune: pip install 'stlcbf_gym[ray]'", file=sys.stderr)
        return 2
    except ValueError as err:  # ConfigNotFound, SweepError, an --address where nothing answers
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out or Path("results") / "sweep" / config.name
    try:
        rows = run_sweep(args.config, out, args.workers, args.address)
    except KeyboardInterrupt:
        print(f"\ninterrupted: run the same command to resume from {out}", file=sys.stderr)
        return 130
    except SweepError as err:  # a folder holding another sweep
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # a trial failed: its error, Tune's state kept for a resume
        print(f"error: {err}", file=sys.stderr)
        return 1
    print((out / "results.md").read_text(), end="")
    print(f"{len(rows)} trials; wrote {out / 'results.csv'}, {out / 'results.md'}, "
          f"{out / 'mission_time_vs_satisfaction.png'}")
    return 0
