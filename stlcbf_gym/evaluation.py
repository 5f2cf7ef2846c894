"""Evaluation: run episodes, record the full trajectory, and score it independently.

Metrics come from the recorded trajectory, not from the barrier or the env's flags:

* robustness: the STL monitor (standard quantitative semantics) on the positions;
  satisfied when robustness > 0 (stored as None when it is -inf: an episode that ended
  on a failure before a later task's window opened; JSON has no infinity);
* per temporal task, once each, by name, in the formula's written order (the fields of
  :func:`stlcbf_gym.mission.task_row`): its robustness and ``satisfied`` (> 0) from the
  monitor; for ``F`` and ``U`` the activation time (the mission's switching rule, taken
  from the env's report of the task of that name), the first sample in the window from
  then on at which the goal (the ``U``'s right side) has robustness > 0, whether a ``U``'s
  left side held until then, and the phase duration; for ``G`` whether it held over its
  window and its minimum robustness there; ``total_time`` is the sum of the ``F`` and ``U``
  durations (Table I; None unless every one of them was met);
* collisions: any sample with centre distance < L + r_o (obstacle positions recomputed
  from the world model at the recorded times); minimum clearance (m);
* speed violations: a step whose speed exceeds the limit of the place the robot is in,
  at either end of the step (zones without look-ahead);
* the minimum composite barrier over steps with an active task, ladder counts, and the
  filter's time per step;
* the shield's share: the fraction of steps on which it changed the action
  (``intervention_fraction``) and the mean ``intervention_norm`` (rad/s of wheel speed);
* smoothness: ``mean_jerk`` (m/s^3), the mean of :func:`stlcbf_gym.metrics.jerk` along the
  recorded positions (finite differences, no padding at the trajectory's ends);
* room around people: ``min_distance_to_people`` (m), the smallest gap
  (:func:`stlcbf_gym.metrics.disc_gaps`) between the robot's disc and a person's (moving
  obstacle) disc over the episode (None without people).

* stalls: ``stalled`` (the shield's ``info["stalled"]`` at some step: the robot stopped
  short of an active goal with the STL slack rising, :mod:`stlcbf_gym.core.stall`) and
  ``stalled_at`` (s, the first such step's time); the summary counts ``stalled_episodes``.
* the guided user (scenarios with ``user:``): ``user`` per episode and in the summary
  (:mod:`stlcbf_gym.user_evaluation`: the fraction of steps in view, out-of-view steps by
  rung, min/mean/max distance, time outside the band, user collisions, the monitor's
  ``G[0,T](dist(user) <= d_max)``), ``collision`` includes the user, and
  ``failure_reason`` says why an episode failed (a missed deadline while the user hesitated).

Rates get a 95% Wilson score interval (``scipy.stats.binomtest(...).proportion_ci``).

``summary.json`` is written atomically (temporary file, then rename).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Protocol

import numpy as np
from scipy.stats import binomtest

from .atomic import write_json  # noqa: F401  (re-exported: evaluation.write_json)
from .envs import StationEnv
from .metrics import disc_gaps, jerk
from .core.tasks import Entry, task_row, total_time
from .stl import Always, monitor
from .user_evaluation import failure_reason, summarize_user, user_metrics

Policy = Callable[[np.ndarray], np.ndarray]

#: ``[low, high)``: the held-out evaluation seeds (README's tables); training never uses them.
HELD_OUT_SEEDS = (100_000, 100_200)


@dataclass
class EpisodeRecord:
    """One episode, sampled every ``dt``.

    Attributes:
        seed: reset seed. times: (N+1,) s. states: (N+1, 3) [m, m, rad].
        speed, v_max_filter: (N,) m/s, the applied speed and the filter's limit (NaN
            unshielded). b: (N,) m (inf with no active task; NaN unshielded).
        ladder: (N,) int (-1 unshielded). filter_time: (N,) s. intervention: (N,) rad/s.
        tasks: the mission table at the end (see :meth:`Mission.table`).
        mode: filter mode or None (no shield).
        intervened: (N,) bool, whether the shield changed the action (all False unshielded).
        cost: (N,) the env's ``info["cost"]`` per step.
        stalled: (N,) bool, the shield's stall flag per step (all False unshielded).
        user: with a guided user, ``positions`` (N+1, 2) m and ``in_view``, ``collision``,
            ``hesitating`` (N,) bool from ``info["user"]``, ``rows_violated`` (N,) bool (the
            filter's ``user_rows_violation`` above ``feasibility_tol``); None without one.
    """

    seed: int
    times: np.ndarray
    states: np.ndarray
    speed: np.ndarray
    v_max_filter: np.ndarray
    b: np.ndarray
    ladder: np.ndarray
    filter_time: np.ndarray
    intervention: np.ndarray
    tasks: list = field(default_factory=list)
    mode: str | None = None
    intervened: np.ndarray | None = None
    cost: np.ndarray | None = None
    stalled: np.ndarray | None = None
    user: dict | None = None


def run_episode(env, policy: Policy, seed: int, on_step: Callable[[dict], None] | None = None) -> EpisodeRecord:
    """Roll out ``policy`` (obs -> action) on ``env`` (a StationEnv, maybe shielded) from ``reset(seed)``.

    ``on_step(info)``, if given, sees each step's info as the step ends (per-step counters
    such as :class:`stlcbf_gym.stress.Counts`, which need flags the record does not keep).
    """
    obs, reset_info = env.reset(seed=seed)
    base: StationEnv = env.unwrapped
    times, states = [base.time], [base.state.copy()]
    user = None if "user" not in reset_info else {"positions": [reset_info["user"]["position"]], "in_view": [],
                                                  "collision": [], "hesitating": [], "rows_violated": []}
    tolerance = base.scenario.filter.feasibility_tol
    speed, vmax, b, ladder, ftime, interv, flags, cost, stalled = [], [], [], [], [], [], [], [], []
    mode = None
    info: dict = {}
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if on_step is not None:
            on_step(info)
        times.append(base.time)
        states.append(base.state.copy())
        speed.append(info["speed"])
        cost.append(info["cost"])
        if user is not None:
            user["positions"].append(info["user"]["position"])
            for key in ("in_view", "collision", "hesitating"):
                user[key].append(info["user"][key])
            violation = info["safety_filter"]["user_rows_violation"] if "safety_filter" in info else 0.0
            user["rows_violated"].append(violation > tolerance)
        sf = info.get("safety_filter")
        if sf is not None:
            mode = sf["mode"]
            vmax.append(sf["v_max"]), b.append(sf["b"]), ladder.append(sf["ladder"])
            ftime.append(sf["solve_time_s"]), interv.append(sf["intervention_norm"]), flags.append(sf["intervened"])
            stalled.append(sf["stalled"])
        else:
            vmax.append(np.nan), b.append(np.nan), ladder.append(-1), ftime.append(np.nan), interv.append(0.0)
            flags.append(False), stalled.append(False)
        if terminated or truncated:
            break
    return EpisodeRecord(seed, np.array(times), np.array(states), np.array(speed), np.array(vmax), np.array(b),
                         np.array(ladder, dtype=int), np.array(ftime), np.array(interv), info.get("tasks", []), mode,
                         np.array(flags, dtype=bool), np.array(cost, dtype=float), np.array(stalled, dtype=bool),
                         None if user is None else {key: np.array(value) for key, value in user.items()})


class BatchPolicy(Protocol):
    """A policy over the N sub-envs of a :class:`~stlcbf_gym.envs.vector.StationVectorEnv`.

    ``reset(index, seeds)`` is called when sub-envs ``index`` (k,) start the episodes of
    ``seeds`` (k,) (after their reset); ``policy(obs)`` maps observations (N, obs_dim) to
    actions (N, 3) (normalised world twists).
    """

    def reset(self, index: np.ndarray, seeds: np.ndarray) -> None: ...

    def __call__(self, obs: np.ndarray) -> np.ndarray: ...


class StatelessPolicy:
    """A :class:`BatchPolicy` of a function ``obs (N, d) -> actions (N, 3)`` that keeps no
    per-episode state (the zero action, a deterministic PPO model)."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]):
        self.fn = fn

    def reset(self, index: np.ndarray, seeds: np.ndarray) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.fn(obs)


