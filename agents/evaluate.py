"""Evaluate a controller on a scenario: Table I, summary.json and the paper's Figs. 3-5.

Example (the paper's train-station result on the nominal controller):

    python agents/evaluate.py --config configs/train_station.yaml --controller nominal

Controllers:

* ``nominal``: the paper's minimum-norm controller, the safety filter applied to a zero
  reference (so it needs the shield);
* ``ppo``: a stable-baselines3 PPO model (``--model PATH``; its VecNormalize statistics
  ``<stem>_vecnormalize.pkl`` beside it, or ``--vecnormalize PATH``), deterministic
  actions;
* ``random``: uniform actions in ``[-1, 1]^3``, seeded by the episode's seed;
* ``zero``: the zero action (under the shield this equals ``nominal``; without it the
  robot stands still).

``--shield`` (default) puts the filter between the controller and the env in ``--mode``
(``adaptive`` by default, or ``fixed``); ``--no-shield`` applies the actions directly.
Episodes ``--seed-start`` .. ``--seed-start + --episodes - 1`` run in parallel over
``--workers`` processes (default: the available cores); the results do not depend on
the worker count. The summary and PNGs (trajectory, speed, and barrier when shielded:
of the first episode) go to ``--out`` (default
``results/<scenario>_<controller>_<mode or noshield>``). Ctrl-C keeps the finished
episodes in a summary marked ``"partial": true``. ``--compare A.json B.json ...``
prints one row per summary.

Warning: a model zip (and the VecNormalize pickle) can run code when loaded: evaluate
only models you trust (your own runs, the shipped ``models/``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from stlcbf_gym import ScenarioError, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.evaluation import episode_metrics, format_table_one, run_episode, summarize, write_json
from stlcbf_gym.parallel import run_unordered
from stlcbf_gym.plotting import plot_barrier, plot_speed, plot_trajectory

CONTROLLERS = ("nominal", "ppo", "random", "zero")
OUTPUTS = ("summary.json", "trajectory.png", "speed.png", "barrier.png")
MAX_EPISODES = 10_000_000


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", help="scenario YAML file (e.g. configs/train_station.yaml)")
    parser.add_argument("--compare", nargs="+", type=Path, metavar="SUMMARY",
                        help="print a comparison table of these summary.json files and exit")
    parser.add_argument("--controller", choices=CONTROLLERS, default="nominal",
                        help="nominal = the paper's minimum-norm controller (u_ref = 0 through the filter); "
                             "ppo = --model; random; zero")
    parser.add_argument("--model", type=Path, help="PPO model zip (with --controller ppo)")
    parser.add_argument("--vecnormalize", type=Path,
                        help="VecNormalize statistics of --model (default: <model stem>_vecnormalize.pkl beside it)")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument("--shield", dest="shield", action="store_true", default=True,
                        help="filter the actions through the safety filter (default)")
    shield.add_argument("--no-shield", dest="shield", action="store_false", help="apply the actions directly")
    parser.add_argument("--mode", choices=("adaptive", "fixed"), default=None,
                        help="the shield's barrier mode: adaptive (default) = the paper's t*_new; "
                             "fixed = Lindemann 2018 (t* = b)")
    parser.add_argument("--episodes", type=int, default=1, help="number of episodes (>= 1)")
    parser.add_argument("--seed-start", type=int, default=0, help="seed of the first episode (>= 0)")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel worker processes (>= 1; default: the available cores, at most --episodes)")
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--overwrite", action="store_true", help="replace results already in --out")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)
    if args.compare is not None:
        return args
    if args.config is None:
        parser.error("--config is required (or --compare SUMMARY ...)")
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.episodes > MAX_EPISODES:
        parser.error(f"--episodes must be <= {MAX_EPISODES:,}, got {args.episodes}")
    if args.seed_start < 0:
        parser.error(f"--seed-start must be >= 0, got {args.seed_start}")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.controller == "ppo" and args.model is None:
        parser.error("--controller ppo needs --model PATH (a stable-baselines3 PPO zip)")
    if args.controller != "ppo" and (args.model is not None or args.vecnormalize is not None):
        parser.error(f"--model/--vecnormalize are for --controller ppo, not {args.controller!r}")
    if args.controller == "nominal" and not args.shield:
        parser.error("--controller nominal is the safety filter itself (u_ref = 0): it cannot run with --no-shield; "
                     "use --controller zero for a standing robot")
    if not args.shield and args.mode is not None:
        parser.error(f"--mode {args.mode} sets the shield's barrier mode: it has no meaning with --no-shield")
    if args.shield and args.mode is None:
        args.mode = "adaptive"
    return args


# ----------------------------------------------------------------- policies
class PPOPolicy:
    """Deterministic actions of an SB3 PPO model on observations normalised with its VecNormalize statistics.

    Args:
        model_path: the PPO zip. stats_path: its VecNormalize pickle. scenario: the
            scenario evaluated (the observation shapes must match).
    """

    def __init__(self, model_path: Path, stats_path: Path, scenario):
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        self.model = PPO.load(model_path, device="cpu")
        space = StationEnv(scenario).observation_space
        if self.model.observation_space.shape != space.shape:
            raise ValueError(f"the model expects observations of shape {self.model.observation_space.shape}, "
                             f"scenario {scenario.name!r} gives {space.shape}")
        self.norm = VecNormalize.load(str(stats_path), DummyVecEnv([lambda: StationEnv(scenario)]))
        self.norm.training, self.norm.norm_reward = False, False

    def __call__(self, obs):
        action, _ = self.model.predict(self.norm.normalize_obs(obs), deterministic=True)
        return action


def check_model(args) -> str | None:
    """Validate --model/--vecnormalize in the main process; an error message or None."""
    if args.controller != "ppo":
        return None
    from stlcbf_gym.rl import vecnormalize_path

    if not args.model.is_file():
        return f"--model {args.model} does not exist"
    if args.vecnormalize is None:
        args.vecnormalize = vecnormalize_path(args.model)
        if not args.vecnormalize.is_file():
            return (f"--model {args.model}: its VecNormalize statistics {args.vecnormalize} are missing (train_ppo.py "
                    f"saves them beside the model); pass --vecnormalize PATH")
    elif not args.vecnormalize.is_file():
        return f"--vecnormalize {args.vecnormalize} does not exist"
    return None


# ----------------------------------------------------------------- workers
_WORKER: dict = {}


def _init_worker(config: str, controller: str, shield: bool, mode: str | None, model: str | None,
                 stats: str | None) -> None:
    import torch

    torch.set_num_threads(1)
    scenario = load_scenario(config)
    env = StationEnv(scenario)
    if shield:
        env = ShieldWrapper(env, mode=mode)
    policy = PPOPolicy(Path(model), Path(stats), scenario) if controller == "ppo" else None
    _WORKER.update(env=env, controller=controller, policy=policy)


def _run(job: tuple[int, bool]):
    seed, keep_record = job
    env, controller = _WORKER["env"], _WORKER["controller"]
    if controller == "ppo":
        policy = _WORKER["policy"]
    elif controller == "random":
        rng = np.random.default_rng(seed)
        policy = lambda obs: rng.uniform(-1.0, 1.0, size=3).astype(np.float32)  # noqa: E731
    else:  # nominal (u_ref = 0 through the filter) or zero
        policy = lambda obs: np.zeros(3, dtype=np.float32)  # noqa: E731
    record = run_episode(env, policy, seed)
    return seed, episode_metrics(record, env.unwrapped), record.filter_time, record if keep_record else None


def run_episodes(args, seeds: list[int]):
    """Run the seeds over a process pool; returns (metrics by seed order, first record, filter times, partial)."""
    workers = min(args.workers or _cpus(), len(seeds))
    init = (args.config, args.controller, args.shield, args.mode,
            str(args.model) if args.model else None, str(args.vecnormalize) if args.vecnormalize else None)
    results: dict[int, tuple] = {}
    partial = False
    bar = tqdm(total=len(seeds), desc=f"{Path(args.config).stem} {args.controller}/"
               f"{args.mode if args.shield else 'noshield'}", unit="episode", disable=args.no_progress)
    jobs = [(seed, seed == seeds[0]) for seed in seeds]  # the first episode's record is kept
    try:
        for seed, *rest in run_unordered(_run, jobs, workers, _init_worker, init):
            results[seed] = tuple(rest)
            bar.update()
    except KeyboardInterrupt:
        partial = True
    bar.close()
    if partial:
        print(f"\ninterrupted: keeping the {len(results)} finished episode(s)", file=sys.stderr)
    done = [s for s in seeds if s in results]
    first = results[seeds[0]][2] if seeds[0] in results else None
    times = [results[s][1] for s in done]
    return [results[s][0] for s in done], first, times, partial or len(done) < len(seeds)


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# ----------------------------------------------------------------- compare
COLUMNS = (
    ("controller", 10), ("shield", 6), ("mode", 8), ("episodes", 8), ("satisfied [95% CI]", 22), ("collision", 9),
    ("speed viol.", 11), ("mission time", 12), ("interv. frac.", 13), ("jerk m/s3", 10), ("min d people", 12),
    ("min clear.", 10), ("min b", 8), ("first fallback", 14), ("ladder 0/1/2/3", 22),
)


#: What ``--compare`` reads of each summary.
SUMMARY_KEYS = ("scenario", "controller", "mode", "episodes", "satisfaction_rate", "collision_rate",
                "speed_violation_rate", "mean_total_time", "min_barrier", "ladder_counts", "per_episode")


def compare(paths: list[Path]) -> int:
    """Print one row per summary: rates (with Wilson CI), mission time, intervention, jerk, room to people,
    barrier, fallbacks and, for the first episode, the missed tasks."""
    rows = []
    for path in paths:
        try:
            row = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            print(f"error: cannot read summary {path}: {err}", file=sys.stderr)
            return 2
        missing = [k for k in SUMMARY_KEYS if not isinstance(row, dict) or k not in row]
        if missing or not row["per_episode"]:
            print(f"error: {path} is not a summary.json of agents/evaluate.py (missing {missing or ['per_episode entries']})",
                  file=sys.stderr)
            return 2
        rows.append(row)
    print(f"{'scenario':22s} " + " ".join(f"{name:>{w}s}" for name, w in COLUMNS) + "  missed (first episode)")
    for r in rows:
        first = r["per_episode"][0]
        ladder = "/".join(str(r["ladder_counts"][k]) for k in ("0", "1", "2", "3"))
        missed = ", ".join(f"{t['name']} (window ends {t['window'][1]:g} s)" for t in first["tasks"]
                           if not t["satisfied"]) or "-"
        ci = r.get("satisfaction_ci")
        sat = f"{r['satisfaction_rate']:.3f}" + (f" [{ci[0]:.3f},{ci[1]:.3f}]" if ci else "")
        shield = r.get("shield", r["mode"] is not None)
        cells = [r["controller"], "on" if shield else "off", str(r["mode"]) if shield else "-", str(r["episodes"]), sat,
                 f"{r['collision_rate']:.3f}", f"{r['speed_violation_rate']:.3f}", _fmt(r["mean_total_time"]),
                 _fmt(r.get("intervention_fraction")), _fmt(r.get("mean_jerk")),
                 _fmt(r.get("mean_min_distance_to_people")), _fmt(r.get("min_clearance")), _fmt(r["min_barrier"]),
                 _fmt(first["first_fallback_at"]), ladder]
        print(f"{r['scenario']:22s} " + " ".join(f"{c:>{w}s}" for c, (_, w) in zip(cells, COLUMNS)) + f"  {missed}")
    return 0


# ----------------------------------------------------------------- main
def main(argv=None) -> int:
    args = parse_args(argv)
    if args.compare is not None:
        return compare(args.compare)
    try:
        scenario = load_scenario(args.config)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    problem = check_model(args)
    if problem is None and args.controller == "ppo":
        try:  # load once here, so that a corrupt or mismatched model is one clear error
            PPOPolicy(args.model, args.vecnormalize, scenario)
        except Exception as err:
            problem = f"--model {args.model}: cannot load it as a PPO model with {args.vecnormalize}: " \
                      f"{type(err).__name__}: {err}"
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    tag_mode = args.mode if args.shield else "noshield"
    out = args.out or Path("results") / f"{scenario.name}_{args.controller}_{tag_mode}"
    existing = [name for name in OUTPUTS if (out / name).exists()]
    if existing and not args.overwrite:
        print(f"error: {out} already holds {', '.join(existing)}; pass --overwrite to replace them",
              file=sys.stderr)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file of that name, a read-only place, ...
        print(f"error: --out {out}: cannot create the output folder: {err.strerror or err}", file=sys.stderr)
        return 2

    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    episodes, rec, filter_times, partial = run_episodes(args, seeds)
    if not episodes:
        print("error: no episode finished; nothing written", file=sys.stderr)
        return 130
    extra = {"model": str(args.model) if args.model else None, "seed_start": args.seed_start}
    summary = summarize(episodes, scenario.name, args.controller, args.mode if args.shield else None,
                        np.concatenate(filter_times), partial=partial, shield=args.shield, extra=extra)
    write_json(summary, out / "summary.json")

    first = episodes[0]
    written = ["summary.json"]
    if rec is not None:
        env = StationEnv(scenario)
        env.reset(seed=rec.seed)  # the world of the plotted episode
        world = env.world
        tag = f"{scenario.name}, {args.controller}, {tag_mode}, seed {rec.seed}"
        plot_trajectory(scenario, world, rec.states[:, :2], out / "trajectory.png", title=f"trajectory ({tag})")
        if args.shield:
            v_max = rec.v_max_filter
        else:  # no filter: the zone limit where the robot is (no look-ahead)
            v_max = np.array([world.speed_limit(q, t) for t, q in zip(rec.times[:-1], rec.states[:-1, :2])])
        pauses = ~np.isfinite(rec.b) if args.shield else None
        plot_speed(rec.times[:-1], rec.speed, v_max, out / "speed.png", pauses=pauses,
                   title=f"speed against v_max ({tag})")
        written += ["trajectory.png", "speed.png"]
        if args.shield:
            plot_barrier(rec.times[:-1], rec.b, out / "barrier.png", title=f"b(x, t) ({tag})")
            written.append("barrier.png")
        elif (out / "barrier.png").exists():
            (out / "barrier.png").unlink()  # a stale figure of an earlier shielded run

        print(f"\nTable I ({tag})")
        print(format_table_one(first, scenario.horizon))
    ci = summary["satisfaction_ci"]
    print(f"\nepisodes {summary['episodes']}: satisfaction {summary['satisfaction_rate']:.3f} "
          f"(95% CI {ci[0]:.3f}-{ci[1]:.3f}), collisions {summary['collision_rate']:.3f}, "
          f"speed violations {summary['speed_violation_rate']:.3f}")
    print(f"mean mission time {_fmt(summary['mean_total_time'])} s over {summary['mission_time_episodes']} "
          f"episode(s), intervention fraction {_fmt(summary['intervention_fraction'])}, mean jerk "
          f"{_fmt(summary['mean_jerk'])} m/s^3, mean min distance to people "
          f"{_fmt(summary['mean_min_distance_to_people'])} m, min clearance {_fmt(summary['min_clearance'])} m")
    rho = "-inf" if first["robustness"] is None else f"{first['robustness']:.4f}"
    print(f"first episode: robustness {rho} m, min b {_fmt(first['min_barrier'])} m, "
          f"max speed / v_max {first['max_speed_ratio']:.4f}, min clearance {_fmt(first['min_clearance'])} m")
    ft = summary["filter_time_us"]
    print(f"ladder counts {summary['ladder_counts']}; first fallback at {_fmt(first['first_fallback_at'])} s; "
          f"filter time median {_fmt(ft['median'])} us, p99 {_fmt(ft['p99'])} us")
    print(f"wrote {', '.join(str(out / name) for name in written)}")
    return 0


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.4g}"


if __name__ == "__main__":
    sys.exit(main())
