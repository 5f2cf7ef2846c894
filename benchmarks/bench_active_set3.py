"""Benchmark the closed-form 3-unknown QP solver on filter-like problems (prints a table; not a test).

The problems are those of ``bench_active_set.py`` (the plain safety QP in z = u / u_max,
H = 2I, the filter's own 46 rows at random states). For each N the table gives, per
backend, N / (median wall time of one whole-batch solve over ``--repeats``), the
fraction of problems that need more than one iteration, the largest iteration count, and
the worst objective difference to ``active_set.solve_batch`` (relative, max(1, |obj|)).
``numpy`` is the default path for numpy arrays, the compiled kernel
(``active_set3_numba``); ``numpy array code`` the same algorithm as array code on numpy
(``compiled=False``), what torch runs. torch runs it on tensors made from the numpy arrays without a copy
(``torch.from_numpy``), with ``--threads`` intra-op threads; ``cuda`` rows appear where a
GPU is present (timed after ``torch.cuda.synchronize``).

    python benchmarks/bench_active_set3.py [--repeats 7] [--sizes 1 64 1024 8192 16384]
        [--backends numpy "numpy array code" torch_cpu cuda]   (those present; default all)
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _arguments import at_least
from bench_active_set import filter_like_problems

from stlcbf_gym.shield.active_set import SOLVED, solve_batch
from stlcbf_gym.shield.active_set3 import solve_batch3


def to_numpy(v) -> np.ndarray:
    return v.cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v)


def median_time(fn, repeats: int, sync=lambda: None) -> float:
    fn()  # warm-up
    sync()
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - tic)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7,
                        help="timed solves of each batch, after one warm-up; medians are printed (>= 1; default 7)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 8192, 16384], metavar="N",
                        help="batch sizes to time, problems (>= 1 each; default 1 64 1024 8192 16384)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads on the CPU (>= 1; default 1)")
    parser.add_argument("--generic", action="store_true", help="also time active_set.solve_batch (slow)")
    parser.add_argument("--backends", nargs="+", choices=["numpy", "numpy array code", "torch_cpu", "cuda"],
                        default=None, help="the solve_batch3 backends to time (default: all present)")
    args = parser.parse_args()
    at_least(parser, args, 1, "--repeats", "--sizes", "--threads")
    torch.set_num_threads(args.threads)
    H, f, A, lo, hi = filter_like_problems(max(args.sizes))

    backends = {"numpy": (lambda v: v, lambda: None), "numpy array code": (lambda v: v, lambda: None),
                "torch_cpu": (torch.from_numpy, lambda: None)}
    if torch.cuda.is_available():
        backends["cuda"] = (lambda v: torch.from_numpy(v).cuda(), torch.cuda.synchronize)
    if args.backends:
        backends = {name: backends[name] for name in args.backends if name in backends}
    print(f"filter-like QPs: n = 3, m = {A.shape[1]}; medians over {args.repeats} repeats; "
          f"torch threads {args.threads}")
    print(f"{'solver':<30}{'N':>7}{'solves/s':>12}{'us/solve':>10}{'>1 iter':>9}{'iters max':>10}{'|dobj| rel':>12}")
    for N in args.sizes:
        batch = tuple(np.ascontiguousarray(v) for v in (H, f[:N], A[:N], lo[:N], hi[:N]))
        generic = solve_batch(*batch)
        rows = []
        if args.generic:
            rows.append(("active_set.solve_batch", median_time(lambda: solve_batch(*batch), args.repeats), generic))
        for name, (convert, sync) in backends.items():
            data = tuple(convert(v) for v in batch)
            options = {"compiled": False} if name == "numpy array code" else {}
            t = median_time(lambda: solve_batch3(*data, **options), args.repeats, sync)
            rows.append((f"solve_batch3 {name}", t, solve_batch3(*data, **options)))
        for name, t, result in rows:
            status, iterations, objective = (to_numpy(getattr(result, k))
                                             for k in ("status", "iterations", "objective"))
            ok = (status == SOLVED) & (generic.status == SOLVED)
            worst = np.max(np.abs(objective[ok] - generic.objective[ok]) /
                           np.maximum(1.0, np.abs(generic.objective[ok])), initial=0.0)
            print(f"{name:<30}{N:>7}{N / t:>12.0f}{1e6 * t / N:>10.2f}{np.mean(iterations > 1):>9.1%}"
                  f"{int(iterations.max()):>10}{worst:>12.1e}", flush=True)


if __name__ == "__main__":
    main()
