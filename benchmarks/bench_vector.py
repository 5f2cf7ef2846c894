"""Benchmark the batched engine against the single-robot path (prints figures; not a test).

Everything is measured side by side in one run, as steps per second of the whole env
step (median over ``--repeats`` timed blocks, after a warm-up; at each N the backends'
and the unshielded env's blocks alternate), on one of two workloads:
``--workload random`` (default), the randomised station (``configs/train_station_random.yaml``)
with uniformly random actions, or ``--workload nominal``, the paper's train station
(``configs/train_station.yaml``) with the zero action (the minimum-norm controller):

* ``single_osqp_steps_per_s``: ``ShieldWrapper(StationEnv)``, OSQP with the exact certifier
  (today's single path); ``single_exact_steps_per_s``: the same with ``filter.solver: exact``;
* ``batch_steps_per_s[N][backend]``: ``StationVectorEnv(N, shield="adaptive")`` with the QPs on
  numpy (the compiled kernel), torch CPU and CUDA (where present); ``unshielded_batch_steps_per_s[N]``;
* ``compiled_over_array_code``: at N = 1024, shielded steps/s with the shield's compiled
  plain rung (rows, numba kernel and check in blocks that stay in cache) over the same
  rung with its QPs solved by ``solve_batch3(compiled=False)`` (the array code on numpy,
  with its input checks), measured in alternating blocks: what numba buys;
* ``shielded_batch_over_single_osqp`` and ``shielded_over_unshielded`` at N = 1024 (numpy);
* ``fallback_cost_1pct``: the shield's time per call at N = 1024 with 1 % of the robots
  put at an obstacle's centre (every rung fails up to the emergency one) over the same
  batch without them (the two calls alternate);
* ``bytes_per_robot``: what one more robot adds to the peak memory traced (``tracemalloc``, numpy's
  buffers included) over building, resetting and stepping a shielded vector env: the slope of
  that peak between N = 8192 and N = 65,536 (``--memory-sizes``, whatever ``--sizes`` says;
  the rungs form their rows 64 robots at a time, so the per-robot peak at small N, which
  carries the fixed part, overstates a large batch);
  ``bytes_at_1e6_robots``, the peak at N = 10^6 on that line, and ``robots_in_4GB`` follow, and
  ``memory_sizes``, the two N. This part builds 8192 robots twice and 65,536 once (a few minutes on
  a small machine); ``--memory-sizes none`` skips it, and then these keys are all null;
* ``ppo_fps_vector`` and ``ppo_fps_subproc`` (``--ppo-steps`` > 0): SB3 PPO's env steps/s under the
  shield with the same rollout size, on the vector env and on today's SubprocVecEnv path.

The last line is one JSON object with these keys.

    python benchmarks/bench_vector.py [--repeats 5] [--sizes 1 64 1024 8192] [--ppo-steps 20000]
        [--workload random] [--memory-sizes 8192 65536 | none]
        [--backends numpy torch_cpu cuda]   (those present; e.g. numpy cuda at large N, where torch CPU is slow)
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import yaml
from _arguments import at_least

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.core import rungs as core_rungs
from stlcbf_gym.core import shield as core_shield
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.shield import active_set3

WORKLOADS = {"random": CONFIG_DIR / "train_station_random.yaml", "nominal": CONFIG_DIR / "train_station.yaml"}
CONFIG = WORKLOADS["random"]
ACTION_SCALE = 1.0  # 0 for the nominal workload: zero actions


def scenario(solver: str) -> dict:
    data = yaml.safe_load(CONFIG.read_text())
    data.setdefault("filter", {})["solver"] = solver
    return data


def single_rate(solver: str, steps: int, repeats: int) -> float:
    """Shielded single-env steps/s (median of ``repeats`` blocks of ``steps``)."""
    env = ShieldWrapper(StationEnv(scenario(solver)), timing=False)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    rates = []
    for block in range(repeats + 1):
        tic = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(ACTION_SCALE * rng.uniform(-1.0, 1.0, 3))
            if terminated or truncated:
                env.reset()
        if block:  # the first block warms up
            rates.append(steps / (time.perf_counter() - tic))
    return float(np.median(rates))


def batch_rates(n: int, setups: dict[str, tuple[str | None, str | None]], steps: int, repeats: int) -> dict:
    """Vector-env steps/s (robot steps: N per call) of each setup ``name: (shield, device)``,
    median of ``repeats`` blocks; the setups' blocks alternate, so that a shared machine's
    load falls on all of them alike."""
    envs = {name: StationVectorEnv(n, CONFIG, shield=shield, device=device) for name, (shield, device) in setups.items()}
    for venv in envs.values():
        venv.reset(seed=0)
    actions = ACTION_SCALE * np.random.default_rng(0).uniform(-1.0, 1.0, (steps, n, 3))
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for block in range(repeats + 1):
        for name, venv in envs.items():
            tic = time.perf_counter()
            for k in range(steps):
                venv.step(actions[k])
            if block:  # the first block warms up
                rates[name].append(n * steps / (time.perf_counter() - tic))
    return {name: float(np.median(r)) for name, r in rates.items()}


def compiled_over_array_code(n: int, steps: int, repeats: int) -> float:
    """Shielded steps/s at N with the shield's compiled plain rung over the same rung with
    its QPs solved by the array code on numpy (the rows formed and checked by the same
    compiled passes), the two in alternating blocks on twin envs (same seed, same actions)."""
    twins = [StationVectorEnv(n, CONFIG, shield="adaptive") for _ in range(2)]
    for venv in twins:
        venv.reset(seed=0)
    actions = ACTION_SCALE * np.random.default_rng(0).uniform(-1.0, 1.0, (steps, n, 3))
    compiled = core_rungs._plain_rung

    def array_code(rows, sub, u_ref, checked_from, stl_off, qp, feasibility_tol, u, status, iterations, failed):
        A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
        two_Q, L_inv, diagonal, H, tol, max_iter, start = qp
        k, m = len(sub), A.shape[1]
        Az, lo, hi, f, inside = np.empty((k, m, 3)), np.empty((k, m)), np.empty((k, m)), np.empty((k, 3)), np.zeros(k, bool)
        formed = core_rungs._gather_qp_rows(A, lower, upper, sub, scaled, u_max, A_fixed, tight, row_scale, True,
                                             u_ref, two_Q, checked_from, Az, lo, hi, f, inside)
        u[sub[inside]], status[sub[inside]], failed[inside] = u_ref[sub[inside]], core_rungs.REFERENCE_FEASIBLE, False
        start[sub[inside]] = -1
        if stl_off:
            lo[:formed, stl] = -core_rungs.NO_BOUND
        result = active_set3.solve_batch3(H[0], f[:formed], Az[:formed], lo[:formed], hi[:formed], tol=tol,
                                          max_iter=max_iter, start=start[sub[~inside]], compiled=False)
        start[sub[~inside]] = core_shield.next_start(result)
        fail = np.empty(formed, dtype=bool)
        core_rungs._accept(result.x, result.solved, result.status, result.iterations, sub[~inside], u_max, A, lower,
                            upper, checked_from, np.zeros(formed), feasibility_tol, u, status, iterations, fail)
        failed[~inside] = fail

    rates: dict[str, list[float]] = {"compiled": [], "array": []}
    try:
        for block in range(repeats + 1):
            for (name, rung), venv in zip((("compiled", compiled), ("array", array_code)), twins):
                core_rungs._plain_rung = rung  # the rungs look it up at each call
                tic = time.perf_counter()
                for k in range(steps):
                    venv.step(actions[k])
                if block:
                    rates[name].append(n * steps / (time.perf_counter() - tic))
    finally:
        core_rungs._plain_rung = compiled
    return float(np.median(rates["compiled"]) / np.median(rates["array"]))


def fallback_cost(n: int, repeats: int) -> dict:
    """The shield's call time with 1 % of the robots on every rung against none: medians
    over ``25 * repeats`` calls of each batch, alternating (a call takes about a
    millisecond, so a handful of them is at the mercy of this machine's noise)."""
    venv = StationVectorEnv(n, CONFIG, shield="adaptive")
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        venv.step(rng.uniform(-1.0, 1.0, (n, 3)))
    shield, state, t = venv.filter, venv.state.copy(), venv.time
    u_ref = rng.uniform(-1.0, 1.0, (n, 3)) * venv.robot.u_max
    activated = np.zeros_like(venv._activated)
    falling = state.copy()
    some = rng.choice(n, max(1, n // 100), replace=False)
    pos, _, radii = venv.world.obstacles(t)
    angle = rng.uniform(0.0, 2.0 * np.pi, len(some))  # inside their first obstacle, half way out from its
    falling[some, :2] = pos[some, 0] + 0.5 * radii[some, 0, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    # centre (at the centre itself a row's normal is undefined and its bounds of order 1e11)
    samples: dict[str, list[float]] = {"none": [], "1pct": []}
    rungs = {}
    for call in range(25 * repeats + 1):  # the two batches alternate; the first call of each warms up
        for name, s in (("none", state), ("1pct", falling)):
            tic = time.perf_counter()
            _, report = shield(s, t, u_ref, activated)
            if call:
                samples[name].append(time.perf_counter() - tic)
            rungs[name] = np.bincount(report["ladder"], minlength=4).tolist()
    times = {name: float(np.median(v)) for name, v in samples.items()}
    return {"ratio": times["1pct"] / times["none"], "ms_none": times["none"] * 1e3, "ms_1pct": times["1pct"] * 1e3,
            "rungs_1pct": rungs["1pct"]}


def peak_bytes(n: int, config: dict | None = None) -> int:
    """Peak traced memory (bytes) over building, resetting and stepping (twice) a shielded
    vector env of N robots (of ``config``, default the workload's)."""
    tracemalloc.start()
    venv = StationVectorEnv(n, CONFIG if config is None else config, shield="adaptive")
    venv.reset(seed=0)
    for _ in range(2):
        venv.step(np.zeros((n, 3)))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del venv
    return peak


MEMORY_SIZES = (8192, 65_536)  # the published bytes_per_robot's two sizes
MEMORY_KEYS = ("bytes_per_robot", "bytes_at_1e6_robots", "robots_in_4GB", "peak_bytes", "memory_sizes")


def memory(small: int = MEMORY_SIZES[0], large: int = MEMORY_SIZES[1]) -> dict:
    """Bytes per robot as the slope of the peak between two sizes, and its line's figures
    (after a first, untimed build: imports and one-off caches are no robot's); the keys of
    :data:`MEMORY_KEYS` (``robots_in_4GB`` None where the slope is not positive)."""
    if not 1 <= small < large:
        raise ValueError(f"memory needs 1 <= small < large robots, got {small} and {large}")
    peak_bytes(small)
    low, high = peak_bytes(small), peak_bytes(large)
    slope = (high - low) / (large - small)
    base = low - slope * small
    return {"bytes_per_robot": slope, "bytes_at_1e6_robots": base + slope * 1e6,
            "robots_in_4GB": int((4e9 - base) / slope) if slope > 0 else None, "peak_bytes": {small: low, large: high},
            "memory_sizes": [small, large]}


def memory_sizes(values: list[str]) -> tuple[int, int] | None:
    """``--memory-sizes``: two robot counts SMALL < LARGE, or None for ``none`` / ``0`` (skip);
    ValueError otherwise."""
    if len(values) == 1 and values[0].strip().lower() in ("none", "0"):
        return None
    if len(values) != 2:
        raise ValueError("two robot counts")
    small, large = (int(v) for v in values)
    if not 1 <= small < large:
        raise ValueError("1 <= SMALL < LARGE")
    return small, large


def devices(wanted: list[str] | None = None) -> list[tuple[str, str | None]]:
    """The backends ``(name, device)`` to measure: numpy, torch CPU and CUDA where a GPU is
    present, or those of them named in ``wanted``."""
    out = [("numpy", None), ("torch_cpu", "cpu")]
    try:
        import torch

        if torch.cuda.is_available():
            out.append(("cuda", "cuda"))
    except ImportError:
        pass
    return [(name, dev) for name, dev in out if wanted is None or name in wanted]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5,
                        help="timed blocks per figure, after one warm-up block; medians are reported "
                             "(>= 1; default %(default)s)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 8192], metavar="N",
                        help="vector-env sizes to time, robots (>= 1 each; default 1 64 1024 8192); the ratios, "
                             "compiled_over_array_code and fallback_cost_1pct need 1024 among them")
    parser.add_argument("--ppo-steps", type=int, default=0,
                        help="env steps per PPO measurement (0: skip; default %(default)s)")
    parser.add_argument("--workload", choices=sorted(WORKLOADS), default="random",
                        help="random: the randomised station with random actions; nominal: the paper's station "
                             "with the zero action (default %(default)s; `make bench-vector` runs both)")
    parser.add_argument("--memory-sizes", nargs="+", default=[str(n) for n in MEMORY_SIZES], metavar="N",
                        help=f"the two robot counts SMALL LARGE whose peak memory's slope is bytes_per_robot "
                             f"(default {MEMORY_SIZES[0]} {MEMORY_SIZES[1]}, the published figure's; builds SMALL "
                             f"twice and LARGE once, minutes on a small machine), or none (or 0) to skip it: its "
                             f"JSON keys are then null")
    parser.add_argument("--backends", nargs="+", choices=["numpy", "torch_cpu", "cuda"], default=None,
                        help="the shielded vector env's backends to measure (default: all present; numpy is "
                             "always measured, the other figures are its)")
    args = parser.parse_args()
    at_least(parser, args, 1, "--repeats", "--sizes")
    at_least(parser, args, 0, "--ppo-steps")
    try:
        args.memory_sizes = memory_sizes(args.memory_sizes)
    except ValueError:
        parser.error(f"--memory-sizes must be two robot counts SMALL LARGE with 1 <= SMALL < LARGE, or none (or 0) "
                     f"to skip, got {' '.join(args.memory_sizes)}")
    backends = devices(sorted({"numpy", *args.backends}) if args.backends else None)
    if args.backends and "cuda" in args.backends and "cuda" not in dict(backends):
        print("no CUDA device here: the cuda backend is left out", file=sys.stderr)
    global CONFIG, ACTION_SCALE
    CONFIG, ACTION_SCALE = WORKLOADS[args.workload], 1.0 if args.workload == "random" else 0.0

    result: dict = {"machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}",
                    "workload": args.workload}
    result["single_osqp_steps_per_s"] = single_rate("osqp", 500, args.repeats)
    result["single_exact_steps_per_s"] = single_rate("exact", 500, args.repeats)
    result["batch_steps_per_s"], result["unshielded_batch_steps_per_s"] = {}, {}
    for n in args.sizes:
        steps = max(5, min(200, 50_000 // n))  # blocks of about 50,000 robot steps
        rates = batch_rates(n, {**{name: ("adaptive", dev) for name, dev in backends}, "unshielded": (None, None)},
                            steps, args.repeats)
        result["unshielded_batch_steps_per_s"][n] = rates.pop("unshielded")
        result["batch_steps_per_s"][n] = rates
        print(f"N = {n}: {result['batch_steps_per_s'][n]}, unshielded {result['unshielded_batch_steps_per_s'][n]:.0f}",
              file=sys.stderr)
    if 1024 in result["batch_steps_per_s"]:
        shielded = result["batch_steps_per_s"][1024]["numpy"]
        result["shielded_batch_over_single_osqp"] = shielded / result["single_osqp_steps_per_s"]
        result["shielded_over_unshielded"] = shielded / result["unshielded_batch_steps_per_s"][1024]
        result["compiled_over_array_code"] = compiled_over_array_code(1024, 20, args.repeats)
        result["fallback_cost_1pct"] = fallback_cost(1024, args.repeats)
    result.update(memory(*args.memory_sizes) if args.memory_sizes else dict.fromkeys(MEMORY_KEYS))
    if args.ppo_steps:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from ppo_fps import measure

        result["ppo_fps_vector"] = measure("vector", args.ppo_steps)
        result["ppo_fps_subproc"] = measure("subproc", args.ppo_steps)

    print(f"{'path':<28}{'N':>7}{'numpy':>12}{'torch_cpu':>12}{'cuda':>12}{'unshielded':>12}   (steps/s)")
    print(f"{'single, OSQP + certifier':<28}{1:>7}{result['single_osqp_steps_per_s']:>12,.0f}")
    print(f"{'single, exact':<28}{1:>7}{result['single_exact_steps_per_s']:>12,.0f}")
    for n, rates in result["batch_steps_per_s"].items():
        cells = "".join(f"{rates[k]:>12,.0f}" if k in rates else f"{'-':>12}" for k in ("numpy", "torch_cpu", "cuda"))
        print(f"{'vector env, shielded':<28}{n:>7}{cells}{result['unshielded_batch_steps_per_s'][n]:>12,.0f}")
    for key in ("shielded_batch_over_single_osqp", "shielded_over_unshielded", "compiled_over_array_code",
                "fallback_cost_1pct", "bytes_per_robot", "bytes_at_1e6_robots", "robots_in_4GB", "peak_bytes",
                "ppo_fps_vector", "ppo_fps_subproc"):
        if key in result and result[key] is not None:
            print(f"{key}: {result[key]}")
    if args.memory_sizes is None:
        print("bytes_per_robot: not measured (--memory-sizes none)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
