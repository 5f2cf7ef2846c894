"""Safety soak: many shielded episodes on the randomised train station, counted by the plant.

Each episode draws a fresh station (:func:`randomised_station`: the obstacles and start
of ``configs/train_station_random.yaml``, drawn by the env's seeded generator), runs one
policy of :mod:`stlcbf_gym.policies` under the shield for the whole horizon (or until the
mission is decided or a collision), and counts what the *plant* (the env, not the
filter) measured, one record per episode (:class:`Counts`):

* ``collisions``: steps whose robot disc overlaps an obstacle disc or leaves the walls
  (``info["collision"]``);
* ``speed_violations``: steps faster than the limit of the place the robot is in at
  either end of the step (``info["speed_violation"]``);
* ``uncovered_negative_b_steps``: steps with a finite ``b < 0`` (the filter's composite
  barrier at the step's state) while no reported fallback explains it: no step since
  ``b`` was last ``>= 0`` on a rung that relaxes the STL constraint (rung 2 or 3). A
  negative ``b`` after rung 0/1 steps means the discrete-time step broke the
  continuous-time CBF guarantee without the filter saying so;
* ``ladder_counts``: steps on each rung 0-3;
* ``exception``: the error an episode raised (counted, never hidden);
* ``solver_faults``: steps whose accepted rung says a solve was rejected, raised,
  returned invalid data or ended in braking;
* minima and maxima: clearance to obstacles and walls (m), ``b`` (m), speed / limit.

:func:`aggregate` sums the records, in total and per policy. Policies are assigned
round-robin: episode ``i`` runs policy ``i mod P`` with seed ``seed_start + i``; the
default seed start (1 000 000) is disjoint from every seed the tests use.

Two engines run the same episodes: ``single`` (one :class:`~stlcbf_gym.envs.StationEnv`
per episode through :func:`stlcbf_gym.evaluation.run_episode`, OSQP or the exact solver)
and ``vector`` (:func:`run_episodes_vector`, up to N episodes at once on the vector env
through :func:`stlcbf_gym.evaluation.run_batched`, the exact solver); with the exact
solver their records agree (counts exactly, floats to 1e-9). :func:`soak` spreads chunks
of episodes (:class:`Chunk`, run by :func:`run_chunk`) over worker processes and, with a
:class:`Journal`, records each episode as it ends so that a re-run resumes.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import math
import os
import time
import traceback
from itertools import zip_longest
from pathlib import Path
from typing import Annotated, Callable, Iterable, Iterator

import numpy as np
import yaml
from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, StrictBool, StrictInt, StrictStr,
                      ValidationError, ValidationInfo, model_validator)
from tqdm import tqdm

from . import CONFIG_DIR
from .atomic import lock_exclusive
from .config_files import format_validation_errors
from .core.rungs import BRAKE
from .envs import StationEnv
from .envs.vector import StationVectorEnv
from .evaluation import PerEnvPolicies, run_batched, run_episode as run_recorded_episode
from .interrupts import raise_if_interrupted
from .parallel import run_unordered
from .policies import ADVERSARIAL, make_policy
from .scenario import Scenario
from .stl import Always, Eventually, Formula, Until, parse
from .wrappers import ShieldWrapper

__all__ = ["Chunk", "Counts", "DEFAULT_POLICIES", "DEFAULT_SEED_START", "Journal", "JournalEpisode", "SOAK_DT",
           "aggregate", "code_fingerprint", "engine_of", "parse_episode", "plot_soak", "randomised_station", "replay",
           "run_chunk", "run_episode", "run_episodes_vector", "scale_times", "soak", "solver_of"]

DEFAULT_POLICIES = ("random",) + tuple(ADVERSARIAL)
DEFAULT_SEED_START = 1_000_000
#: The soak's default control step, s: the paper's (``train_station.yaml``); the randomised
#: station's file steps at 0.05 s for RL, which ``dt=0.05`` reproduces.
SOAK_DT = 0.01
BATCHES_PER_ENV = 4  # episodes per sub-env in a vector chunk, so that their ends even out
FAULT_MARKERS = ("rejected", "solver error", "invalid data", "braking")
STATION_FILE = "train_station_random.yaml"
#: ``fast_people`` keeps only these keys of the file's random placement; the rest take
#: :class:`~stlcbf_gym.scenario.RandomPlacement`'s defaults (people up to
#: 1.5 * 0.3 * sqrt(1 + 4^2) = 1.86 m/s, faster than the crowd limit 1.05 m/s).
FAST_PEOPLE_KEEPS = ("region", "n_static", "n_moving", "clearance")


def randomised_station(dt: float | None = None, horizon_scale: float = 1.0, fast_people: bool = False,
                       solver: str = "osqp") -> Scenario:
    """The randomised train station of ``configs/train_station_random.yaml`` (a new layout
    and start every reset), set up for a soak.

    Args:
        dt: control step, s (None: :data:`SOAK_DT`, the paper's 0.01 s).
        horizon_scale: every time of the mission (the formula's windows and the horizon)
            times this factor (1 = the file's 60 s mission; 0.5 = a 30 s mission over the
            same places, for short runs). Scaled times are rounded to 12 significant digits.
        fast_people: the package's default placement bounds instead of the file's, whose
            people walk at most 1.2 * 0.25 * sqrt(1 + 3^2) = 0.95 m/s, below the crowd
            limit: a person faster than the robot may move can run into it whatever the
            filter does.
        solver: the filter's QP solver, ``"osqp"`` or ``"exact"`` (the vector env's).
    Raises:
        ScenarioError: the settings give an invalid station (e.g. too coarse a ``dt``).
    """
    data = yaml.safe_load((CONFIG_DIR / STATION_FILE).read_text())
    data["dt"] = SOAK_DT if dt is None else float(dt)
    data.setdefault("filter", {})["solver"] = solver
    if fast_people:
        placement = data["obstacles"]["random"]
        data["obstacles"]["random"] = {key: placement[key] for key in FAST_PEOPLE_KEEPS if key in placement}
    if horizon_scale != 1.0:
        data["formula"] = str(scale_times(parse(data["formula"]), horizon_scale))
        data["horizon"] = _scaled(float(data["horizon"]), horizon_scale)
    return Scenario.from_dict(data, source=f"randomised_station(dt={dt}, horizon_scale={horizon_scale})")


def _scaled(t: float, factor: float) -> float:
    return float(f"{t * factor:.12g}")


def scale_times(formula: Formula, factor: float) -> Formula:
    """``formula`` with every temporal operator's window ``[a, b]`` (s) times ``factor``."""
    changes = {}
    for f in dataclasses.fields(formula):
        value = getattr(formula, f.name)
        if isinstance(value, Formula):
            changes[f.name] = scale_times(value, factor)
        elif isinstance(value, tuple) and value and all(isinstance(v, Formula) for v in value):
            changes[f.name] = tuple(scale_times(v, factor) for v in value)
    if isinstance(formula, (Eventually, Always, Until)):
        changes.update(a=_scaled(formula.a, factor), b=_scaled(formula.b, factor))
    return dataclasses.replace(formula, **changes)


class Counts:
    """The soak's counts (module docstring) of N episodes at once, a step at a time over
    arrays (N,): the single engine is N = 1, the vector env's sub-envs N > 1.

    Args:
        n: episodes in flight. scenario: their scenario (the walls, the robot's radius).
    """

    def __init__(self, n: int, scenario: Scenario):
        m = scenario.map
        self.walls, self.body_radius = (m.x.low, m.x.high, m.y.low, m.y.high), scenario.robot.body_radius
        self._rows = np.arange(n)
        self.steps, self.collisions, self.speed_violations = (np.zeros(n, dtype=np.int64) for _ in range(3))
        self.uncovered, self.negative, self.faults = (np.zeros(n, dtype=np.int64) for _ in range(3))
        self.ladder = np.zeros((n, 4), dtype=np.int64)
        self.min_clearance, self.min_wall_clearance, self.min_b = (np.full(n, math.inf) for _ in range(3))
        self.max_speed_ratio = np.zeros(n)
        self.covered = np.zeros(n, dtype=bool)  # a rung 2/3 step since b was last >= 0

    def start(self, index: np.ndarray) -> None:
        """Episodes start on rows ``index`` (k,): their counts are cleared."""
        for counts in (self.steps, self.collisions, self.speed_violations, self.uncovered, self.negative, self.faults,
                       self.ladder):
            counts[index] = 0
        for low in (self.min_clearance, self.min_wall_clearance, self.min_b):
            low[index] = math.inf
        self.max_speed_ratio[index] = 0.0
        self.covered[index] = False

    def step(self, ladder, b, collision, speed_violation, clearance, xy, v_max_here, speed, fault) -> None:
        """One step of every row: the rung (N,) int, the filter's ``b`` (N,) m, the plant's
        collision and speed-violation flags (N,), clearance (N,) m, the pose's position
        (N, 2) m at the step's end, the limit where the robot is (N,) m/s, its speed (N,)
        m/s, and whether the accepted rung reports a solver fault (N,) bool."""
        self.steps += 1
        self.ladder[self._rows, ladder] += 1
        self.collisions += collision
        self.speed_violations += speed_violation
        np.minimum(self.min_clearance, clearance, out=self.min_clearance)
        (x_low, x_high, y_low, y_high), L = self.walls, self.body_radius
        x, y = xy[:, 0], xy[:, 1]
        for gap in (x - x_low - L, x_high - x - L, y - y_low - L, y_high - y - L):
            np.minimum(self.min_wall_clearance, gap, out=self.min_wall_clearance)
        ratio = np.divide(speed, v_max_here, out=np.zeros(len(speed)), where=v_max_here > 0)
        np.maximum(self.max_speed_ratio, ratio, out=self.max_speed_ratio)
        self.faults += fault
        self.covered |= ladder >= 2
        finite = np.isfinite(b)
        np.minimum(self.min_b, np.where(finite, b, math.inf), out=self.min_b)
        negative = finite & (b < 0.0)
        self.negative += negative
        self.uncovered += negative & ~self.covered
        self.covered &= ~(finite & (b >= 0.0) & (ladder < 2))

    def result(self, i: int, policy: str, seed: int, satisfied: bool, exception: str | None) -> dict:
        """Row ``i``'s episode as a journal record (JSON-ready)."""
        return {"policy": policy, "seed": seed, "steps": int(self.steps[i]), "collisions": int(self.collisions[i]),
                "speed_violations": int(self.speed_violations[i]),
                "uncovered_negative_b_steps": int(self.uncovered[i]), "negative_b_steps": int(self.negative[i]),
                "ladder_counts": self.ladder[i].tolist(), "solver_faults": int(self.faults[i]),
                "min_clearance": float(self.min_clearance[i]), "min_wall_clearance": float(self.min_wall_clearance[i]),
                "min_b": float(self.min_b[i]), "max_speed_ratio": float(self.max_speed_ratio[i]),
                "satisfied": bool(satisfied), "exception": exception}


class _SingleCounts:
    """:func:`~stlcbf_gym.evaluation.run_episode`'s ``on_step``: one shielded env's info into :class:`Counts`."""

    def __init__(self, env):
        self.base = env.unwrapped
        self.counts = Counts(1, self.base.scenario)
        self.info: dict = {}

    def __call__(self, info: dict) -> None:
        sf = info["safety_filter"]
        self.counts.step(np.array([int(sf["ladder"])]), np.array([float(sf["b"])]), np.array([bool(info["collision"])]),
                         np.array([bool(info["speed_violation"])]), np.array([float(info["clearance"])]),
                         self.base.state[None, :2], np.array([float(info["v_max_here"])]),
                         np.array([float(info["speed"])]),
                         np.array([any(m in sf["solver_status"] for m in FAULT_MARKERS)]))
        self.info = info


def run_episode(scenario: Scenario, policy_name: str, seed: int, mode: str = "adaptive") -> dict:
    """One shielded episode of ``scenario`` (its solver) with policy ``policy_name`` from
    ``reset(seed)``; returns its counts (:meth:`Counts.result`). An error inside the episode
    is recorded in ``exception`` (with the counts up to it), not raised."""
    env = ShieldWrapper(StationEnv(scenario), mode=mode, timing=False)
    counter = _SingleCounts(env)
    satisfied, exception = False, None
    try:
        run_recorded_episode(env, make_policy(policy_name, env, seed), seed, on_step=counter)
        satisfied = bool(counter.info["mission_satisfied"])
    except Exception as err:  # counted, never hidden
        raise_if_interrupted(err)
        exception = f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=4)}"
    return counter.counts.result(0, policy_name, seed, satisfied, exception)


