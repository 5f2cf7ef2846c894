"""Parameter sweeps on Ray Tune: the filter's parameters, dt and PPO against mission time.

A sweep (``configs/sweep.yaml``, :class:`SweepConfig`) names a scenario, a controller, the
evaluation episodes of every trial, and a search space written as data::

    search:
      filter.P_i: {grid: [0.8, 0.9]}          # every value, crossed with the other grids
      filter.b0: {uniform: [0.2, 0.8]}        # one draw per sample (samples: below)
      dt: {choice: [0.01, 0.02]}
      ppo.learning_rate: {loguniform: [1.0e-4, 1.0e-3]}   # controller: ppo only
      seed: {grid: [0, 1, 2]}                             # PPO's seed

Keys: ``filter.<field>`` for ``P_i``, ``P_r``, ``b0``, ``eta``, ``k_alpha`` (the
scenario's :class:`~stlcbf_gym.scenario.FilterSpec`), ``dt`` (s), and with
``controller: ppo`` also ``seed``, ``total_timesteps`` and ``ppo.<field>`` of the training
config's :class:`~stlcbf_gym.rl.config.PPOSpec`. Every grid or choice value and both ends
of a range are validated against the scenario and the training config before anything
runs, so a bad value is one error naming the key. Each value is checked with the other
keys at the files' values: a rule that ties two swept keys together (PPO's
``batch_size <= n_steps``) is checked when the trial builds its config, and a trial that
fails stops the sweep with its error (resumable once fixed).

Each trial (:func:`run_trial`, one CPU) builds the scenario with its parameters, trains a
PPO model first for ``controller: ppo`` (the training config's settings, one in-process
env), then runs the episodes ``seed_start .. seed_start + episodes - 1`` under the shield
(the scenario's solver) and scores them as ``agents/evaluate.py`` does
(:func:`~stlcbf_gym.evaluation.episode_metrics`, :func:`~stlcbf_gym.evaluation.summarize`).
Its metrics: ``satisfaction_rate`` (with its 95% Wilson interval), ``mean_mission_time``
(s, over the episodes that met every task), ``intervention_fraction`` (share of steps the
shield changed the action), ``rung1_share`` .. ``rung3_share`` (share of steps on each
fallback rung), ``collision_rate``.

Checkpoints: every ``checkpoint_every`` episodes a trial reports to Tune with a
checkpoint of its finished episodes (and its trained model), written atomically
(:mod:`stlcbf_gym.atomic`). Running the same sweep into the same folder again resumes it:
finished trials are kept, unfinished ones continue from their last checkpoint; a sweep
with other settings is refused there (``sweep.json`` records the settings).

Outputs in the sweep's folder: ``results.csv``, ``results.md`` (one row per trial, sorted
by its parameters) and ``mission_time_vs_satisfaction.png``; Tune's own state in ``tune/``.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .atomic import atomic_write, write_json
from .barrier import MODES
from .config_files import format_validation_errors
from .evaluation import HELD_OUT_SEEDS
from .names import NAME_RULE, is_safe_name
from .scenario import Scenario, ScenarioError

FILTER_KEYS = ("P_i", "P_r", "b0", "eta", "k_alpha")
PPO_TOP_KEYS = ("seed", "total_timesteps")
METRICS = ("satisfaction_rate", "mean_mission_time", "intervention_fraction", "rung1_share", "rung2_share",
           "rung3_share", "collision_rate")
EPISODES_FILE = "episodes.json"  # a checkpoint's finished episodes
SETTINGS_FILE = "sweep.json"  # the settings that started a sweep folder: a resume must match them
MODEL_FILE = "model.zip"  # a PPO trial's checkpoint: its trained model (and VecNormalize beside it)


class SweepError(ValueError):
    """A sweep config that cannot run; the message names the file and the key."""


class Distribution(BaseModel):
    """One parameter's values: exactly one of ``grid`` (every value), ``choice`` (one drawn
    per sample), ``uniform`` or ``loguniform`` (``[low, high]``, one drawn per sample)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    grid: list[float] | None = Field(default=None, min_length=1)
    choice: list[float] | None = Field(default=None, min_length=1)
    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None

    @model_validator(mode="after")
    def _one_kind(self):
        given = [k for k in ("grid", "choice", "uniform", "loguniform") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of grid, choice, uniform, loguniform (got {given or 'none'})")
        for kind in ("uniform", "loguniform"):
            span = getattr(self, kind)
            if span is not None and not (math.isfinite(span[0]) and math.isfinite(span[1]) and span[0] < span[1]):
                raise ValueError(f"{kind} must be [low, high] with finite low < high, got {list(span)}")
        if self.loguniform is not None and self.loguniform[0] <= 0:
            raise ValueError(f"loguniform needs low > 0, got {list(self.loguniform)}")
        return self

    def values_to_check(self) -> list[float]:
        """The values a trial may take at the edges: every listed one, or a range's two ends."""
        return list(self.grid or self.choice or self.uniform or self.loguniform)

    def to_tune(self):
        from ray import tune

        if self.grid is not None:
            return tune.grid_search(list(self.grid))
        if self.choice is not None:
            return tune.choice(list(self.choice))
        if self.uniform is not None:
            return tune.uniform(*self.uniform)
        return tune.loguniform(*self.loguniform)


class SweepConfig(BaseModel):
    """A sweep (module docstring). Relative paths are relative to the config file.

    Attributes:
        name: the sweep's folder name under ``--out``'s parent conventions (a safe name).
        scenario: scenario YAML. controller: ``nominal`` (the paper's minimum-norm
        controller: the filter on a zero reference) or ``ppo`` (trained per trial from
        ``ppo_config``). mode: the shield's barrier mode. episodes: evaluation episodes per
        trial (>= 1). seed_start: the first evaluation seed. samples: Tune's
        ``num_samples`` (each grid point is run this many times, ranges drawn afresh).
        checkpoint_every: episodes between a trial's checkpoints. search: key -> values.
        ppo_config: a training config (``configs/ppo.yaml``), for ``controller: ppo``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    scenario: str
    controller: Literal["nominal", "ppo"] = "nominal"
    mode: Literal[MODES] = MODES[0]
    episodes: Annotated[int, Field(ge=1, le=1_000_000)] = 20
    seed_start: Annotated[int, Field(ge=0)] = HELD_OUT_SEEDS[0]
    samples: Annotated[int, Field(ge=1, le=10_000)] = 1
    checkpoint_every: Annotated[int, Field(ge=1)] = 10
    search: dict[str, Distribution] = Field(min_length=1)
    ppo_config: str | None = None

    @model_validator(mode="after")
    def _checks(self):
        if not is_safe_name(self.name):
            raise ValueError(f"field 'name' = {self.name!r}: {NAME_RULE}")
        allowed = {f"filter.{k}" for k in FILTER_KEYS} | {"dt"}
        if self.controller == "ppo":
            if self.ppo_config is None:
                raise ValueError("controller 'ppo' needs field 'ppo_config' (a training config, e.g. ppo.yaml)")
            from .rl.config import PPOSpec

            allowed |= set(PPO_TOP_KEYS) | {f"ppo.{k}" for k in PPOSpec.model_fields}
        unknown = sorted(set(self.search) - allowed)
        if unknown:
            raise ValueError(f"field 'search': unknown key(s) {unknown} for controller {self.controller!r}; "
                             f"allowed: {sorted(allowed)}")
        return self


def load_sweep(path: str | Path) -> tuple[SweepConfig, dict]:
    """Read and validate a sweep config; return it and the plain settings a trial needs
    (absolute paths; JSON-ready). Every value of the search space is checked against the
    scenario and the training config. Raises :class:`SweepError`."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise SweepError(f"sweep config {str(path)!r}: cannot read it: {err}") from None
    if not isinstance(data, dict):
        raise SweepError(f"sweep config {str(path)!r}: expected a mapping at the top level")
    try:
        config = SweepConfig.model_validate(data)
    except ValidationError as err:
        raise SweepError(f"sweep config {str(path)!r}:\n" + format_validation_errors(err, SweepConfig)) from None
    settings = config.model_dump(mode="json")
    settings["scenario"] = str((path.parent / config.scenario).resolve())
    if config.ppo_config is not None:
        settings["ppo_config"] = str((path.parent / config.ppo_config).resolve())
    for key, dist in config.search.items():
        for value in dist.values_to_check():
            try:
                build_scenario(settings, {key: value})
                if config.controller == "ppo":
                    train_config(settings, {key: value})
            except (ScenarioError, ValueError) as err:
                raise SweepError(f"sweep config {str(path)!r}: field 'search.{key}' value {value!r}: {err}") from None
    return config, settings


def build_scenario(settings: dict, params: dict) -> Scenario:
    """The sweep's scenario with a trial's ``filter.*`` and ``dt`` parameters."""
    source = Path(settings["scenario"])
    data = yaml.safe_load(source.read_text())
    for key, value in params.items():
        if key == "dt":
            data["dt"] = float(value)
        elif key.startswith("filter."):
            data.setdefault("filter", {})[key.split(".", 1)[1]] = float(value)
    return Scenario.from_dict(data, source=str(source))


def train_config(settings: dict, params: dict):
    """A PPO trial's training config: ``ppo_config`` with the trial's ``seed``,
    ``total_timesteps`` and ``ppo.*`` parameters, on one in-process env."""
    from .rl.config import PPOSpec, load_train_config

    config, _ = load_train_config(settings["ppo_config"])
    ppo = dict(config.ppo.model_dump())
    top = {"n_envs": 1, "vec_env": "dummy"}
    for key, value in params.items():
        if key.startswith("ppo."):
            field = key.split(".", 1)[1]
            ppo[field] = int(value) if PPOSpec.model_fields[field].annotation is int else value
        elif key in PPO_TOP_KEYS:
            top[key] = int(value)
    data = {**config.model_dump(), **top, "ppo": ppo, "scenario": settings["scenario"]}
    try:
        return type(config).model_validate(data)
    except ValidationError as err:
        raise ValueError(format_validation_errors(err)) from None


def _train(settings: dict, params: dict, scenario: Scenario, folder: Path):
    """Train a trial's PPO model; save it (atomically) in ``folder``; a policy obs -> action."""
    from .rl.checkpoints import save_model, save_vecnormalize, vecnormalize_path
    from .rl.factories import make_vec, new_model

    config = train_config(settings, params)
    vecnorm, model = new_model(config, make_vec(config, scenario))
    model.learn(total_timesteps=config.total_timesteps)
    save_model(model, folder / MODEL_FILE)
    save_vecnormalize(vecnorm, vecnormalize_path(folder / MODEL_FILE))
    vecnorm.close()
    return _ppo_policy(folder, scenario)


def _ppo_policy(folder: Path, scenario: Scenario):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from .envs import StationEnv
    from .rl.checkpoints import vecnormalize_path

    model = PPO.load(folder / MODEL_FILE, device="cpu")
    norm = VecNormalize.load(str(vecnormalize_path(folder / MODEL_FILE)), DummyVecEnv([lambda: StationEnv(scenario)]))
    norm.training, norm.norm_reward = False, False
    return lambda obs: model.predict(norm.normalize_obs(obs), deterministic=True)[0]


def trial_metrics(episodes: list[dict], scenario: Scenario, controller: str, mode: str) -> dict:
    """A trial's metrics (module docstring) from its episodes' :func:`episode_metrics`."""
    from .evaluation import summarize

    summary = summarize(episodes, scenario.name, controller, mode, np.zeros(0))
    steps = summary["steps"]
    out = {key: summary[key] for key in ("satisfaction_rate", "satisfaction_ci", "mean_mission_time",
                                         "intervention_fraction", "collision_rate", "episodes")}
    out.update({f"rung{k}_share": summary["ladder_counts"][str(k)] / steps if steps else None for k in (1, 2, 3)})
    return out


def run_trial(params: dict, settings: dict) -> None:
    """One Tune trial: train (PPO), run the episodes, report metrics with checkpoints."""
    import tempfile

    from ray import tune

    from .envs import StationEnv
    from .evaluation import episode_metrics, run_episode
    from .wrappers import ShieldWrapper

    scenario = build_scenario(settings, params)
    env = ShieldWrapper(StationEnv(scenario), mode=settings["mode"])
    episodes: list[dict] = []
    policy = None
    with tempfile.TemporaryDirectory() as scratch:
        previous = tune.get_checkpoint()
        if previous is not None:
            with previous.as_directory() as folder:
                episodes = json.loads((Path(folder) / EPISODES_FILE).read_text())["episodes"]
                if settings["controller"] == "ppo":
                    for name in Path(folder).iterdir():  # the model travels on in every checkpoint
                        if name.name != EPISODES_FILE:
                            (Path(scratch) / name.name).write_bytes(name.read_bytes())
                    policy = _ppo_policy(Path(scratch), scenario)
        if settings["controller"] == "ppo" and policy is None:
            policy = _train(settings, params, scenario, Path(scratch))
        zero = np.zeros(3, dtype=np.float32)
        action = policy if policy is not None else (lambda obs: zero)
        seeds = range(settings["seed_start"], settings["seed_start"] + settings["episodes"])
        for seed in seeds[len(episodes):]:
            episodes.append(episode_metrics(run_episode(env, action, seed), env.unwrapped))
            if len(episodes) % settings["checkpoint_every"] == 0 or len(episodes) == len(seeds):
                write_json({"episodes": episodes}, Path(scratch) / EPISODES_FILE)
                tune.report(trial_metrics(episodes, scenario, settings["controller"], settings["mode"]),
                            checkpoint=tune.Checkpoint.from_directory(scratch))


def run_sweep(config_path: str | Path, out: str | Path, workers: int = 2, address: str | None = None) -> list[dict]:
    """Run (or resume) the sweep of ``config_path`` into ``out``; write the table and plot;
    return the rows (parameters, then metrics), sorted by parameters.

    ``address``: the Ray cluster to join (None: start Ray here with ``workers`` CPUs).
    At most ``workers`` trials run at once. Raises ``KeyboardInterrupt`` (after Tune has
    saved its state) when a trial did not finish, e.g. on Ctrl-C: nothing is written then,
    and the same call resumes.
    """
    from ray import tune

    from .backends.ray import connect

    config, settings = load_sweep(config_path)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    started = out / SETTINGS_FILE
    if started.exists() and json.loads(started.read_text()) != settings:
        raise SweepError(f"--out {out} holds a sweep started with other settings ({started}); resume it with "
                         f"those, or choose another folder")
    write_json(settings, started)
    connect(address, workers)
    trainable = tune.with_resources(tune.with_parameters(run_trial, settings=settings), {"cpu": 1})
    state = out / "tune" / config.name
    if tune.Tuner.can_restore(str(state)):
        tuner = tune.Tuner.restore(str(state), trainable, resume_unfinished=True, resume_errored=True)
    else:
        tuner = tune.Tuner(trainable, param_space={k: d.to_tune() for k, d in config.search.items()},
                           tune_config=tune.TuneConfig(num_samples=config.samples, max_concurrent_trials=workers),
                           run_config=tune.RunConfig(name=config.name, storage_path=str(out / "tune"), verbose=0))
    grid = tuner.fit()  # on Ctrl-C Tune stops the trials at their last checkpoint and returns
    rows = []
    for result in grid:
        if result.error is not None:
            raise RuntimeError(f"sweep {config.name}: trial {result.path} failed: {result.error}")
        if (result.metrics or {}).get("episodes", 0) < config.episodes:
            raise KeyboardInterrupt(f"sweep {config.name}: trial {result.path} did not finish")
        rows.append({**{k: result.config[k] for k in config.search}, **{k: result.metrics[k] for k in METRICS},
                     "episodes": result.metrics["episodes"]})
    rows.sort(key=lambda r: [r[k] for k in config.search])
    write_tables(rows, out)
    plot_sweep(rows, out / "mission_time_vs_satisfaction.png", title=config.name)
    return rows


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def write_tables(rows: list[dict], out: Path) -> None:
    """``results.csv`` and ``results.md`` in ``out``, one row per trial (atomically)."""
    columns = list(rows[0]) if rows else []
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([[_cell(r[c]) for c in columns] for r in rows])
    markdown = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    markdown += ["| " + " | ".join(_cell(r[c]) or "-" for c in columns) + " |" for r in rows]
    for name, body in (("results.csv", text.getvalue()), ("results.md", "\n".join(markdown) + "\n")):
        atomic_write(out / name, lambda tmp, body=body: Path(tmp).write_text(body))


def plot_sweep(rows: list[dict], path: Path, title: str = "") -> None:
    """Mission time (s) against satisfaction rate, one point per trial (PNG, atomically);
    trials where no episode met every task have no mission time and are left out."""
    from matplotlib.figure import Figure

    from .plotting import save_figure

    fig = Figure(figsize=(6, 4.5), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    shown = [r for r in rows if r["mean_mission_time"] is not None]
    ax.scatter([r["satisfaction_rate"] for r in shown], [r["mean_mission_time"] for r in shown], s=25)
    ax.set_xlabel("satisfaction rate")
    ax.set_ylabel("mean mission time [s]")
    ax.set_xlim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(f"{title}: {len(shown)} of {len(rows)} trials with a mission time")
    save_figure(fig, path)
