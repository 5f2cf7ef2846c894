"""Benchmark the batched exact QP solver on filter-like problems (prints a table; not a test).

The problems are the plain safety QP in ``z = u / u_max`` (n = 3, ``H = 2I``,
``f = -2 z_ref``) with the filter's own rows from :class:`ConstraintSet` at random
states: 1 STL row, 32 speed-polygon edges, 6 obstacles, 4 walls and the 3 wheel bounds
(m = 46). Each row of the table is the median over ``--repeats`` solves of the whole
batch; ``solves/s`` = N / that median. For comparison, per call on the same problems:
quadprog (Goldfarb-Idnani in Fortran, with the absent bounds left out) and OSQP as the
filter calls it (:class:`SlackQP`, updated in place, warm-started). The last columns
check exactness against quadprog on the same problems.

    python benchmarks/bench_active_set.py [--repeats 7] [--sizes 1 64 1024 8192]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import contextmanager

import numpy as np
import quadprog
from _arguments import at_least

from stlcbf_gym.robot import OmniRobot
from stlcbf_gym.shield.active_set import SOLVED, solve_batch
from stlcbf_gym.shield.backend import SlackQP
from stlcbf_gym.shield.constraints import NO_BOUND, ConstraintSet

N_SIDES, N_OBSTACLES = 32, 6


def filter_like_problems(N: int, seed: int = 0):
    """N plain filter QPs at random states of a 20 x 12 m room: H (3, 3), f (N, 3),
    A (N, 46, 3), lo and hi (N, 46), in z = u / u_max."""
    rng = np.random.default_rng(seed)
    robot = OmniRobot()
    rows = ConstraintSet(robot, N_SIDES, N_OBSTACLES, (0.0, 20.0, 0.0, 12.0), k_alpha=1.0, k_obstacle=2.0,
                         k_wall=2.0, margin=0.05)
    A = np.empty((N, rows.m, 3))
    lo, hi = np.empty((N, rows.m)), np.empty((N, rows.m))
    for i in range(N):
        p = rng.uniform((0.5, 0.5), (19.5, 11.5))
        to_goal = rng.normal(size=2)
        rows.update(p, rng.uniform(-np.pi, np.pi), b=rng.uniform(-0.2, 2.0), db_dp=to_goal / np.linalg.norm(to_goal),
                    db_dt=rng.uniform(-1.5, 0.0), v_max=rng.choice([1.5, 3.0]),
                    obs_pos=p + rng.uniform(-3.0, 3.0, (N_OBSTACLES, 2)),
                    obs_vel=rng.normal(0.0, 0.5, (N_OBSTACLES, 2)), obs_radius=np.full(N_OBSTACLES, 0.3))
        A[i] = rows.A * robot.u_max
        lo[i], hi[i] = rows.lower, rows.upper
    z_ref = rng.uniform(-1.1, 1.1, (N, 3))
    return 2.0 * np.eye(3), -2.0 * z_ref, A, lo, hi


def quadprog_solve(H, f, A, lo, hi):
    """One problem through quadprog: x, or None where it finds none."""
    lower, upper = np.abs(lo) < NO_BOUND, np.abs(hi) < NO_BOUND
    C = np.vstack([A[lower], -A[upper]])
    try:
        return quadprog.solve_qp(H, -f, C.T, np.concatenate([lo[lower], -hi[upper]]), 0)[0]
    except ValueError:
        return None


@contextmanager
def quiet_stdout():
    """Silence file descriptor 1 (OSQP's C code prints "Polishing not needed" when the
    optimum has no active row)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7,
                        help="timed solves of each batch, after one warm-up; medians are printed (>= 1; default 7)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 8192], metavar="N",
                        help="batch sizes to time, problems (>= 1 each; default 1 64 1024 8192)")
    parser.add_argument("--per-call", type=int, default=1000,
                        help="problems timed one by one (quadprog, OSQP) (>= 1; default 1000)")
    args = parser.parse_args()
    at_least(parser, args, 1, "--repeats", "--sizes", "--per-call")
    H, f, A, lo, hi = filter_like_problems(max(max(args.sizes), args.per_call))

    print(f"filter-like QPs: n = 3, m = {A.shape[1]}; medians over {args.repeats} repeats")
    print(f"{'solver':<28}{'N':>6}{'solves/s':>12}{'us/solve':>10}{'solved':>8}{'iters max':>10}"
          f"{'|dobj| rel':>12}")
    for N in args.sizes:
        batch = (H, f[:N], A[:N], lo[:N], hi[:N])
        t = median_time(lambda: solve_batch(*batch), args.repeats)
        result = solve_batch(*batch)
        worst = 0.0
        for i in range(min(N, 500)):
            x = quadprog_solve(H, f[i], A[i], lo[i], hi[i])
            if x is not None and result.status[i] == SOLVED:
                obj = 0.5 * x @ H @ x + f[i] @ x
                worst = max(worst, abs(result.objective[i] - obj) / max(1.0, abs(obj)))
        print(f"{'active_set.solve_batch':<28}{N:>6}{N / t:>12.0f}{1e6 * t / N:>10.2f}"
              f"{np.mean(result.status == SOLVED):>8.1%}{int(result.iterations.max()):>10}{worst:>12.1e}")

    K = args.per_call
    t = median_time(lambda: [quadprog_solve(H, f[i], A[i], lo[i], hi[i]) for i in range(K)], args.repeats)
    solved = np.mean([quadprog_solve(H, f[i], A[i], lo[i], hi[i]) is not None for i in range(K)])
    print(f"{'quadprog, per call':<28}{1:>6}{K / t:>12.0f}{1e6 * t / K:>10.2f}{solved:>8.1%}")

    qp = SlackQP(np.eye(3), A.shape[1])
    z_ref = -f / 2.0
    with quiet_stdout():
        t = median_time(lambda: [qp.solve(z_ref[i], A[i], lo[i], hi[i]) for i in range(K)], args.repeats)
        solved = np.mean([qp.solve(z_ref[i], A[i], lo[i], hi[i]).x is not None for i in range(K)])
    print(f"{'OSQP (SlackQP), per call':<28}{1:>6}{K / t:>12.0f}{1e6 * t / K:>10.2f}{solved:>8.1%}")


if __name__ == "__main__":
    main()