class _VectorCounts:
    """:func:`~stlcbf_gym.evaluation.run_batched`'s recorder of soak counts: the vector
    env's batched info into :class:`Counts`. A solver fault there is the brake (the exact
    solver's only fault: a rung that no solve satisfies, the emergency rung included)."""

    def __init__(self, venv, policy_of: dict[int, str]):
        self.counts, self.policy_of = Counts(venv.num_envs, venv.scenario), policy_of

    def start(self, index: np.ndarray) -> None:
        self.counts.start(index)

    def step(self, info: dict) -> None:
        sf = info["safety_filter"]
        self.counts.step(sf["ladder"].astype(np.int64), sf["b"], info["collision"], info["speed_violation"],
                         info["clearance"], info["state"][:, :2], info["v_max_here"], info["speed"],
                         sf["solver_status"] == BRAKE)

    def finish(self, i: int, seed: int, info: dict) -> dict:
        return self.counts.result(i, self.policy_of[seed], seed, bool(info["mission_satisfied"][i]), None)


def run_episodes_vector(scenario: Scenario, jobs: list[tuple[str, int]], mode: str = "adaptive",
                        num_envs: int = 64) -> Iterator[dict]:
    """The episodes ``jobs`` ((policy, seed) each) on a vector env of up to ``num_envs``
    sub-envs, each policy acting on its sub-env (:class:`~stlcbf_gym.evaluation.PerEnvPolicies`);
    yields each episode's counts as it ends, the same as :func:`run_episode` with the
    exact solver gives (floats to 1e-9). Should the batch raise, the episodes not yet
    finished run one by one through :func:`run_episode` (exact solver), which records the error."""
    policy_of = dict((seed, name) for name, seed in jobs)
    venv = StationVectorEnv(min(num_envs, len(jobs)), scenario, shield=mode)
    policies = PerEnvPolicies(venv, lambda view, seed: make_policy(policy_of[seed], view, seed))
    done = set()
    try:
        for seed, episode in run_batched(venv, policies, [seed for _, seed in jobs], _VectorCounts(venv, policy_of)):
            done.add(seed)
            yield episode
    except Exception as err:
        raise_if_interrupted(err)
        exact = scenario.with_solver("exact")
        for name, seed in jobs:
            if seed not in done:
                yield run_episode(exact, name, seed, mode)


