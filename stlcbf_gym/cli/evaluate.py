"""``stlcbf-evaluate`` (``agents/evaluate.py``): evaluate a controller on a scenario:
Table I, summary.json and the paper's Figs. 3-5.

Example (the paper's train-station result on the nominal controller):

    stlcbf-evaluate --config configs/train_station.yaml --controller nominal

``--config`` is a path; one that does not exist as ``NAME.yaml`` or ``configs/NAME.yaml``
is the shipped scenario of that name (``stlcbf_gym.CONFIG_DIR``: outside a checkout too;
:func:`stlcbf_gym.cli.resolve_config`). Controllers (the policies of :mod:`stlcbf_gym.policies`, plus
``nominal``):

* ``nominal``: the paper's minimum-norm controller, the safety filter applied to a zero
  reference (so it needs the shield);
* ``ppo``: a stable-baselines3 PPO model (``--model PATH``; its VecNormalize statistics
  ``<stem>_vecnormalize.pkl`` beside it, or ``--vecnormalize PATH``), deterministic
  actions;
* ``random``: uniform actions in ``[-1, 1]^3``, seeded by the episode's seed;
* ``zero``: the zero action (under the shield this equals ``nominal``; without it the
  robot stands still);
* the adversarial policies (``chase_person``, ``ram``, ``flip``, ``extremes``, ...), for
  stress tests (:data:`stlcbf_gym.policies.POLICIES`).

``--shield`` (default) puts the filter between the controller and the env in ``--mode``
(``adaptive`` by default, or ``fixed``); ``--no-shield`` applies the actions directly.
Episodes ``--seed-start`` .. ``--seed-start + --episodes - 1`` run in parallel over
``--workers`` processes (default: the available cores); the results do not depend on
the worker count, and the workers die with this process. ``--backend ray [--address ADDR]``
runs them as Ray tasks instead, on this machine or a cluster (``--workers`` tasks at a
time; :mod:`stlcbf_gym.backends`): the same episodes, and the summary records ``backend``.

Engines: ``--num-envs 1`` (default) steps one ``ShieldWrapper(StationEnv)`` per episode
with the scenario's solver (``filter.solver``, OSQP by default). ``--num-envs N > 1``
steps N episodes at once in each worker on the vector env
(:class:`~stlcbf_gym.envs.vector.StationVectorEnv`, the exact active-set solver;
:func:`~stlcbf_gym.evaluation.run_batched`): every episode's metrics equal the single
path's with ``filter.solver: exact`` (to 1e-9), but the vector shield measures no
filter time (``filter_time_us`` is None). PPO acts on the whole batch at once: its float32
actions agree with one-at-a-time ones to rounding (about 1e-7), not bit for bit, so
PPO episodes on the two engines agree closely, not to 1e-9. ``--shield-device`` picks where
the vector shield solves its plain QPs: ``numpy`` (the compiled CPU kernel, the default),
or torch on ``cpu`` or ``cuda`` (the same solver as array code; the rest of the step stays
on the CPU), which agree to rounding. ``summary.json`` records ``engine``
(``single`` or ``vector``), ``solver`` (``osqp`` or ``exact``), ``shield_device`` (the vector
shield's; None on the single engine or unshielded) and ``num_envs``. The summary and PNGs
(trajectory, speed, and barrier when shielded: of the first episode) go to ``--out``
(default ``results/<scenario>_<controller>_<mode or noshield>``).

The output folder is checked before the first episode (writable, free space, no files of
its own that a run would replace) and locked for the run: a second run into it is
refused. The outputs are written into a staging folder beside it and renamed into place,
so they appear together or not at all. If that final write fails, the summary is saved
in the temporary folder instead and its path printed.

An episode that raises (e.g. a reset whose random placement finds no free spot) is
recorded under ``failed_episodes`` with its error, and the others go on. Ctrl-C keeps
the finished episodes in a summary marked ``"partial": true``.

Exit status: 0 every episode finished; 1 some episode failed (their count is printed),
a worker died, or one seed came back twice with different results; 2 bad input, or the
results could not be written to ``--out``; 130 interrupted (after writing the finished
episodes).

``--video PATH.mp4`` also writes the first episode as an mp4 that plays in simulated time
(:func:`stlcbf_gym.video.record_video`; needs the ``video`` extra): after the run, that
episode (its seed, the same controller, shield and solver) is run once more in one env
that renders, and the file is written all or nothing. The path is checked before the run.

``--compare A.json B.json ...`` prints one row per summary (validated, at most
``MAX_SUMMARY_BYTES`` each; text escaped; partial runs and failed episodes marked), with
its engine and solver ("-" where a summary does not record them).

Warning: a model zip (and the VecNormalize pickle) can run code when loaded: evaluate
only models you trust (your own runs, the shipped ``models/``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from tqdm import tqdm

from .. import ScenarioError, ShieldWrapper, StationEnv, load_scenario
from ..atomic import OutputError, StagedFolder, check_path
from ..backends import WorkerLost, add_backend_arguments, backend_from_args
from ..barrier import MODES
from ..envs.vector import StationVectorEnv
from ..evaluation import (EpisodeRecord, PerEnvPolicies, RandomBatchPolicy, StatelessPolicy, episode_metrics,
                          format_table_one, run_batched, run_episode, summarize, write_json, zero_policy)
from ..interrupts import raise_if_interrupted
from ..plotting import plot_barrier, plot_speed, plot_trajectory
from ..policies import POLICIES, PPOPolicy, make_policy
from ..video import check_video_path, record_video
from . import ConfigNotFound, resolve_config

#: ``nominal`` (the zero reference through the filter), ``ppo`` (a model) and every policy of the registry.
CONTROLLERS = ("nominal", "ppo", *POLICIES)
OUTPUTS = ("summary.json", "trajectory.png", "speed.png", "barrier.png")
MAX_EPISODES = 10_000_000
MAX_NUM_ENVS = 65_536
#: ``--shield-device``: numpy (the vector shield's compiled CPU kernel), or a torch device
SHIELD_DEVICES = ("numpy", "cpu", "cuda")
BATCHES_PER_ENV = 4  # seeds per vector-env job: up to this many episodes per sub-env, so ends even out
FIGURE_BYTES = 2**20  # room for the PNGs and the summary's head, bytes
EPISODE_BYTES = 4096  # room for one episode's entry in summary.json, bytes
MAX_SUMMARY_BYTES = 64 * 2**20  # the largest summary --compare reads (about 30,000 episodes)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Evaluate a controller on a scenario: Table I, summary.json and "
                                     "the paper's Figs. 3-5.")
    parser.add_argument("--config", help="scenario YAML file (e.g. configs/train_station.yaml; NAME.yaml or "
                                         "configs/NAME.yaml that is not here: the shipped file of that name)")
    parser.add_argument("--compare", nargs="+", type=Path, metavar="SUMMARY",
                        help="print a comparison table of these summary.json files and exit")
    parser.add_argument("--controller", choices=CONTROLLERS, default="nominal",
                        help="nominal = the paper's minimum-norm controller (u_ref = 0 through the filter); "
                             "ppo = --model; random; zero; or an adversarial policy")
    parser.add_argument("--model", type=Path, help="PPO model zip (with --controller ppo)")
    stats = parser.add_mutually_exclusive_group()
    stats.add_argument("--vecnormalize", type=_nonempty_path,
                       help="VecNormalize statistics of --model (default: <model stem>_vecnormalize.pkl beside it)")
    stats.add_argument("--no-vecnormalize", action="store_true",
                       help="the model was trained without VecNormalize: feed it the raw observations")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument("--shield", dest="shield", action="store_true", default=True,
                        help="filter the actions through the safety filter (default)")
    shield.add_argument("--no-shield", dest="shield", action="store_false", help="apply the actions directly")
    parser.add_argument("--mode", choices=MODES, default=None,
                        help="the shield's barrier mode: adaptive (default) = the paper's t*_new; "
                             "fixed = Lindemann 2018 (t* = b)")
    parser.add_argument("--episodes", type=int, default=1, help="number of episodes (>= 1)")
    parser.add_argument("--seed-start", type=int, default=0, help="seed of the first episode (>= 0)")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel worker processes (>= 1; default: the available cores, at most --episodes)")
    parser.add_argument("--num-envs", type=int, default=1,
                        help="episodes stepped at once per worker (>= 1): 1 = one env per episode with the "
                             "scenario's solver; N > 1 = the vector env with the exact solver")
    parser.add_argument("--shield-device", choices=SHIELD_DEVICES, default="numpy",
                        help="where the vector env's shield solves its plain QPs (--num-envs > 1): numpy (the "
                             "compiled CPU kernel, default), or torch on cpu or cuda")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default results/<scenario>_<controller>_<mode>, <mode> being "
                             "adaptive, fixed or noshield; <scenario> is the scenario's name)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier run's results in --out")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--video", type=Path, default=None, metavar="PATH.mp4",
                        help="also write the first episode as an mp4 in simulated time (needs the video extra)")
    add_backend_arguments(parser)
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
    if not 1 <= args.num_envs <= MAX_NUM_ENVS:
        parser.error(f"--num-envs must lie in [1, {MAX_NUM_ENVS}], got {args.num_envs}")
    if args.shield_device != "numpy" and (args.num_envs == 1 or not args.shield):
        parser.error(f"--shield-device {args.shield_device} is the vector shield's (--num-envs > 1, shielded); "
                     f"got --num-envs {args.num_envs}{'' if args.shield else ' with --no-shield'}")
    if args.shield_device == "cuda":
        from ..core.shield import torch_device

        try:  # as the workers will (a fork-safe check: no CUDA context in this process)
            torch_device("cuda")
        except ValueError:
            parser.error("--shield-device cuda needs a CUDA GPU, and torch sees none here (use numpy or cpu)")
    if args.controller == "ppo" and args.model is None:
        parser.error("--controller ppo needs --model PATH (a stable-baselines3 PPO zip)")
    if args.controller != "ppo" and (args.model is not None or args.vecnormalize is not None or args.no_vecnormalize):
        parser.error(f"--model/--vecnormalize/--no-vecnormalize are for --controller ppo, not {args.controller!r}")
    if args.controller == "nominal" and not args.shield:
        parser.error("--controller nominal is the safety filter itself (u_ref = 0): it cannot run with --no-shield; "
                     "use --controller zero for a standing robot")
    if not args.shield and args.mode is not None:
        parser.error(f"--mode {args.mode} sets the shield's barrier mode: it has no meaning with --no-shield")
    if args.shield and args.mode is None:
        args.mode = "adaptive"
    args.runner = backend_from_args(parser, args)
    return args


# ----------------------------------------------------------------- model
def _nonempty_path(text: str) -> Path:
    """argparse type: a path, not an empty string (which Path reads as the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("must be a file path, got an empty string (for a model trained without "
                                         "VecNormalize pass --no-vecnormalize)")
    return Path(text)


def check_model(args) -> str | None:
    """Validate --model/--vecnormalize in the main process; an error message or None."""
    if args.controller != "ppo":
        return None
    from ..rl import vecnormalize_path

    if not args.model.is_file():
        return f"--model {args.model} does not exist"
    if args.no_vecnormalize:
        beside = vecnormalize_path(args.model)
        if beside.is_file():
            print(f"warning: --no-vecnormalize ignores {beside} beside the model: a model trained with "
                  f"VecNormalize sees unnormalised observations and its results mean little", file=sys.stderr)
        return None
    if args.vecnormalize is None:
        args.vecnormalize = vecnormalize_path(args.model)
        if not args.vecnormalize.is_file():
            return (f"--model {args.model}: its VecNormalize statistics {args.vecnormalize} are missing (train_ppo.py "
                    f"saves them beside the model); pass --vecnormalize PATH, or --no-vecnormalize for a model "
                    f"trained without them")
    elif not args.vecnormalize.is_file():
        return f"--vecnormalize {args.vecnormalize} does not exist"
    return None


# ----------------------------------------------------------------- workers
_WORKER: dict = {}


def _make_env(scenario, shield: bool, mode: str | None):
    env = StationEnv(scenario)
    return ShieldWrapper(env, mode=mode, timing=True) if shield else env  # the summary reports filter times


def _make_vector_env(scenario, n: int, shield: bool, mode: str | None, device: str | None) -> StationVectorEnv:
    return StationVectorEnv(n, scenario, shield=mode if shield else None, device=device)


def _device(shield_device: str) -> str | None:
    """The vector shield's ``device=`` for a ``--shield-device``: None (numpy) or the torch device."""
    return None if shield_device == "numpy" else shield_device


def _init_worker(config: str, controller: str, shield: bool, mode: str | None, model: str | None,
                 stats: str | None, num_envs: int = 1, shield_device: str = "numpy") -> None:
    import torch

    torch.set_num_threads(1)
    scenario = load_scenario(config)
    policy = PPOPolicy(Path(model), Path(stats) if stats else None, scenario) if controller == "ppo" else None
    if num_envs > 1:  # episodes the vector env could not run go to the single path with its solver
        scenario = scenario.with_solver("exact")
    _WORKER.update(env=_make_env(scenario, shield, mode), controller=controller, policy=policy, scenario=scenario,
                   shield=shield, mode=mode, num_envs=num_envs, venvs={},
                   device=_device(shield_device))


def _policy_name(controller: str) -> str:
    """The registry policy of a controller other than ``ppo`` (``nominal`` is the zero reference)."""
    return "zero" if controller == "nominal" else controller


def _single_policy(seed: int):
    """The controller's ``obs -> action`` (3,) for the episode of ``seed``."""
    controller = _WORKER["controller"]
    if controller == "ppo":
        return _WORKER["policy"]
    return make_policy(_policy_name(controller), _WORKER["env"], seed)


def _batch_policy(venv: StationVectorEnv):
    """The controller as a :class:`~stlcbf_gym.evaluation.BatchPolicy` over ``venv``'s sub-envs."""
    name = _policy_name(_WORKER["controller"])
    if name == "ppo":
        return StatelessPolicy(_WORKER["policy"])
    if name == "random":  # the registry's random stream, drawn for the whole batch at once
        return RandomBatchPolicy(venv.num_envs, venv.n_steps)
    if name == "zero":
        return zero_policy(venv.num_envs)
    return PerEnvPolicies(venv, lambda view, seed: make_policy(name, view, seed))


def _run(job: tuple[int, bool]):
    """One episode: ``(seed, metrics, filter times, record or None, error)``.

    An episode that raises (a reset with no free spot for the obstacles, a fault the env
    reports) gives ``metrics = None`` and its error as text, so the others go on.
    """
    seed, keep_record = job
    env = _WORKER["env"]
    try:
        record = run_episode(env, _single_policy(seed), seed)
        metrics = episode_metrics(record, env.unwrapped)
    except Exception as err:
        raise_if_interrupted(err)
        return seed, None, None, None, f"{type(err).__name__}: {err}"
    return seed, metrics, record.filter_time, record if keep_record else None, None


def _run_one(job: tuple[int, bool]) -> list[tuple]:
    return [_run(job)]


def _run_batch(job: tuple[tuple[int, ...], int | None]) -> list[tuple]:
    """The seeds of one job on a vector env of up to ``num_envs`` sub-envs; per seed what
    :func:`_run` gives (the record kept for the seed ``job[1]``). Should the batch raise
    (a reset with no free spot, ...), its seeds not yet finished run one by one on the
    single path with the exact solver (the same episodes), which names the failing seed."""
    seeds, keep = job
    n = min(_WORKER["num_envs"], len(seeds))
    venvs = _WORKER["venvs"]
    if n not in venvs:
        venvs[n] = _make_vector_env(_WORKER["scenario"], n, _WORKER["shield"], _WORKER["mode"], _WORKER["device"])
    venv, base = venvs[n], _WORKER["env"].unwrapped
    out = []
    try:
        for seed, record in run_batched(venv, _batch_policy(venv), seeds):
            base.reset(seed=seed)  # the episode's layout, for the metrics
            out.append((seed, episode_metrics(record, base), record.filter_time, record if seed == keep else None,
                        None))
    except Exception as err:
        raise_if_interrupted(err)
        del venvs[n]  # a fresh one for the next job
        done = {r[0] for r in out}
        out += [_run((seed, seed == keep)) for seed in seeds if seed not in done]
    return out


@dataclass
class Episodes:
    """What a run of the seeds gave, in seed order.

    Attributes:
        metrics: per finished episode, :func:`episode_metrics`. failed: ``{"seed", "error"}``
            per episode that raised. first: the first seed's record (None if it failed or
            did not run). filter_times: (steps,) s arrays of the finished episodes.
        interrupted: Ctrl-C stopped the run. pool_error: why the run broke off (a worker
            lost, two different results for one seed), or None.
        partial: some seed did not run.
    """

    metrics: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    first: EpisodeRecord | None = None
    filter_times: list[np.ndarray] = field(default_factory=list)
    interrupted: bool = False
    pool_error: str | None = None
    partial: bool = False


def _jobs(seeds: list[int], num_envs: int, workers: int) -> list[tuple]:
    """The seed batches of the vector engine: up to ``BATCHES_PER_ENV * num_envs`` seeds
    each, at least one per worker; ``(seeds, the seed whose record is kept)``."""
    size = max(1, min(BATCHES_PER_ENV * num_envs, -(-len(seeds) // workers)))
    return [(tuple(seeds[i:i + size]), seeds[0]) for i in range(0, len(seeds), size)]


class ConflictingResults(RuntimeError):
    """Two different results came back for one seed."""


def _record_once(results: dict[int, tuple], seed: int, result: tuple) -> None:
    """Keep ``result`` (metrics, filter times, record, error) as ``seed``'s, once.

    A backend may hand back one episode twice (Ray reruns a task whose worker died, and a
    task may have finished before its worker went). An episode is deterministic, so the
    second must be the first again: equal metrics apart from the timing field
    (``filter_time_us``) and an equal error, and then it is dropped. A different one
    means the run is not reproducible: the seed is removed (neither result can be
    trusted) and :class:`ConflictingResults` names it.
    """
    if seed not in results:
        results[seed] = result
    elif _outcome(results[seed]) != _outcome(result):
        del results[seed]
        raise ConflictingResults(f"seed {seed}: two different results came back (an episode run twice "
                                 "must repeat itself; this run does not)")


def _outcome(result: tuple) -> str:
    """What an episode's result must repeat: its metrics less ``filter_time_us`` and its
    error, as JSON (where a NaN equals a NaN)."""
    metrics, error = result[0], result[3]
    kept = None if metrics is None else {k: v for k, v in metrics.items() if k != "filter_time_us"}
    return json.dumps([kept, error], sort_keys=True)


def run_episodes(args, seeds: list[int]) -> Episodes:
    """Run the seeds over a process pool (see :class:`Episodes`). A seed whose results
    conflict (:func:`_record_once`) stops the run and is left out (``partial``)."""
    workers = min(args.workers or _cpus(), len(seeds))
    init = (args.config, args.controller, args.shield, args.mode,
            str(args.model) if args.model else None, str(args.vecnormalize) if args.vecnormalize else None,
            args.num_envs, args.shield_device)
    results: dict[int, tuple] = {}
    run = Episodes()
    bar = tqdm(total=len(seeds), desc=f"{Path(args.config).stem} {args.controller}/"
               f"{args.mode if args.shield else 'noshield'}", unit="episode", disable=args.no_progress)
    if args.num_envs > 1:
        fn, jobs = _run_batch, _jobs(seeds, args.num_envs, workers)
    else:
        fn, jobs = _run_one, [(seed, seed == seeds[0]) for seed in seeds]  # the first episode's record is kept
    try:
        for batch in args.runner.run_unordered(fn, jobs, workers, _init_worker, init):
            before = len(results)
            for seed, *rest in batch:
                _record_once(results, seed, tuple(rest))
            bar.update(len(results) - before)
    except KeyboardInterrupt:
        run.interrupted = True
    except (WorkerLost, ConflictingResults) as err:  # a worker killed, its jobs not rerun; a seed's two results
        run.pool_error = str(err)
    bar.close()
    if run.interrupted:
        print(f"\ninterrupted: keeping the {len(results)} finished episode(s)", file=sys.stderr)
    if run.pool_error:
        print(f"\nerror: {run.pool_error}: keeping the {len(results)} finished episode(s)", file=sys.stderr)
    for seed in (s for s in seeds if s in results):
        metrics, times, record, error = results[seed]
        if error is not None:
            run.failed.append({"seed": seed, "error": error})
            continue
        run.metrics.append(metrics)
        run.filter_times.append(times)
        if seed == seeds[0]:
            run.first = record
    run.partial = len(results) < len(seeds)
    return run


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# ----------------------------------------------------------------- compare
COLUMNS = (
    ("controller", 10), ("shield", 6), ("mode", 8), ("episodes", 8), ("satisfied [95% CI]", 22), ("collision", 9),
    ("speed viol.", 11), ("mission time", 12), ("interv. frac.", 13), ("jerk m/s3", 10), ("min d people", 12),
    ("min clear.", 10), ("min b", 8), ("first fallback", 14), ("ladder 0/1/2/3", 22), ("failed", 6),
    ("status", 8), ("engine", 6), ("solver", 6),
)
SCENARIO_WIDTH = 22


class _Read(BaseModel):
    # What --compare reads of a summary, checked before anything is printed; other keys are ignored.
    model_config = ConfigDict(extra="ignore", strict=True, allow_inf_nan=False)


Rate = Annotated[float, Field(ge=0.0, le=1.0)]
Count = Annotated[int, Field(ge=0)]


class TaskRow(_Read):
    name: str
    window: tuple[float, float]
    satisfied_at: float | None = None
    satisfied: bool | None = None  # every kind of task reports it (summaries of F tasks only: satisfied_at)

    def missed(self) -> bool:
        return self.satisfied is False if self.satisfied is not None else self.satisfied_at is None


class EpisodeRow(_Read):
    seed: Count
    tasks: list[TaskRow] = []
    first_fallback_at: float | None = None


class FailedRow(_Read):
    seed: Count
    error: str


class LadderCounts(_Read):
    rung0: Count = Field(alias="0")
    rung1: Count = Field(alias="1")
    rung2: Count = Field(alias="2")
    rung3: Count = Field(alias="3")


class SummaryFile(_Read):
    """A ``summary.json`` of this script, as far as ``--compare`` prints it."""

    scenario: str
    controller: str
    mode: str | None
    shield: bool | None = None
    engine: Literal["single", "vector"] | None = None  # None: a summary from before engines were recorded
    solver: Literal["osqp", "exact"] | None = None  # None: unshielded, or not recorded
    episodes: Count
    satisfaction_rate: Rate | None
    satisfaction_ci: tuple[Rate, Rate] | None = None
    collision_rate: Rate | None
    speed_violation_rate: Rate | None
    mean_total_time: float | None
    intervention_fraction: Rate | None = None
    mean_jerk: float | None = None
    mean_min_distance_to_people: float | None = None
    min_clearance: float | None = None
    min_barrier: float | None
    ladder_counts: LadderCounts
    per_episode: list[EpisodeRow]
    failed_episodes: list[FailedRow] = []
    partial: bool = False

    @model_validator(mode="after")
    def _one_entry_per_episode(self):
        if len(self.per_episode) != self.episodes:
            raise ValueError(f"'episodes' is {self.episodes} but 'per_episode' lists {len(self.per_episode)}")
        return self


class SummaryError(ValueError):
    """A summary that --compare cannot read; the message names the file and the fault."""


def read_summary(path: Path) -> SummaryFile:
    """Read and validate one summary.json (at most ``MAX_SUMMARY_BYTES``); :class:`SummaryError` if bad."""
    try:
        check_path(path, "--compare")
        with open(path, "rb") as fh:
            raw = fh.read(MAX_SUMMARY_BYTES + 1)  # bounded, whatever the file claims (/dev/zero, /proc)
    except OutputError as err:
        raise SummaryError(str(err)) from None
    except OSError as err:
        raise SummaryError(f"cannot read summary {path}: {err.strerror or err}") from None
    if len(raw) > MAX_SUMMARY_BYTES:
        raise SummaryError(f"cannot read summary {path}: larger than {MAX_SUMMARY_BYTES // 2**20} MiB, "
                           f"the most --compare reads")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise SummaryError(f"cannot read summary {path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    try:
        return SummaryFile.model_validate_json(text)
    except ValidationError as err:
        problems = err.errors(include_url=False, include_input=False)
        if any(p["type"] == "json_invalid" for p in problems):
            raise SummaryError(f"cannot read summary {path}: not JSON ({_printable(problems[0]['msg'], 120)})") \
                from None
        missing = [str(p["loc"][0]) for p in problems if p["type"] == "missing" and len(p["loc"]) == 1]
        if missing:
            raise SummaryError(f"{path} is not a summary.json of stlcbf-evaluate (missing {missing})") from None
        faults = "; ".join(f"{'.'.join(map(str, p['loc'])) or 'the top level'}: {p['msg']}" for p in problems[:3])
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise SummaryError(f"{path} is not a summary.json of stlcbf-evaluate: {_printable(faults, 400)}{more}") \
            from None


def compare(paths: list[Path]) -> int:
    """Print one row per summary: rates (with Wilson CI), mission time, intervention, jerk, room to people,
    barrier, fallbacks, failed episodes, whether the run was partial and, for the first episode, the missed
    tasks. Every summary is validated first (:func:`read_summary`); text from the files is escaped."""
    rows = []
    for path in paths:
        try:
            rows.append(read_summary(path))
        except SummaryError as err:
            print(f"error: {_printable(str(err), 600)}", file=sys.stderr)
            return 2
    print(f"{'scenario':{SCENARIO_WIDTH}s} " + " ".join(f"{name:>{w}s}" for name, w in COLUMNS)
          + "  missed (first episode)")
    for r in rows:
        first = r.per_episode[0] if r.per_episode else None
        lc = r.ladder_counts
        ladder = f"{lc.rung0}/{lc.rung1}/{lc.rung2}/{lc.rung3}"
        missed = "-" if first is None else ", ".join(
            f"{_printable(t.name, 30)} (window ends {t.window[1]:g} s)" for t in first.tasks if t.missed()) or "-"
        ci = r.satisfaction_ci
        sat = _fmt(r.satisfaction_rate, ".3f") + (f" [{ci[0]:.3f},{ci[1]:.3f}]" if ci else "")
        shield = r.shield if r.shield is not None else r.mode is not None
        cells = [_printable(r.controller, 10), "on" if shield else "off",
                 _printable(str(r.mode), 8) if shield else "-", str(r.episodes), sat,
                 _fmt(r.collision_rate, ".3f"), _fmt(r.speed_violation_rate, ".3f"), _fmt(r.mean_total_time),
                 _fmt(r.intervention_fraction), _fmt(r.mean_jerk), _fmt(r.mean_min_distance_to_people),
                 _fmt(r.min_clearance), _fmt(r.min_barrier), _fmt(first.first_fallback_at if first else None), ladder,
                 str(len(r.failed_episodes)), "partial" if r.partial else "complete", r.engine or "-", r.solver or "-"]
        print(f"{_printable(r.scenario, SCENARIO_WIDTH):{SCENARIO_WIDTH}s} "
              + " ".join(f"{c:>{w}s}" for c, (_, w) in zip(cells, COLUMNS)) + f"  {missed}")
    return 0


def _printable(text: str, limit: int) -> str:
    """``text`` safe for a terminal: control and other unprintable characters escaped
    (ESC as ``\\x1b``), then cut to ``limit`` characters (an ellipsis marks a cut)."""
    safe = "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)
    return safe if len(safe) <= limit else safe[: limit - 1] + "\u2026"


# ----------------------------------------------------------------- main
def main(argv=None) -> int:
    """Run the evaluation command line; returns the exit status (module docstring)."""
    args = parse_args(argv)
    if args.compare is not None:
        return compare(args.compare)
    try:
        args.config = str(resolve_config(args.config))  # as given, or the shipped file of that name
        scenario = load_scenario(args.config)
    except (ConfigNotFound, ScenarioError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    problem = check_model(args)
    if problem is None and args.controller == "ppo":
        try:  # load once here, so that a corrupt or mismatched model is one clear error
            PPOPolicy(args.model, args.vecnormalize, scenario)
        except Exception as err:
            problem = f"--model {args.model}: cannot load it as a PPO model with {args.vecnormalize}: " \
                      f"{type(err).__name__}: {err}"
    if problem is None:
        try:  # built here once, so that a scenario the env refuses is one error, not a broken worker pool
            _make_env(scenario, args.shield, args.mode)
            if args.num_envs > 1:
                _make_vector_env(scenario, 1, args.shield, args.mode, _device(args.shield_device))
        except Exception as err:
            problem = f"--config {args.config}: cannot build its environment: {type(err).__name__}: {err}"
    if problem is None and args.video is not None:
        problem = _check_video(args.video)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    tag_mode = args.mode if args.shield else "noshield"
    out = args.out or Path("results") / f"{scenario.name}_{args.controller}_{tag_mode}"
    try:
        folder = StagedFolder(out, "--out", OUTPUTS, overwrite=args.overwrite,
                              need_bytes=FIGURE_BYTES + EPISODE_BYTES * args.episodes)
    except OutputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with folder:
        status = _evaluate(args, scenario, folder)
    if args.video is None or status == 130:
        return status
    return _write_video(args) or status


def _check_video(path: Path) -> str | None:
    """Whether ``--video`` can be written (the extra installed, an mp4 path); an error message or None."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return '--video needs the video extra: pip install "stlcbf_gym[video]"'
    try:
        check_video_path(path, "--video")
    except OutputError as err:
        return str(err)
    return None


def _write_video(args) -> int:
    """Run the first episode again in an env that renders and write it to ``--video``; 0, or the exit status."""
    seed = args.seed_start
    _init_worker(args.config, args.controller, args.shield, args.mode, str(args.model) if args.model else None,
                 str(args.vecnormalize) if args.vecnormalize else None, args.num_envs)
    env = StationEnv(_WORKER["scenario"], render_mode="rgb_array")
    _WORKER["env"] = env = ShieldWrapper(env, mode=args.mode) if args.shield else env
    try:
        record_video(env, _single_policy(seed), args.video, seed=seed, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"\ninterrupted while recording the video: {args.video} is as it was", file=sys.stderr)
        return 130
    except Exception as err:
        print(f"error: --video {args.video}: the first episode (seed {seed}) could not be recorded: "
              f"{type(err).__name__}: {err}", file=sys.stderr)
        return 1
    finally:
        env.close()
    print(f"wrote {args.video} (the first episode, seed {seed})")
    return 0


def _evaluate(args, scenario, folder: StagedFolder) -> int:
    """Run the episodes, write the outputs into ``folder`` and report; the exit status."""
    out = folder.target
    seeds = list(range(args.seed_start, args.seed_start + args.episodes))
    run = run_episodes(args, seeds)
    if not run.metrics and not run.failed:
        print("error: no episode finished; nothing written", file=sys.stderr)
        return 130 if run.interrupted else 1
    vector = args.num_envs > 1
    extra = {"model": str(args.model) if args.model else None, "seed_start": args.seed_start,
             "engine": "vector" if vector else "single",
             "solver": ("exact" if vector else scenario.filter.solver) if args.shield else None,
             "shield_device": args.shield_device if vector and args.shield else None,
             "num_envs": args.num_envs, "backend": args.backend,
             "failed_episodes": run.failed}
    times = np.concatenate(run.filter_times) if run.filter_times else np.zeros(0)
    summary = summarize(run.metrics, scenario.name, args.controller, args.mode if args.shield else None, times,
                        partial=run.partial, shield=args.shield, extra=extra)
    tag = f"{scenario.name}, {args.controller}, {args.mode if args.shield else 'noshield'}"
    try:
        written = _write_outputs(folder.path, summary, run.first, scenario, args, tag)
        folder.commit()
    except KeyboardInterrupt:
        print(f"\ninterrupted while writing the results: {out} is as it was", file=sys.stderr)
        return 130
    except Exception as err:  # a full disk, a folder that turned read-only, ...
        return _save_elsewhere(summary, out, err)

    if run.first is not None:
        print(f"\nTable I ({tag}): the first episode, seed {run.first.seed}")
        print(format_table_one(summary["per_episode"][0], scenario.horizon))
    _print_summary(summary)
    print(f"wrote {', '.join(str(out / name) for name in written)}")
    if run.failed:
        shown = "; ".join(f"seed {f['seed']}: {f['error']}" for f in run.failed[:3])
        print(f"error: {len(run.failed)} of {len(run.failed) + len(run.metrics)} episode(s) failed ({shown}"
              f"{'; ...' if len(run.failed) > 3 else ''}); all listed under failed_episodes in "
              f"{out / 'summary.json'}", file=sys.stderr)
    return 130 if run.interrupted else 1 if run.failed or run.pool_error else 0


def _write_outputs(dest: Path, summary: dict, rec: EpisodeRecord | None, scenario, args, tag: str) -> list[str]:
    """Write summary.json and the first episode's figures into ``dest``; the names written."""
    write_json(summary, dest / "summary.json")
    if rec is None:  # the first seed failed or did not run: no figures
        return ["summary.json"]
    env = StationEnv(scenario)
    env.reset(seed=rec.seed)  # the world of the plotted episode
    world = env.world
    tag = f"{tag}, seed {rec.seed}"
    plot_trajectory(scenario, world, rec.states[:, :2], dest / "trajectory.png", title=f"trajectory ({tag})",
                    user=None if rec.user is None else rec.user["positions"])
    if args.shield:
        v_max = rec.v_max_filter
    else:  # no filter: the zone limit where the robot is (no look-ahead)
        v_max = np.array([world.speed_limit(q, t) for t, q in zip(rec.times[:-1], rec.states[:-1, :2])])
    pauses = ~np.isfinite(rec.b) if args.shield else None
    plot_speed(rec.times[:-1], rec.speed, v_max, dest / "speed.png", pauses=pauses,
               title=f"speed against v_max ({tag})")
    if not args.shield:
        return ["summary.json", "trajectory.png", "speed.png"]
    plot_barrier(rec.times[:-1], rec.b, dest / "barrier.png", title=f"b(x, t) ({tag})")
    return ["summary.json", "trajectory.png", "speed.png", "barrier.png"]


def _save_elsewhere(summary: dict, out: Path, err: Exception) -> int:
    """The final write into ``out`` failed: save the summary in the temporary folder and say where (status 2)."""
    reason = (f"{err.strerror} ({err.filename})" if isinstance(err, OSError) and err.strerror
              else f"{type(err).__name__}: {err}")
    n = summary["episodes"] + len(summary["failed_episodes"])
    try:
        fd, name = tempfile.mkstemp(prefix="evaluate-", suffix=".summary.json")
        os.close(fd)
        write_json(summary, name)
    except Exception as err2:
        print(f"error: --out {out}: cannot write the results: {reason}; nor a copy in {tempfile.gettempdir()} "
              f"({type(err2).__name__}: {err2}): the {n} episode(s) are lost", file=sys.stderr)
        return 2
    print(f"error: --out {out}: cannot write the results: {reason}; {out} is as it was. The summary of the "
          f"{n} episode(s) is saved in {name}", file=sys.stderr)
    return 2


def _print_summary(summary: dict) -> None:
    if not summary["per_episode"]:
        print(f"\nepisodes 0 finished, {len(summary['failed_episodes'])} failed")
        return
    first = summary["per_episode"][0]
    ci = summary["satisfaction_ci"]
    print(f"\nall {summary['episodes']} episode(s): satisfaction {summary['satisfaction_rate']:.3f} "
          f"(95% CI {ci[0]:.3f}-{ci[1]:.3f}), collisions {summary['collision_rate']:.3f}, "
          f"speed violations {summary['speed_violation_rate']:.3f}")
    print(f"mean mission time {_fmt(summary['mean_total_time'])} s over {summary['mission_time_episodes']} "
          f"episode(s), intervention fraction {_fmt(summary['intervention_fraction'])}, mean jerk "
          f"{_fmt(summary['mean_jerk'])} m/s^3, mean min distance to people "
          f"{_fmt(summary['mean_min_distance_to_people'])} m, min clearance {_fmt(summary['min_clearance'])} m")
    rho = "-inf" if first["robustness"] is None else f"{first['robustness']:.4f}"
    print(f"first episode (seed {first['seed']}): robustness {rho} m, min b {_fmt(first['min_barrier'])} m, "
          f"max speed / v_max {first['max_speed_ratio']:.4f}, min clearance {_fmt(first['min_clearance'])} m")
    ft = summary["filter_time_us"]
    print(f"ladder counts {summary['ladder_counts']}; first fallback at {_fmt(first['first_fallback_at'])} s; "
          f"filter time median {_fmt(ft['median'])} us, p99 {_fmt(ft['p99'])} us")
    user = summary.get("user")
    if user is not None:  # the guided user (stlcbf_gym.user_evaluation)
        fov = user["mean_fov_fraction"]
        print(f"guided user: in view on {_fmt(None if fov is None else 100 * fov)} % of the steps (out of view by rung "
              f"{user['out_of_view_steps_by_rung']}), distance min/mean/max {_fmt(user['min_distance'])}/"
              f"{_fmt(user['mean_distance'])}/{_fmt(user['max_distance'])} m, outside the band "
              f"{_fmt(user['mean_time_outside_band_s'])} s per episode, user collisions {user['user_collisions']}")
        reasons = [f"seed {e['seed']}: {e['failure_reason']}" for e in summary["per_episode"] if e.get("failure_reason")]
        if reasons:
            print("failures: " + "; ".join(reasons[:10]) + (f"; ... ({len(reasons)} in all)" if len(reasons) > 10 else ""))


def _fmt(value, spec: str = ".4g") -> str:
    return "-" if value is None else f"{value:{spec}}"