def zero_policy(n: int) -> StatelessPolicy:
    """The zero action for N sub-envs (under the shield: the paper's nominal controller)."""
    zeros = np.zeros((n, 3), dtype=np.float32)
    return StatelessPolicy(lambda obs: zeros)


class RandomBatchPolicy:
    """Uniform actions in ``[-1, 1]^3``, each episode's from ``np.random.default_rng(seed)``,
    the same stream as one ``rng.uniform(-1, 1, size=3)`` a step (evaluate's ``random``).

    Args:
        n: sub-envs. n_steps: the most steps an episode takes (each episode's actions
            are drawn at its start: ``n * n_steps * 12`` bytes).
    """

    def __init__(self, n: int, n_steps: int):
        self.actions = np.zeros((n, n_steps, 3), dtype=np.float32)
        self.step = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)

    def reset(self, index: np.ndarray, seeds: np.ndarray) -> None:
        for i, seed in zip(index.tolist(), seeds.tolist()):
            self.actions[i] = np.random.default_rng(seed).uniform(-1.0, 1.0, size=self.actions.shape[1:])
        self.step[index] = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        actions = self.actions[self._rows, np.minimum(self.step, self.actions.shape[1] - 1)]
        self.step += 1
        return actions


class SubEnvView:
    """Sub-env ``i`` of a vector env as a single-robot policy reads it (``env.unwrapped``'s
    ``state`` (3,), ``time`` s, ``world``, ``scenario``), so that the policies of
    :mod:`stlcbf_gym.policies` run on it unchanged. ``world`` is the sub-env's layout as a
    :class:`~stlcbf_gym.world.World`, refreshed by :meth:`new_episode`."""

    def __init__(self, venv, i: int):
        self.venv, self.i, self.scenario = venv, i, venv.scenario
        self.new_episode()

    def new_episode(self) -> None:
        self.world = self.venv.world.world(self.i)

    @property
    def unwrapped(self) -> "SubEnvView":
        return self

    @property
    def state(self) -> np.ndarray:
        return self.venv.state[self.i]

    @property
    def time(self) -> float:
        return float(self.venv.step_index[self.i] * self.venv.dt)