@dataclasses.dataclass(frozen=True)
class Chunk:
    """A unit of work for one worker: the episodes ``jobs`` ((policy, seed) each) on
    :func:`randomised_station` ``(dt, horizon_scale, fast_people, solver)`` in filter
    ``mode``, on the single engine (``num_envs`` 1) or a vector env of ``num_envs``.
    Picklable, so that any process pool or cluster can run :func:`run_chunk` on it."""

    dt: float | None
    horizon_scale: float
    fast_people: bool
    mode: str
    solver: str
    num_envs: int
    jobs: tuple[tuple[str, int], ...]


def run_chunk(chunk: Chunk) -> list[dict]:
    """The counts (:func:`run_episode`'s records) of every episode of ``chunk``, in the order they end."""
    scenario = randomised_station(chunk.dt, chunk.horizon_scale, chunk.fast_people, solver=chunk.solver)
    if chunk.num_envs > 1:
        return list(run_episodes_vector(scenario, list(chunk.jobs), chunk.mode, chunk.num_envs))
    return [run_episode(scenario, name, seed, chunk.mode) for name, seed in chunk.jobs]


def aggregate(results: list[dict], wall_s: float) -> dict:
    """Totals over the episode records ``results`` and per-policy figures (JSON-ready;
    minima that nothing measured are None; ``wall_s`` is stored rounded to 0.01 s)."""
    finite = lambda v: None if not math.isfinite(v) else round(v, 6)  # noqa: E731
    per_policy = {}
    for r in results:
        p = per_policy.setdefault(r["policy"], {"episodes": 0, "steps": 0, "steps_past_rung_0": 0,
                                                "episodes_past_rung_0": 0, "ladder_counts": [0, 0, 0, 0],
                                                "collisions": 0, "speed_violations": 0,
                                                "uncovered_negative_b_steps": 0, "exceptions": 0,
                                                "satisfied": 0, "min_clearance": math.inf, "min_wall_clearance": math.inf,
                                                "min_b": math.inf,
                                                "max_speed_ratio": 0.0})
        p["episodes"] += 1
        p["steps"] += r["steps"]
        past = sum(r["ladder_counts"][1:])
        p["steps_past_rung_0"] += past
        p["episodes_past_rung_0"] += past > 0
        p["ladder_counts"] = [a + b for a, b in zip(p["ladder_counts"], r["ladder_counts"])]
        for key in ("collisions", "speed_violations", "uncovered_negative_b_steps"):
            p[key] += r[key]
        p["exceptions"] += r["exception"] is not None
        p["satisfied"] += r["satisfied"]
        p["min_clearance"] = min(p["min_clearance"], r["min_clearance"])
        p["min_wall_clearance"] = min(p["min_wall_clearance"], r["min_wall_clearance"])
        p["min_b"] = min(p["min_b"], r["min_b"])
        p["max_speed_ratio"] = max(p["max_speed_ratio"], r["max_speed_ratio"])
    for p in per_policy.values():
        p["rate_steps_past_rung_0"] = p["steps_past_rung_0"] / p["steps"] if p["steps"] else 0.0
        for key in ("min_clearance", "min_wall_clearance", "min_b"):
            p[key] = finite(p[key])
        p["max_speed_ratio"] = round(p["max_speed_ratio"], 6)
    ladder = [sum(r["ladder_counts"][k] for r in results) for k in range(4)]
    errors = [{"policy": r["policy"], "seed": r["seed"], "error": r["exception"]}
              for r in results if r["exception"] is not None]
    return {
        "episodes": len(results),
        "collisions": sum(r["collisions"] for r in results),
        "speed_violations": sum(r["speed_violations"] for r in results),
        "uncovered_negative_b_steps": sum(r["uncovered_negative_b_steps"] for r in results),
        "ladder_counts": {str(k): ladder[k] for k in range(4)},
        "exceptions": len(errors),
        "wall_s": round(wall_s, 2),
        "steps": sum(r["steps"] for r in results),
        "negative_b_steps": sum(r["negative_b_steps"] for r in results),
        "solver_faults": sum(r["solver_faults"] for r in results),
        "satisfied_episodes": sum(r["satisfied"] for r in results),
        "per_policy": per_policy,
        "exception_list": errors[:20],
    }


