"""``stlcbf-bench`` (``benchmarks/bench_shield.py``, ``make bench``): benchmark the shield
on the train station (prints figures; not a test).

For every step of a nominal (u_ref = 0) episode it times, with ``time.perf_counter``:
the whole shielded env step (``ShieldWrapper.step``), the safety filter alone
(``SafetyFilter.__call__``), and OSQP's own ``solve()`` call on the steps that solve a QP.
Medians and p99 are over all steps of ``--repeats`` episodes; the episode wall time is
the median over the repeats. The last line is one JSON object:
``shield_step_us_median, shield_step_us_p99, osqp_solve_us_median, ratio, episode_s``
(``ratio`` = shield step median / OSQP solve median), plus the filter-only figures and
the cost of a fresh OSQP set-up per step against the in-place update the filter uses.

    stlcbf-bench [--config configs/train_station.yaml] [--mode adaptive] [--repeats 5]

``--config`` defaults to the shipped ``train_station.yaml`` (in ``stlcbf_gym.CONFIG_DIR``);
a ``NAME.yaml`` or ``configs/NAME.yaml`` that does not exist here is the shipped file of
that name (:func:`stlcbf_gym.cli.resolve_config`).
The vector env's throughput has its own script, ``benchmarks/bench_vector.py``
(``make bench-vector``), which needs a checkout.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import osqp

from .. import CONFIG_DIR, ScenarioError, ShieldWrapper, StationEnv, load_scenario
from ..barrier import MODES
from ..shield.backend import OSQP_SETTINGS
from . import ConfigNotFound, resolve_config


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark command line; returns the exit status (0, or 2 for bad input)."""
    parser = argparse.ArgumentParser(description="Benchmark the shield on the train station (prints figures).")
    parser.add_argument("--config", type=Path, default=CONFIG_DIR / "train_station.yaml",
                        help="scenario YAML file (default: the shipped train_station.yaml; NAME.yaml or "
                             "configs/NAME.yaml that is not here: the shipped file of that name)")
    parser.add_argument("--mode", default=MODES[0], choices=MODES)
    parser.add_argument("--repeats", type=int, default=5, help="timed episodes (>= 1), after one warm-up episode")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    try:
        scenario = load_scenario(resolve_config(args.config))
    except ConfigNotFound as err:
        parser.error(str(err))
    except ScenarioError as err:
        parser.error(f"--config: {err}")
    env = ShieldWrapper(StationEnv(scenario), mode=args.mode, timing=True)
    action = np.zeros(3, dtype=np.float32)
    steps, filters, solves, episodes = [], [], [], []
    for repeat in range(args.repeats + 1):  # the first episode warms up and is not counted
        env.reset(seed=0)
        t_episode = time.perf_counter()
        n = 0
        while True:
            tic = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            elapsed = time.perf_counter() - tic
            n += 1
            if repeat:
                sf = info["safety_filter"]
                steps.append(elapsed)
                filters.append(sf["solve_time_s"])
                if sf["solver_iterations"] > 0:
                    solves.append(sf["osqp_solve_time_s"])
            if terminated or truncated:
                break
        if repeat:
            episodes.append((time.perf_counter() - t_episode, n))
    fresh, updated = fresh_setup_cost(env)
    us = lambda v, q=50: float(np.percentile(v, q) * 1e6)  # noqa: E731
    wall = float(np.median([e[0] for e in episodes]))
    n_steps = episodes[0][1]
    result = {
        "shield_step_us_median": us(steps), "shield_step_us_p99": us(steps, 99),
        "osqp_solve_us_median": us(solves), "ratio": us(steps) / us(solves),
        "episode_s": wall,
        "filter_us_median": us(filters), "filter_us_p99": us(filters, 99),
        "filter_ratio": us(filters) / us(solves),
        "episode_steps": n_steps, "episode_s_per_60s_at_dt_0.01": wall * 6000 / n_steps * (scenario.dt / 0.01),
        "qp_solves_per_step": len(solves) / len(steps),
        "fresh_setup_us_median": us(fresh), "update_solve_us_median": us(updated),
    }
    print(f"scenario {scenario.name} ({args.mode}), dt {scenario.dt} s, {args.repeats} episodes of {n_steps} steps")
    print(f"shielded env step : median {result['shield_step_us_median']:7.1f} us   p99 {result['shield_step_us_p99']:7.1f} us")
    print(f"safety filter     : median {result['filter_us_median']:7.1f} us   p99 {result['filter_us_p99']:7.1f} us")
    print(f"OSQP solve()      : median {result['osqp_solve_us_median']:7.1f} us   ({result['qp_solves_per_step']:.2f} solves per step)")
    print(f"ratio step / solve: {result['ratio']:.2f}   filter / solve: {result['filter_ratio']:.2f}   (target <= 2)")
    print(f"episode wall time : {wall:.3f} s for {n_steps * scenario.dt:.2f} s simulated "
          f"({result['episode_s_per_60s_at_dt_0.01']:.3f} s per 60 s at dt = 0.01; target < 1 s)")
    print(f"OSQP per QP step  : update+solve {result['update_solve_us_median']:.1f} us, fresh setup+solve "
          f"{result['fresh_setup_us_median']:.1f} us ({result['fresh_setup_us_median'] / result['update_solve_us_median']:.1f}x)")
    print(json.dumps(result))
    return 0


def fresh_setup_cost(env, n: int = 400) -> tuple[list[float], list[float]]:
    """Wall time of OSQP update+solve (as the filter does) against a fresh setup+solve of
    the same problems, on the first ``n`` QPs of an episode."""
    backend = env.filter.qp.backend
    problems = []
    original = backend.solve

    def recording(q, l, u, Ax):
        if len(problems) < n:
            problems.append((q.copy(), l.copy(), u.copy(), Ax.copy()))
        return original(q, l, u, Ax)

    backend.solve = recording
    env.reset(seed=0)
    while len(problems) < n:
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        if terminated or truncated:
            break
    backend.solve = original
    P, A, _, _ = backend._data
    fresh, updated = [], []
    backend.reset()
    for q, l, u, Ax in problems:
        tic = time.perf_counter()
        original(q, l, u, Ax)
        updated.append(time.perf_counter() - tic)
        A_step = A.copy()
        A_step.data[:] = Ax
        tic = time.perf_counter()
        solver = osqp.OSQP()
        solver.setup(P, q, A_step, l, u, **OSQP_SETTINGS)
        solver.solve(raise_error=False)
        fresh.append(time.perf_counter() - tic)
    return fresh, updated