class PerEnvPolicies:
    """A :class:`BatchPolicy` made of one single-robot policy per sub-env (the policies of
    :mod:`stlcbf_gym.policies`), each acting on a :class:`SubEnvView`.

    Args:
        venv: the vector env. factory: ``factory(view, seed) -> policy`` for the episode
            of ``seed`` (called at each episode start; then ``policy.reset(seed)``, as
            the single path does after ``env.reset``).
    """

    def __init__(self, venv, factory: Callable):
        self.factory = factory
        self.views = [SubEnvView(venv, i) for i in range(venv.num_envs)]
        self.policies: list = [None] * venv.num_envs

    def reset(self, index: np.ndarray, seeds: np.ndarray) -> None:
        for i, seed in zip(index.tolist(), seeds.tolist()):
            self.views[i].new_episode()
            self.policies[i] = self.factory(self.views[i], seed)
            self.policies[i].reset(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.array([policy(o) for policy, o in zip(self.policies, obs)], dtype=np.float32)


class EpisodeRecorder:
    """Collects the :class:`EpisodeRecord` of each sub-env's episode from the vector env's
    batched info, with no Python loop over sub-envs per step (buffers (N, n_steps + 1, ...)
    float64, about ``80 * N * n_steps`` bytes). The vector shield measures no wall-clock
    time: ``filter_time`` is NaN (``filter_time_us`` then reports None)."""

    def __init__(self, venv):
        n, k = venv.num_envs, venv.n_steps + 1
        self.venv, self._rows = venv, np.arange(n)
        self.mode = venv.shield
        self.steps = np.zeros(n, dtype=np.int64)
        self.times, self.states = np.zeros((n, k)), np.zeros((n, k, 3))
        self.speed, self.v_max, self.b = np.zeros((n, k)), np.full((n, k), np.nan), np.full((n, k), np.nan)
        self.ladder = np.full((n, k), -1, dtype=np.int64)
        self.intervention, self.cost = np.zeros((n, k)), np.zeros((n, k))
        self.intervened = np.zeros((n, k), dtype=bool)
        self.stalled = np.zeros((n, k), dtype=bool)
        self.user = None if venv.world.user is None else {
            "positions": np.zeros((n, k, 2)), **{key: np.zeros((n, k), dtype=bool)
                                                 for key in ("in_view", "collision", "hesitating", "rows_violated")}}

    def start(self, index: np.ndarray) -> None:
        """Sub-envs ``index`` (k,) start an episode at the vector env's current state."""
        self.steps[index] = 0
        self.times[index, 0] = 0.0
        self.states[index, 0] = self.venv.state[index]
        if self.user is not None:
            self.user["positions"][index, 0] = self.venv.world.user.position[index]

    def step(self, info: dict) -> None:
        """Record one step of every sub-env from ``info`` (before the autoreset)."""
        rows, j = self._rows, self.steps
        self.times[rows, j + 1] = info["time"]
        self.states[rows, j + 1] = info["state"]
        self.speed[rows, j], self.cost[rows, j] = info["speed"], info["cost"]
        sf = info.get("safety_filter")
        if sf is not None:
            self.v_max[rows, j], self.b[rows, j], self.ladder[rows, j] = sf["v_max"], sf["b"], sf["ladder"]
            self.intervention[rows, j], self.intervened[rows, j] = sf["intervention_norm"], sf["intervened"]
            self.stalled[rows, j] = sf["stalled"]
        if self.user is not None:
            self.user["positions"][rows, j + 1] = info["user"]["position"]
            for key in ("in_view", "collision", "hesitating"):
                self.user[key][rows, j] = info["user"][key]
            if sf is not None:
                self.user["rows_violated"][rows, j] = sf["user_rows_violation"] > self.venv.scenario.filter.feasibility_tol
        self.steps += 1

    def finish(self, i: int, seed: int, info: dict) -> EpisodeRecord:
        """The record of sub-env ``i``'s episode of ``seed``, which ended at this step."""
        k = int(self.steps[i])
        return EpisodeRecord(seed, self.times[i, : k + 1].copy(), self.states[i, : k + 1].copy(),
                             self.speed[i, :k].copy(), self.v_max[i, :k].copy(), self.b[i, :k].copy(),
                             self.ladder[i, :k].astype(int), np.full(k, np.nan), self.intervention[i, :k].copy(),
                             info["tasks"][i], self.mode, self.intervened[i, :k].copy(), self.cost[i, :k].copy(),
                             self.stalled[i, :k].copy(),
                             None if self.user is None else {key: value[i, : k + 1 if key == "positions" else k].copy()
                                                             for key, value in self.user.items()})


def run_batched(venv, policy: BatchPolicy, seeds, recorder=None) -> Iterator:
    """Run the episodes of ``seeds`` on the sub-envs of ``venv`` (a
    :class:`~stlcbf_gym.envs.vector.StationVectorEnv`) and yield each one's result as it ends.

    Each sub-env starts on the next seed of the list and, when its episode ends, takes the
    next one still waiting (through ``venv.episode_seeds``, which this sets); a sub-env
    with none left runs on idle until the last episode ends. Sub-env ``i`` on seed ``s``
    is ``StationEnv.reset(seed=s)`` stepped on its own, so the results do not depend on
    ``N`` or the order of the seeds (to rounding, 1e-9 of the trajectories).

    Args:
        policy: a :class:`BatchPolicy`. recorder: ``start(index)``, ``step(info)`` and
            ``finish(i, seed, info) -> result`` (default :class:`EpisodeRecorder`: the
            results are :class:`EpisodeRecord`).
    Yields:
        ``(seed, result)`` in the order the episodes end.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        return
    n = venv.num_envs
    recorder = EpisodeRecorder(venv) if recorder is None else recorder
    waiting = iter(seeds)
    running = np.full(n, -1, dtype=np.int64)  # the seed each sub-env runs, -1: idle

    def next_seed(i: int, k: int) -> int:
        running[i] = next(waiting, -1)
        return int(running[i]) if running[i] >= 0 else seeds[0]  # an idle sub-env reruns a seed unrecorded

    venv.episode_seeds = next_seed
    all_envs = np.arange(n)
    obs, _ = venv.reset()
    recorder.start(all_envs)
    policy.reset(all_envs, running.copy())
    while (running >= 0).any():
        before = running.copy()
        obs, _, terminated, truncated, info = venv.step(policy(obs))
        recorder.step(info)
        ended = np.flatnonzero(terminated | truncated)
        for i in ended.tolist():
            if before[i] >= 0:
                yield int(before[i]), recorder.finish(i, int(before[i]), info)
        if ended.size:
            recorder.start(ended)
            policy.reset(ended, np.where(running[ended] >= 0, running[ended], seeds[0]))


def episode_metrics(record: EpisodeRecord, env: StationEnv) -> dict:
    """Score one episode from its trajectory (see the module docstring). JSON-ready."""
    sc, world, robot = env.scenario, env.world, env.robot
    p = record.states[:, :2]
    rho = monitor.robustness(sc.stl, record.times, p, env.places)
    activations = {row["name"]: row.get("activated_at") for row in record.tasks}
    tasks = [task_report(entry, record.times, p, env.places, activations.get(entry.name))
             for entry in env.mission.entries]
    total = total_time(tasks)
    clearance, people = np.inf, np.inf
    for t, q in zip(record.times, p):
        if world.n_obstacles:
            pos, _, radii = world.obstacles(t)
            gaps = disc_gaps(q, pos, radii, robot.body_radius)
            clearance = min(clearance, float(np.min(gaps)))
            if world.n_moving:
                people = min(people, float(np.min(gaps[world.n_static:])))
    limit_here = np.array([world.speed_limit(q, t) for t, q in zip(record.times, p)])
    step_limit = np.minimum(limit_here[:-1], limit_here[1:])
    speed_ratio = record.speed / step_limit
    finite_b = record.b[np.isfinite(record.b)]
    ladder_counts = {str(k): int(np.sum(record.ladder == k)) for k in range(4)}
    rungs = np.nonzero(record.ladder >= 1)[0]
    ft = record.filter_time[np.isfinite(record.filter_time)]
    intervened = record.intervened if record.intervened is not None else record.intervention > 0.0
    stalls = np.flatnonzero(record.stalled) if record.stalled is not None else np.zeros(0, dtype=int)
    metrics = {
        "seed": record.seed, "robustness": float(rho) if np.isfinite(rho) else None, "satisfied": bool(rho > 0),
        "tasks": tasks, "total_time": total, "duration_s": float(record.times[-1]),
        "collision": bool(clearance < 0.0), "min_clearance": float(clearance) if np.isfinite(clearance) else None,
        "speed_violation": bool(np.any(speed_ratio > 1.0 + 1e-9)),
        "max_speed_ratio": float(np.max(speed_ratio)) if len(speed_ratio) else 0.0,
        "min_barrier": float(np.min(finite_b)) if len(finite_b) else None,
        "ladder_counts": ladder_counts,
        "first_fallback_at": float(record.times[rungs[0]]) if len(rungs) else None,
        "stalled": bool(len(stalls)), "stalled_at": float(record.times[stalls[0]]) if len(stalls) else None,
        "mean_intervention_norm": float(np.mean(record.intervention)) if len(record.intervention) else 0.0,
        "steps": int(len(record.speed)),
        "intervention_fraction": float(np.mean(intervened)) if len(intervened) else 0.0,
        "mean_jerk": mean_jerk(p, env.dt),
        "min_distance_to_people": float(people) if np.isfinite(people) else None,
        "filter_time_us": {"median": float(np.median(ft) * 1e6) if len(ft) else None,
                           "p99": float(np.percentile(ft, 99) * 1e6) if len(ft) else None},
    }
    if record.user is not None:  # the guided user: view, band, safety (stlcbf_gym.user_evaluation)
        u = record.user
        metrics["user"] = user_metrics(sc.user, record.times, p, u["positions"], u["in_view"], record.ladder,
                                       u["collision"], u["hesitating"], u["rows_violated"], env.dt)
        metrics["collision"] = metrics["collision"] or metrics["user"]["user_collision"]
        metrics["failure_reason"] = failure_reason(metrics["satisfied"], metrics["collision"], metrics["user"], tasks)
    return metrics


def task_report(entry: Entry, times: np.ndarray, positions: np.ndarray, places: dict,
                activated_at: float | None) -> dict:
    """The report of one temporal task computed by the monitor from the trajectory.

    times (N,) s, positions (N, 2) m; ``activated_at`` (s, or None if it never was) comes
    from the mission's switching rule. Layout and meaning as in :func:`task_row`.
    """
    task = entry.formula
    rho = monitor.robustness(task, times, positions, places)
    met, left_held = None, False
    if entry.kind != "G" and activated_at is not None:
        met = monitor.satisfaction_time(task, times, positions, places, after=activated_at)
    if entry.kind == "U":
        until = task.b if met is None else met
        left_held = monitor.robustness(Always(0.0, until, task.left), times, positions, places) > 0.0
    return task_row(entry, rho, activated_at, met, left_held)


def mean_jerk(positions: np.ndarray, dt: float) -> float | None:
    """Mean of :func:`stlcbf_gym.metrics.jerk` (m/s^3) over positions (N+1, 2) sampled every
    ``dt`` s; None if N < 3 (no jerk sample)."""
    magnitudes = jerk(positions, dt)
    return float(np.mean(magnitudes)) if magnitudes.size else None


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> list[float] | None:
    """Wilson score interval ``[low, high]`` of a rate (None when ``trials`` is 0).

    Raises:
        ValueError: ``trials`` < 0, ``successes`` outside ``[0, trials]`` or ``confidence`` outside (0, 1).
    """
    if trials < 0:
        raise ValueError(f"trials must be >= 0, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, trials = {trials}], got {successes}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if trials == 0:
        return None
    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return [float(ci.low), float(ci.high)]


def summarize(episodes: list[dict], scenario: str, controller: str, mode: str | None,
              filter_times: np.ndarray, partial: bool = False, shield: bool | None = None,
              extra: dict | None = None) -> dict:
    """Aggregate per-episode metrics into the summary.json layout (README).

    ``shield`` (None: inferred from ``mode``) and ``extra`` (e.g. the model path, the
    worker count) are stored at the top level. Each ``*_rate`` gets a ``*_ci``: the 95%
    Wilson interval. ``intervention_fraction`` is pooled over all steps of all episodes;
    ``mean_intervention_norm``, ``mean_jerk`` and ``mean_min_distance_to_people`` are
    means over the episodes (of their per-episode values).
    """
    n = len(episodes)
    totals = [e["total_time"] for e in episodes if e["total_time"] is not None]
    barriers = [e["min_barrier"] for e in episodes if e["min_barrier"] is not None]
    ft = filter_times[np.isfinite(filter_times)]
    summary = {
        "scenario": scenario, "controller": controller, "mode": mode, "episodes": n,
        "seeds": [e["seed"] for e in episodes],
        "satisfaction_rate": sum(e["satisfied"] for e in episodes) / n if n else None,
        "collision_rate": sum(e["collision"] for e in episodes) / n if n else None,
        "speed_violation_rate": sum(e["speed_violation"] for e in episodes) / n if n else None,
        "mean_total_time": float(np.mean(totals)) if totals else None,
        "min_barrier": float(min(barriers)) if barriers else None,
        "max_speed_ratio": max((e["max_speed_ratio"] for e in episodes), default=None),
        "min_clearance": min((e["min_clearance"] for e in episodes if e["min_clearance"] is not None), default=None),
        "ladder_counts": {k: sum(e["ladder_counts"][k] for e in episodes) for k in ("0", "1", "2", "3")},
        "stalled_episodes": sum(bool(e.get("stalled")) for e in episodes),
        "filter_time_us": {"median": float(np.median(ft) * 1e6) if len(ft) else None,
                           "p99": float(np.percentile(ft, 99) * 1e6) if len(ft) else None},
        "per_episode": episodes,
    }
    counts = {"satisfaction": sum(e["satisfied"] for e in episodes), "collision": sum(e["collision"] for e in episodes),
              "speed_violation": sum(e["speed_violation"] for e in episodes)}
    steps = sum(e.get("steps", 0) for e in episodes)
    jerks = [e["mean_jerk"] for e in episodes if e.get("mean_jerk") is not None]
    people = [e["min_distance_to_people"] for e in episodes if e.get("min_distance_to_people") is not None]
    summary.update({
        "shield": mode is not None if shield is None else bool(shield),
        **{f"{k}_ci": wilson_interval(v, n) for k, v in counts.items()},
        "mission_time_episodes": len(totals),
        "mean_mission_time": summary["mean_total_time"],
        "intervention_fraction": (sum(e.get("intervention_fraction", 0.0) * e.get("steps", 0) for e in episodes)
                                  / steps) if steps else None,
        "mean_intervention_norm": float(np.mean([e["mean_intervention_norm"] for e in episodes])) if n else None,
        "mean_jerk": float(np.mean(jerks)) if jerks else None,
        "mean_min_distance_to_people": float(np.mean(people)) if people else None,
        "steps": steps,
    })
    if any("user" in e for e in episodes):
        summary["user"] = summarize_user([e for e in episodes if "user" in e])
    if extra:
        summary.update(extra)
    summary["per_episode"] = summary.pop("per_episode")  # keep the long list last
    if partial:
        summary["partial"] = True
    return summary


def format_table_one(metrics: dict, horizon: float) -> str:
    """Table I of the paper for one episode: a column per temporal task, in written order.

    Rows: window, allowed time ``b - a`` (s), activation and satisfaction times and the
    phase duration (``F`` and ``U``; a ``U`` is satisfied when its right side is met), the
    total time last. With ``G`` or ``U`` tasks, two more rows: whether the task held (``G``
    over its window, ``U`` its left side until then) and a ``G``'s minimum robustness (m).
    """
    rows = metrics["tasks"]

    def fmt(v):
        return f"{v:.2f}" if v is not None else "-"

    def line(label, cells, total=""):
        return f"{label:24s}" + "".join(f"{c:>10s}" for c in cells) + f"{total:>10s}"

    def timed(key):
        return [fmt(r.get(key)) if r["kind"] != "G" else "-" for r in rows]

    met = [fmt(r.get("right_met_at" if r["kind"] == "U" else "satisfied_at")) if r["kind"] != "G" else "-"
           for r in rows]
    lines = [line("", [r["name"] for r in rows], "total"),
             line("window [s]", ["[%g,%g]" % tuple(r["window"]) for r in rows]),
             line("STL constraint [s]", [fmt(r["window"][1] - r["window"][0]) for r in rows], fmt(horizon)),
             line("activated at [s]", timed("activated_at")),
             line("satisfied at [s]", met),
             line("actual path duration [s]", timed("duration"), fmt(metrics["total_time"]))]
    if any(r["kind"] != "F" for r in rows):
        held = {"F": lambda r: "-", "G": lambda r: "yes" if r["held"] else "no",
                "U": lambda r: "yes" if r["left_held"] else "no"}
        lines.append(line("held (G; U: left side)", [held[r["kind"]](r) for r in rows]))
        lines.append(line("min robustness [m]", [fmt(r["min_robustness"]) if r["kind"] == "G" else "-" for r in rows]))
    return "\n".join(lines)