def code_fingerprint() -> str:
    """sha256 (hex, 16 chars) of the code a soak episode runs: every module of the package
    but its command lines (``stlcbf_gym/cli``), the config files and the numpy/osqp/scipy
    versions. A journal written by other code is never resumed; edits elsewhere (README,
    tests, scripts, command lines) do not count. Every other module counts, even those an
    episode does not import: conservative on purpose, as a soak's figures must describe
    the code that produced them. Files are named relative to the package and to the
    configs folder, so editable and regular installs agree."""
    package = Path(__file__).resolve().parent
    skip = (CONFIG_DIR.resolve(), package / "cli")
    named = [(f"stlcbf_gym/{p.relative_to(package).as_posix()}", p) for p in package.rglob("*.py")
             if not any(folder in p.parents for folder in skip)]
    named += [(f"configs/{p.name}", p) for p in CONFIG_DIR.glob("*.yaml")]
    digest = hashlib.sha256()
    for name, path in sorted(named):
        digest.update(name.encode() + b"\0" + path.read_bytes())
    for dist in ("numpy", "osqp", "scipy"):
        digest.update(f"{dist}=={importlib.metadata.version(dist)}".encode())
    return digest.hexdigest()[:16]


Count = Annotated[StrictInt, Field(ge=0)]
FiniteNonNegative = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]


def _minimum(value: float) -> float:
    if math.isnan(value) or value == -math.inf:
        raise ValueError("must be a number, or Infinity when nothing was measured; not NaN or -Infinity")
    return value


#: A minimum over the episode's steps, m: +inf when no step measured it (no finite ``b``).
Minimum = Annotated[float, Field(strict=True), AfterValidator(_minimum)]
PER_STEP_COUNTS = ("collisions", "speed_violations", "negative_b_steps", "solver_faults")


class JournalEpisode(BaseModel):
    """One episode line of a :class:`Journal`: :func:`run_episode`'s counts plus ``run``
    (>= 1) and ``run_elapsed_s`` (s). Counts are ints >= 0, each at most ``steps`` (counted
    at most once a step), ``uncovered_negative_b_steps <= negative_b_steps``, the 4 rungs'
    counts sum to ``steps`` (unless the episode raised), and ``policy`` is the one the
    round-robin of the journal's settings (validation context) gives ``seed``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: StrictStr
    seed: Count
    steps: Count
    collisions: Count
    speed_violations: Count
    uncovered_negative_b_steps: Count
    negative_b_steps: Count
    ladder_counts: Annotated[list[Count], Field(min_length=4, max_length=4)]
    solver_faults: Count
    min_clearance: Minimum
    min_wall_clearance: Minimum
    min_b: Minimum
    max_speed_ratio: FiniteNonNegative
    satisfied: StrictBool
    exception: Annotated[StrictStr, Field(min_length=1)] | None
    run: Annotated[StrictInt, Field(ge=1)]
    run_elapsed_s: FiniteNonNegative

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo):
        for key in PER_STEP_COUNTS:
            if getattr(self, key) > self.steps:
                raise ValueError(f"field '{key}' = {getattr(self, key)} exceeds 'steps' = {self.steps} "
                                 f"(counted at most once a step)")
        if self.uncovered_negative_b_steps > self.negative_b_steps:
            raise ValueError(f"field 'uncovered_negative_b_steps' = {self.uncovered_negative_b_steps} exceeds "
                             f"'negative_b_steps' = {self.negative_b_steps}")
        if self.exception is None and sum(self.ladder_counts) != self.steps:
            raise ValueError(f"field 'ladder_counts' = {self.ladder_counts} sums to {sum(self.ladder_counts)}, "
                             f"not 'steps' = {self.steps} (every step is on one rung)")
        policies, start = info.context["policies"], info.context["seed_start"]
        if self.seed < start:
            raise ValueError(f"field 'seed' = {self.seed} is below the journal's seed_start = {start}")
        expected = policies[(self.seed - start) % len(policies)]
        if self.policy != expected:
            raise ValueError(f"field 'policy' = {self.policy!r}: seed {self.seed} runs {expected!r} "
                             f"(policy (seed - seed_start) mod {len(policies)} of {policies})")
        return self


def parse_episode(line: str, settings: dict) -> dict:
    """The episode record on one journal line, checked by :class:`JournalEpisode` against
    the journal's ``settings``; ValueError saying what is wrong (one line)."""
    try:
        episode = json.loads(line)
    except (json.JSONDecodeError, RecursionError) as err:
        raise ValueError(f"not valid JSON: {err}") from None
    if not isinstance(episode, dict):
        raise ValueError(f"a JSON {type(episode).__name__}, not an object")
    try:
        JournalEpisode.model_validate(episode, context=settings)
    except ValidationError as err:
        raise ValueError("; ".join(part.strip() for part in format_validation_errors(err).splitlines())) from None
    return episode


class Journal:
    """Append-only record of finished episodes, so that a long soak survives an interrupt.

    The file is JSON lines: a header ``{"soak_journal": 1, "settings": ..., "code": ...}``,
    then one line per finished episode (its :func:`run_episode` counts plus
    ``"run"``, ``"run_elapsed_s"``), each flushed and fsynced as it is written. Opening an
    existing journal checks that its settings and :func:`code_fingerprint` match (else
    :class:`ValueError` naming what differs), drops a torn last line, checks every other
    line (:func:`parse_episode`, and no seed twice; else :class:`ValueError` naming the
    line by its number), and yields the episodes already done; episodes are seeded one
    by one, so a resumed soak counts exactly what an uninterrupted one would.

    A writer holds an exclusive ``flock`` on the file: a second soak on the same journal
    is refused (:class:`ValueError`) instead of interleaving its lines.

    Args:
        path: the journal file (created with its folder if absent).
        settings: the soak's arguments that change what an episode does (JSON-ready).
        read_only: only read what is there (it may be being written): no lock, no repair,
            and a journal of other code is read too (``code`` says whose it is).
    """

    def __init__(self, path: str | Path, settings: dict, read_only: bool = False):
        self.path = Path(path)
        self.done: dict[int, dict] = {}
        self._fh = None
        header = {"soak_journal": 1, "settings": settings, "code": code_fingerprint()}
        self.code = header["code"]  # whose episodes these are (an old journal's, once read)
        if self.path.exists() and not self.path.is_file():
            raise ValueError(f"--journal {self.path}: not a regular file")
        if read_only:
            if not (self.path.exists() and self.path.stat().st_size > 0):
                raise ValueError(f"--journal {self.path}: no such journal to report on")
            self._load(header, read_only=True)
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a")  # created if absent; nothing is written before the lock
        except OSError as err:
            raise ValueError(f"--journal {self.path}: cannot write it: {err.strerror or err}") from None
        if not lock_exclusive(self._fh):
            self._fh.close()
            raise ValueError(f"--journal {self.path}: another soak is writing it")
        header_line = json.dumps(header) + "\n"
        if header_line.encode().startswith(self.path.read_bytes()):  # new, or its header torn
            self._fh.truncate(0)
            self._write(header_line)
        else:
            try:
                self._load(header, read_only=False)
            except ValueError:
                self._fh.close()
                raise
        self.run = 1 + max((r["run"] for r in self.done.values()), default=0)

    def _load(self, header: dict, read_only: bool) -> None:
        raw = self.path.read_bytes()
        complete = raw[: raw.rfind(b"\n") + 1]  # a torn last line (killed mid-write) is dropped
        try:
            lines = complete.decode("utf-8").splitlines()
            found = json.loads(lines[0]) if lines else {}
        except (UnicodeDecodeError, json.JSONDecodeError):
            lines, found = [], {}
        if not isinstance(found, dict):
            found = {}
        if found.get("soak_journal") != 1:
            raise ValueError(f"--journal {self.path}: not a soak journal (first line {lines[:1]})")
        self.code = found.get("code")
        for key in ("settings",) if read_only else ("settings", "code"):
            if found.get(key) != header[key]:
                raise ValueError(f"--journal {self.path}: written with {key} {found.get(key)}, this run has "
                                 f"{header[key]}; use a new journal file to start afresh")
        line_of: dict[int, int] = {}  # seed -> the line that records it
        for number, line in enumerate(lines[1:], start=2):
            try:
                episode = parse_episode(line, header["settings"])
                if episode["seed"] in line_of:
                    raise ValueError(f"seed {episode['seed']} is already recorded on line {line_of[episode['seed']]}")
            except ValueError as err:
                raise ValueError(f"--journal {self.path}: line {number} is not an episode record ({err}): "
                                 f"{line[:80]!r}; the file is damaged (remove that line, or use a new "
                                 f"journal)") from None
            line_of[episode["seed"]] = number
            self.done[episode["seed"]] = episode
        if not read_only and len(complete) != len(raw):
            self._fh.truncate(len(complete))

    def append(self, episode: dict, run_elapsed_s: float) -> None:
        """Record one finished episode (``run_elapsed_s``: s since this run started)."""
        episode = dict(episode, run=self.run, run_elapsed_s=round(run_elapsed_s, 3))
        self._write(json.dumps(episode) + "\n")
        self.done[episode["seed"]] = episode

    def _write(self, line: str) -> None:
        self._fh.write(line)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def wall_s(self) -> float:
        """Wall time over every run that wrote to this journal, s (each up to its last episode)."""
        runs: dict[int, float] = {}
        for e in self.done.values():
            runs[e["run"]] = max(runs.get(e["run"], 0.0), e["run_elapsed_s"])
        return sum(runs.values())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


#: ``runner(fn, chunks, workers)`` yields ``fn(chunk)`` for every chunk as each finishes.
Runner = Callable[[Callable, Iterable, int], Iterator]


def soak(episodes: int, workers: int = 1, dt: float | None = None, horizon_scale: float = 1.0,
         policies=DEFAULT_POLICIES, mode: str = "adaptive", seed_start: int = DEFAULT_SEED_START,
         fast_people: bool = False, progress: bool = False, journal: str | Path | None = None,
         report_only: bool = False, num_envs: int = 1, solver: str | None = None,
         runner: Runner = run_unordered) -> dict:
    """Run the soak and return :func:`aggregate`'s dict (``wall_s`` included) plus
    ``partial``, ``episode_results`` (the records, by seed) and ``journal_code``.

    Episode ``i`` runs ``policies[i % len(policies)]`` with seed ``seed_start + i`` on
    :func:`randomised_station` ``(dt, horizon_scale, fast_people)``. ``num_envs`` 1 runs
    each episode on its own env with ``solver`` (default ``"osqp"``); ``num_envs`` > 1
    runs up to that many at once in each worker on the vector env, whose solver is the
    exact one (``solver`` must then be None or ``"exact"``). A journal records the engine
    (``single``/``vector``) and the solver in its settings: the two engines agree to
    rounding (1e-9), not bit for bit, so a journal is resumed and replayed by the engine
    that wrote it (with any ``num_envs``: each episode is seeded and stepped on its own).

    With ``journal``, finished episodes are recorded as they end and a re-run with the same
    arguments skips them (:class:`Journal`); ``wall_s`` then sums every run's wall time.
    ``report_only`` (with a journal) runs nothing and summarises what it holds.
    ``KeyboardInterrupt`` returns the episodes finished so far with ``"partial": True``.
    ``runner`` runs the :class:`Chunk` s (default: :func:`~stlcbf_gym.parallel.run_unordered`,
    a local process pool of ``workers``).
    """
    if report_only and journal is None:
        raise ValueError("report_only needs a journal")
    engine = engine_of(num_envs)
    solver = solver_of(num_envs, solver)
    policies = tuple(policies)
    jobs = [(policies[i % len(policies)], seed_start + i) for i in range(episodes)]
    record = None
    if journal is not None:
        settings = {"dt": dt, "horizon_scale": horizon_scale, "policies": list(policies), "mode": mode,
                    "seed_start": seed_start, "fast_people": fast_people, "engine": engine, "solver": solver}
        record = Journal(journal, settings, read_only=report_only)
    wanted = {seed for _, seed in jobs}
    results = [] if record is None else [e for s, e in record.done.items() if s in wanted]
    todo = [] if report_only else [job for job in jobs if record is None or job[1] not in record.done]
    size = 5 if num_envs == 1 else max(1, min(BATCHES_PER_ENV * num_envs, -(-len(todo) // workers)))
    chunks = [Chunk(dt, horizon_scale, fast_people, mode, solver, num_envs, tuple(todo[i:i + size]))
              for i in range(0, len(todo), size)]
    tic = time.perf_counter()
    partial = False
    bar = tqdm(total=episodes, initial=len(results), desc="soak", unit="episode", disable=not progress)
    try:
        for part in runner(run_chunk, chunks, min(workers, len(chunks))):
            for episode in part:
                results.append(episode)
                if record is not None:
                    record.append(episode, time.perf_counter() - tic)
            bar.update(len(part))
    except KeyboardInterrupt:
        partial = True
    finally:
        bar.close()
        if record is not None:
            record.close()
    wall_s = time.perf_counter() - tic if record is None else record.wall_s()
    results.sort(key=lambda r: r["seed"])
    out = aggregate(results, wall_s)
    out["partial"] = partial or len(results) < episodes
    out["episode_results"] = results
    out["journal_code"] = None if record is None else record.code
    return out


def replay(results: list[dict], count: int, dt: float | None = None, horizon_scale: float = 1.0,
           fast_people: bool = False, mode: str = "adaptive", num_envs: int = 1,
           solver: str | None = None) -> list[int]:
    """Re-run ``count`` recorded episodes with this code, on the engine and solver that
    ``num_envs`` and ``solver`` give (:func:`soak`); return the seeds whose counts differ
    from the record in any way (floats compared exactly). The episodes are spread
    evenly over each policy's seeds, the policies in turn (a plain stride over the seeds
    would pick one policy only: they alternate with the seed)."""
    if count < 1 or not results:
        return []
    scenario = randomised_station(dt, horizon_scale, fast_people, solver=solver_of(num_envs, solver))
    groups = [[r for r in results if r["policy"] == name] for name in dict.fromkeys(r["policy"] for r in results)]
    share = -(-count // len(groups))  # per policy, rounded up
    spread = [group[:: max(1, len(group) // share)][:share] for group in groups]
    picked = [r for turn in zip_longest(*spread) for r in turn if r is not None][:count]
    jobs = [(old["policy"], old["seed"]) for old in picked]
    rerun = run_episodes_vector(scenario, jobs, mode, num_envs) if num_envs > 1 else \
        (run_episode(scenario, name, seed, mode) for name, seed in jobs)
    new_of = {new["seed"]: new for new in rerun}
    return [old["seed"] for old in picked if any(old[key] != value for key, value in new_of[old["seed"]].items())]


def engine_of(num_envs: int) -> str:
    """``"single"`` (one env per episode) for ``num_envs`` 1, else ``"vector"``."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return "single" if num_envs == 1 else "vector"


def solver_of(num_envs: int, solver: str | None) -> str:
    """The filter's solver: ``solver`` (default ``"osqp"``) on the single engine; the vector
    env's exact solver otherwise (ValueError for ``"osqp"`` there)."""
    if solver not in (None, "osqp", "exact"):
        raise ValueError(f"solver must be 'osqp' or 'exact', got {solver!r}")
    if engine_of(num_envs) == "vector":
        if solver == "osqp":
            raise ValueError(f"num_envs = {num_envs} runs the vector env, whose solver is 'exact', not 'osqp'")
        return "exact"
    return solver or "osqp"


def plot_soak(results: list[dict], path: str | Path) -> None:
    """Per policy: each episode's min clearance to obstacles (m) and min ``b`` (m), and the
    share of steps past rung 0 (PNG, written atomically)."""
    from matplotlib.figure import Figure

    from .plotting import save_figure

    names = list(dict.fromkeys(r["policy"] for r in results))
    fig = Figure(figsize=(13, 3.8), dpi=100, layout="constrained")
    axes = fig.subplots(1, 3)
    rng = np.random.default_rng(0)  # horizontal jitter only
    for i, name in enumerate(names):
        mine = [r for r in results if r["policy"] == name]
        for ax, key in zip(axes[:2], ("min_clearance", "min_b")):
            y = np.array([r[key] for r in mine if math.isfinite(r[key])])
            ax.scatter(i + rng.uniform(-0.3, 0.3, len(y)), y, s=3, alpha=0.4)
        steps = sum(r["steps"] for r in mine)
        past = np.sum([r["ladder_counts"][1:] for r in mine], axis=0) / max(steps, 1)
        for rung, share in enumerate(past, start=1):
            axes[2].bar(i + (rung - 2) * 0.27, 100 * share, width=0.27, color=f"C{rung}",
                        label=f"rung {rung}" if i == 0 else None)
    for ax, label in zip(axes, ("min clearance to obstacles [m]", "min b [m]", "steps on rung [%]")):
        ax.set_xticks(range(len(names)), names, rotation=20)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[1].axhline(0.0, color="k", lw=0.8)
    axes[2].set_yscale("log")
    axes[2].legend()
    fig.suptitle(f"soak: {len(results)} shielded episodes, {sum(r['steps'] for r in results):,} steps")
    save_figure(fig, path)
