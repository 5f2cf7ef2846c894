"""Reinforcement learning under the shield: the RL reward, env factories, callbacks, config.

The RL reward (:class:`RLRewardWrapper`), per step of ``dt`` seconds::

    r = r_env                                   progress (m) + 10 per task met in its window
                                                - 10 if the mission fails - 10 on a collision
                                                - info["cost"]               (StationEnv)
        + holding      * progress toward the next task's goal while waiting for its window (m)
        - time         * dt * [a task is active]             (finish each task sooner)
        - intervention * dt * intervention_norm * R          (R: wheel radius, so m/s of rim speed)
        - jerk         * dt * |j|                            (m/s^3, from the applied motion)
        - comfort      * dt * sum_people max(0, 1 - s / comfort_distance)
        - cost         * info["cost"]                        (collisions, speed violations)

* ``holding``: the env rewards progress only while a task is active; between tasks the
  robot may already head for the next goal (the next formula's window has not opened,
  the previous one is met), which finishes the next phase sooner. With ``holding = 1``
  the total progress reward is the same whenever the robot covers the distance.
* ``intervention_norm`` is ``|u_safe - u_ref|`` from ``info["safety_filter"]``: the policy
  pays for every rad/s the shield has to change, so it learns to propose safe actions.
  Without the shield the term is 0.
* ``j`` is the third finite difference of the robot's positions over ``dt^3`` (the same
  quantity as ``mean_jerk`` in :mod:`stlcbf_gym.evaluation`); 0 for the first 2 steps.
* ``s`` is the gap (m) between the robot's disc and a person's disc beyond the hard
  margin (``obstacle_margin``): inside ``comfort_distance`` of that margin the robot pays,
  linearly more the closer it gets. People are the moving obstacles.
* ``cost`` adds to the env's own ``- info["cost"]`` and ``- 10`` per collision: it matters
  when the shield is off (with it on, the costs are 0).

Penalties are per second (``* dt``), so the weights mean the same at any ``dt``. Every
term is reported in ``info["reward_terms"]`` (the terms as added to the reward).

Factories (:func:`env_factory`, :func:`make_vec`) build picklable env constructors for
SB3's ``SubprocVecEnv``/``DummyVecEnv``; the env id ``stlcbf_gym/TrainStation-v0`` with
``wrappers=[ShieldWrapper, RLRewardWrapper]`` works with ``gymnasium.make_vec``.
:class:`TrainingSeeds` gives every training episode a seed from a documented range that
is disjoint from the evaluation's held-out seeds (:data:`HELD_OUT_SEEDS`).
"""
from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Annotated, Callable, Literal

import gymnasium as gym
import numpy as np
from pydantic import (BaseModel, ConfigDict, Field, StrictInt, StrictStr, ValidationError, field_validator,
                      model_validator)
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.monitor import Monitor

from .atomic import atomic_write, write_json
from .config_files import format_validation_errors, read_yaml_mapping
from .envs import StationEnv
from .mission import total_time
from .names import NAME_RULE, is_safe_name
from .reward import RewardTerms, goal_distance
from .scenario import Scenario, ScenarioError, load_scenario
from .wrappers import ShieldWrapper

HELD_OUT_SEEDS = (100_000, 100_200)  # [low, high): the evaluation's held-out seeds (README)
MAX_PROCESS_ENVS = 64  # n_envs of the subproc/dummy vec envs (one env object, or process, each)
MAX_VECTOR_ENVS = 8192  # n_envs of the batched vector env
LATEST = "latest.json"
RUN_NAME_RULE = f"must name a folder inside the runs folder: {NAME_RULE}"


class ConfigError(ValueError):
    """A training config is invalid; the message names the field and what is allowed."""


# ------------------------------------------------------------------------ config
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


NonNegative = Annotated[float, Field(ge=0)]


class RewardSpec(_Model):
    """Weights of the RL reward terms (module docstring). All >= 0."""

    holding: NonNegative = 1.0        # per m of progress toward the next goal while holding
    time: NonNegative = 0.2           # per s with an active task
    intervention: NonNegative = 1.0   # per (m/s of rim speed) s
    jerk: NonNegative = 5e-4          # per (m/s^3) s
    comfort: NonNegative = 1.0        # per s, summed over people
    comfort_distance: Annotated[float, Field(gt=0)] = 1.0  # m beyond the hard margin
    cost: NonNegative = 1.0           # per cost step, on top of the env's -1


class NormalizeSpec(_Model):
    """VecNormalize: running mean/std of observations (and of returns for the reward)."""

    obs: bool = True
    reward: bool = True
    clip_obs: Annotated[float, Field(gt=0)] = 10.0


class PPOSpec(_Model):
    """stable-baselines3 PPO hyper-parameters (their meaning: SB3's PPO docs)."""

    learning_rate: Annotated[float, Field(gt=0, le=1)] = 3e-4
    n_steps: Annotated[int, Field(ge=8)] = 1024
    batch_size: Annotated[int, Field(ge=2)] = 256
    n_epochs: Annotated[int, Field(ge=1)] = 10
    gamma: Annotated[float, Field(gt=0, le=1)] = 0.99
    gae_lambda: Annotated[float, Field(gt=0, le=1)] = 0.95
    clip_range: Annotated[float, Field(gt=0, le=1)] = 0.2
    ent_coef: NonNegative = 0.0
    vf_coef: Annotated[float, Field(gt=0)] = 0.5
    max_grad_norm: Annotated[float, Field(gt=0)] = 0.5
    net_arch: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1)] = [64, 64]
    log_std_init: Annotated[float, Field(ge=-5, le=2)] = -0.5
    device: Literal["cpu", "auto"] = "cpu"


class TrainConfig(_Model):
    """One training run (``configs/ppo.yaml``). Relative paths are relative to the config file.

    Attributes:
        name: the run folder ``runs/<name>/``. scenario: scenario YAML. shield: train under
        the shield. mode: its barrier mode. seed: the run's seed (PPO, torch, the seed
        sequence). total_timesteps: env steps in all. n_envs: parallel envs (at most
        :data:`MAX_PROCESS_ENVS` for ``subproc``/``dummy``, :data:`MAX_VECTOR_ENVS` for ``vector``).
        vec_env: ``subproc`` (SB3 ``SubprocVecEnv``, one process per env), ``dummy``
        (in-process, one env after the other) or ``vector`` (one batched
        :class:`~stlcbf_gym.envs.vector.StationVectorEnv` stepping all envs as arrays; the
        same episodes, seeds and rewards).
        train_seeds: ``[low, high)`` of the reset seeds, disjoint from the held-out range.
        checkpoint_every: env steps between checkpoints. reward, normalize, ppo: as above.
    """

    name: str
    scenario: str
    shield: bool = True
    mode: Literal["adaptive", "fixed"] = "adaptive"
    seed: Annotated[int, Field(ge=0, lt=2**31)] = 0
    total_timesteps: Annotated[int, Field(ge=1)]
    n_envs: Annotated[int, Field(ge=1, le=MAX_VECTOR_ENVS)] = 2
    vec_env: Literal["subproc", "dummy", "vector"] = "subproc"
    train_seeds: tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]] = (0, HELD_OUT_SEEDS[0])
    checkpoint_every: Annotated[int, Field(ge=1)] = 100_000
    reward: RewardSpec = RewardSpec()
    normalize: NormalizeSpec = NormalizeSpec()
    ppo: PPOSpec = PPOSpec()

    @field_validator("name")
    @classmethod
    def _run_folder_name(cls, name: str) -> str:
        if not is_safe_name(name):
            raise ValueError(RUN_NAME_RULE)
        return name

    @model_validator(mode="after")
    def _checks(self):
        if self.vec_env != "vector" and self.n_envs > MAX_PROCESS_ENVS:
            raise ValueError(f"field 'n_envs' = {self.n_envs} must be <= {MAX_PROCESS_ENVS} with vec_env "
                             f"{self.vec_env!r} (one env object each); vec_env 'vector' allows up to {MAX_VECTOR_ENVS}")
        lo, hi = self.train_seeds
        if not lo < hi:
            raise ValueError(f"field 'train_seeds' = [{lo}, {hi}] must have low < high")
        if lo < HELD_OUT_SEEDS[1] and HELD_OUT_SEEDS[0] < hi:
            raise ValueError(f"field 'train_seeds' = [{lo}, {hi}) overlaps the held-out evaluation seeds "
                             f"[{HELD_OUT_SEEDS[0]}, {HELD_OUT_SEEDS[1]}); choose a disjoint range")
        rollout = self.ppo.n_steps * self.n_envs
        if self.ppo.batch_size > rollout:
            raise ValueError(f"field 'ppo.batch_size' = {self.ppo.batch_size} must be <= ppo.n_steps * n_envs "
                             f"= {rollout} (one rollout)")
        return self


def load_train_config(path: str | Path, **overrides) -> tuple[TrainConfig, Path]:
    """Read and validate a training config; return it and the scenario file's resolved path.

    ``overrides`` (e.g. ``seed=3``, ``shield=False``; None values are ignored) replace
    top-level keys before validation.

    Raises:
        ConfigError: missing file, YAML error, invalid field, or an invalid scenario file.
    """
    data = read_yaml_mapping(path, "training config", ConfigError)
    path = Path(path)
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        config = TrainConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"training config {str(path)!r}:\n" + format_validation_errors(err)) from None
    scenario_path = Path(config.scenario)
    if not scenario_path.is_absolute():
        scenario_path = (path.parent / scenario_path).resolve()
    try:
        load_scenario(scenario_path)
    except ScenarioError as err:
        raise ConfigError(f"training config {str(path)!r}: field 'scenario': {err}") from None
    return config, scenario_path


# ------------------------------------------------------------------------ reward
class RLRewardWrapper(gym.Wrapper):
    """Adds the RL reward terms of the module docstring to the env's reward.

    Put it over a :class:`ShieldWrapper` (for the intervention term) or directly over a
    :class:`StationEnv` (no shield: that term is 0).

    Args:
        env: the (maybe shielded) station env.
        weights: a :class:`RewardSpec` (defaults if None).
    """

    def __init__(self, env: gym.Env, weights: RewardSpec | None = None):
        super().__init__(env)
        self.weights = weights or RewardSpec()
        base = env.unwrapped
        if not isinstance(base, StationEnv):
            raise TypeError(f"RLRewardWrapper needs a StationEnv underneath, got {type(base).__name__}")
        self.terms = RewardTerms(self.weights, 1, base.dt, base.robot.wheel_radius, base.robot.body_radius,
                                 base.scenario.filter.obstacle_margin)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.terms.reset(np.zeros(1, dtype=int), self.env.unwrapped.state[None, :2], goal_distance(obs[None]))
        return obs, info

    def step(self, action):
        base: StationEnv = self.env.unwrapped
        task = base.mission.current
        active = task is not None and task.active
        obs, reward, terminated, truncated, info = self.env.step(action)
        holding = task is not None and not active and base.mission.current is task and not task.active
        sf = info.get("safety_filter")
        pos, _, radii = base.world.obstacles(base.time)
        people = slice(base.world.n_static, None)
        terms = self.terms(np.array([reward]), np.array([info["cost"]]), base.state[None, :2], goal_distance(obs[None]),
                           np.array([active]), np.array([holding]),
                           None if sf is None else np.array([sf["intervention_norm"]]), pos[None, people],
                           radii[None, people])
        info["reward_terms"] = {k: float(v[0]) for k, v in terms.items()}
        return obs, float(sum(info["reward_terms"].values())), terminated, truncated, info


def training_seed(low: int, high: int, n_envs: int, offset: int, rank: int, episode: int) -> int:
    """The reset seed of env ``rank``'s ``episode``-th episode (:class:`TrainingSeeds`):
    ``low + (offset + rank + n_envs * episode) mod (high - low)``. With the first four
    arguments bound (``functools.partial``) it is the vector env's ``episode_seeds``."""
    return low + (offset + rank + n_envs * episode) % (high - low)


class TrainingSeeds(gym.Wrapper):
    """Every reset uses the next seed of a deterministic sequence in ``[low, high)``.

    Env ``rank`` of ``n_envs`` uses ``low + (offset + rank + n_envs * k) mod (high - low)``
    for its k-th episode, so parallel envs never share a seed until the range wraps. A
    seed passed to ``reset`` is replaced (SB3 passes the run's seed, which could be any
    number); the evaluation seeds stay out of training whatever ``--seed`` is.
    """

    def __init__(self, env: gym.Env, low: int, high: int, rank: int = 0, n_envs: int = 1, offset: int = 0):
        super().__init__(env)
        if not 0 <= low < high:
            raise ValueError(f"seed range must satisfy 0 <= low < high, got [{low}, {high})")
        if not 0 <= rank < n_envs:
            raise ValueError(f"rank must lie in [0, n_envs = {n_envs}), got {rank}")
        self.low, self.high, self.rank, self.n_envs, self.offset = low, high, rank, n_envs, offset
        self.episode = 0
        self.last_seed: int | None = None

    def reset(self, *, seed=None, options=None):
        self.last_seed = training_seed(self.low, self.high, self.n_envs, self.offset, self.rank, self.episode)
        self.episode += 1
        obs, info = self.env.reset(seed=self.last_seed, options=options)
        info["seed"] = self.last_seed
        return obs, info


INFO_KEYS = ("time", "cost", "collision", "speed_violation", "mission_satisfied", "mission_failed", "tasks",
             "reward_terms", "seed")
FILTER_KEYS = ("intervened", "intervention_norm", "ladder")


class CompactInfo(gym.Wrapper):
    """Keeps only the info entries that training logs (:data:`INFO_KEYS`, and :data:`FILTER_KEYS`
    of ``info["safety_filter"]``): vec envs copy or pickle every info, every step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        small = {k: info[k] for k in INFO_KEYS if k in info}
        if "safety_filter" in info:
            small["safety_filter"] = {k: info["safety_filter"][k] for k in FILTER_KEYS}
        return obs, reward, terminated, truncated, small


def build_env(scenario: Scenario | str | Path, shield: bool = True, mode: str = "adaptive",
              reward: RewardSpec | None = None, train_seeds: tuple[int, int] | None = None, rank: int = 0,
              n_envs: int = 1, seed_offset: int = 0, monitor: bool = True, compact_info: bool = False) -> gym.Env:
    """StationEnv -> ShieldWrapper (if ``shield``) -> RLRewardWrapper (if ``reward``)
    -> TrainingSeeds (if ``train_seeds``) -> CompactInfo (if ``compact_info``) -> SB3 Monitor
    (if ``monitor``)."""
    env: gym.Env = StationEnv(scenario)
    if shield:
        env = ShieldWrapper(env, mode=mode)
    if reward is not None:
        env = RLRewardWrapper(env, reward)
    if train_seeds is not None:
        env = TrainingSeeds(env, train_seeds[0], train_seeds[1], rank, n_envs, seed_offset)
    if compact_info:
        env = CompactInfo(env)
    if monitor:
        env = Monitor(env, info_keywords=("mission_satisfied",))
    return env


def env_factory(scenario: Scenario | str | Path, **kwargs) -> Callable[[], gym.Env]:
    """A picklable no-argument constructor of :func:`build_env` (for SB3 vec envs)."""
    if isinstance(scenario, Path):
        scenario = str(scenario)
    return functools.partial(build_env, scenario, **kwargs)


def make_vec(config: TrainConfig, scenario: Scenario | str | Path, seed_offset: int = 0):
    """The training VecEnv of a config: ``n_envs`` envs in SB3's SubprocVecEnv or DummyVecEnv
    (each env :func:`build_env`'s chain), or, for ``vec_env: vector``, one
    :class:`~stlcbf_gym.envs.vector.StationVectorEnv` under :class:`~stlcbf_gym.sb3.SB3VecEnv`
    and SB3's ``VecMonitor`` (episode returns, lengths and ``mission_satisfied``, as
    ``Monitor`` logs them). Env ``rank``'s ``k``-th episode has the seed
    ``training_seed(*config.train_seeds, n_envs, seed_offset, rank, k)`` on every path."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if config.vec_env == "vector":
        from .envs.vector import StationVectorEnv
        from .sb3 import SB3VecEnv

        seeds = functools.partial(training_seed, *config.train_seeds, config.n_envs, seed_offset)
        venv = StationVectorEnv(config.n_envs, scenario, shield=config.mode if config.shield else None,
                                reward=config.reward, episode_seeds=seeds)
        return VecMonitor(SB3VecEnv(venv), info_keywords=("mission_satisfied",))
    fns = [env_factory(scenario, shield=config.shield, mode=config.mode, reward=config.reward,
                       train_seeds=tuple(config.train_seeds), rank=i, n_envs=config.n_envs,
                       seed_offset=seed_offset, compact_info=True) for i in range(config.n_envs)]
    if config.vec_env == "subproc":
        return SubprocVecEnv(fns)
    return DummyVecEnv(fns)


# --------------------------------------------------------------------- callbacks
class MissionStatsCallback(BaseCallback):
    """Per rollout, logs to the SB3 logger (tensorboard scalars):

    * ``mission/satisfaction_rate``, ``mission/collision_rate``, ``mission/mean_total_time``
      over the episodes that ended in the rollout (the env's own mission flags), and
      ``mission/episodes``;
    * ``shield/intervention_fraction`` (steps on which the shield changed the action),
      ``shield/mean_intervention_norm`` (rad/s), ``shield/fallback_fraction`` (ladder >= 1);
    * ``safety/cost_rate`` (mean ``info["cost"]`` per step);
    * ``reward/<term>``: the mean per step of each RL reward term.
    """

    def _on_rollout_start(self) -> None:
        self._steps = 0
        self._interventions = self._fallbacks = 0
        self._norm = self._cost = 0.0
        self._episodes = self._satisfied = self._collisions = 0
        self._times: list[float] = []
        self._terms: dict[str, float] = {}

    def _on_training_start(self) -> None:
        self._on_rollout_start()

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            self._steps += 1
            self._cost += info.get("cost", 0.0)
            sf = info.get("safety_filter")
            if sf is not None:
                self._interventions += bool(sf["intervened"])
                self._fallbacks += sf["ladder"] >= 1
                self._norm += sf["intervention_norm"]
            for k, v in info.get("reward_terms", {}).items():
                self._terms[k] = self._terms.get(k, 0.0) + v
            if done:
                self._episodes += 1
                self._satisfied += bool(info.get("mission_satisfied", False))
                self._collisions += bool(info.get("collision", False))
                total = total_time(info["tasks"]) if info.get("tasks") else None
                if total is not None:
                    self._times.append(total)
        return True

    def _on_rollout_end(self) -> None:
        n = max(self._steps, 1)
        log = self.logger.record
        log("shield/intervention_fraction", self._interventions / n)
        log("shield/mean_intervention_norm", self._norm / n)
        log("shield/fallback_fraction", self._fallbacks / n)
        log("safety/cost_rate", self._cost / n)
        log("mission/episodes", self._episodes)
        if self._episodes:
            log("mission/satisfaction_rate", self._satisfied / self._episodes)
            log("mission/collision_rate", self._collisions / self._episodes)
        if self._times:
            log("mission/mean_total_time", float(np.mean(self._times)))
        for k, v in self._terms.items():
            log(f"reward/{k}", v / n)


def save_model(model, path: str | Path) -> None:
    """Save an SB3 model zip atomically."""
    def write(tmp):
        with open(tmp, "wb") as fh:
            model.save(fh)
    atomic_write(path, write)


def save_vecnormalize(vecnorm, path: str | Path) -> None:
    """Save VecNormalize statistics (SB3's pickle) atomically."""
    atomic_write(path, vecnorm.save)


def vecnormalize_path(model_path: str | Path) -> Path:
    """Where the VecNormalize statistics of a model are kept: ``<stem>_vecnormalize.pkl`` beside it."""
    model_path = Path(model_path)
    return model_path.with_name(model_path.stem + "_vecnormalize.pkl")


class AtomicCheckpointCallback(CheckpointCallback):
    """SB3's checkpoint callback, with every file written atomically and a pointer file.

    Every ``save_freq`` calls it writes ``<prefix>_<steps>_steps.zip`` and its
    ``..._vecnormalize.pkl`` (each to a temporary file, then renamed), then rewrites
    ``latest.json`` (atomically) to name them. A crash mid-save leaves at most a stray
    temporary file; ``latest.json`` still names the previous complete checkpoint.
    """

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_now()
        return True

    def save_now(self) -> Path:
        model_path = Path(self._checkpoint_path(extension="zip"))
        save_model(self.model, model_path)
        entry = {"model": model_path.name, "num_timesteps": int(self.model.num_timesteps)}
        vecnorm = self.model.get_vec_normalize_env()
        if vecnorm is not None:
            stats = vecnormalize_path(model_path)
            save_vecnormalize(vecnorm, stats)
            entry["vecnormalize"] = stats.name
        write_json(entry, Path(self.save_path) / LATEST)
        return model_path


class CheckpointError(ValueError):
    """A checkpoint is damaged or names a file outside the run folder; the message names the file."""


MAX_POINTER_BYTES = 65_536  # latest.json is a few dozen bytes; anything larger is not one


class CheckpointEntry(_Model):
    """``latest.json``: the last complete checkpoint, by file names inside its folder.

    Attributes:
        model: the model zip. num_timesteps: env steps done (>= 0). vecnormalize: the
        VecNormalize statistics' pickle (absent if the run has none).
    """

    model: StrictStr
    num_timesteps: Annotated[StrictInt, Field(ge=0)]
    vecnormalize: StrictStr | None = None

    @field_validator("model", "vecnormalize")
    @classmethod
    def _file_in_folder(cls, name: str | None) -> str | None:
        if name is not None and not is_safe_name(name):
            raise ValueError(f"must be a file name inside the checkpoints folder: {NAME_RULE}")
        return name


def _file_inside(path: Path, root: Path, what: str) -> Path:
    """``path`` resolved (symlinks too); CheckpointError unless it is a regular file inside ``root``."""
    resolved, inside = path.resolve(), root.resolve()
    if not resolved.is_relative_to(inside):
        raise CheckpointError(f"{what} {path} resolves to {resolved}, outside the run folder {inside}: "
                              f"only files inside it are read")
    if not resolved.is_file():
        raise CheckpointError(f"{what} {path} is missing or not a regular file")
    return resolved


def latest_checkpoint(folder: str | Path, root: str | Path | None = None) -> dict | None:
    """The checkpoint that ``folder/latest.json`` names, or None if there is no ``latest.json``.

    Returns ``{"model": Path, "num_timesteps": int}`` and ``"vecnormalize": Path`` if the
    run saved statistics, the paths resolved. ``latest.json`` and every file it names must
    resolve (symlinks too) to a regular file inside ``root`` (default ``folder``, e.g. the
    run folder): a hand-edited pointer cannot make ``--resume`` unpickle a file from elsewhere.

    Raises:
        CheckpointError: ``latest.json`` is torn, not a JSON object, has a missing, extra or
        invalid field, or names a file that is missing or outside ``root``.
    """
    folder = Path(folder)
    root = folder if root is None else Path(root)
    pointer = folder / LATEST
    if not (pointer.exists() or pointer.is_symlink()):
        return None
    pointer = _file_inside(pointer, root, "the checkpoint pointer")
    with open(pointer, "rb") as fh:
        raw = fh.read(MAX_POINTER_BYTES + 1)
    if len(raw) > MAX_POINTER_BYTES:
        raise CheckpointError(f"{pointer} is over {MAX_POINTER_BYTES} bytes: not a checkpoint pointer")
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise CheckpointError(f"{pointer} is not valid JSON (torn or edited by hand): {err}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{pointer} must hold a JSON object with the fields 'model', 'num_timesteps' "
                              f"and 'vecnormalize', got a {type(data).__name__}")
    try:
        entry = CheckpointEntry.model_validate(data)
    except ValidationError as err:
        raise CheckpointError(f"{pointer}:\n" + format_validation_errors(err)) from None
    checkpoint = {"model": _file_inside(folder / entry.model, root, f"field 'model' of {pointer}:"),
                  "num_timesteps": entry.num_timesteps}
    if entry.vecnormalize is not None:
        checkpoint["vecnormalize"] = _file_inside(folder / entry.vecnormalize, root,
                                                  f"field 'vecnormalize' of {pointer}:")
    return checkpoint


def new_model(config: TrainConfig, venv):
    """A fresh run's ``(VecNormalize, PPO)`` on ``venv`` (:func:`make_vec`): the config's
    normalisation and PPO hyper-parameters, seeded with ``config.seed``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    n, p = config.normalize, config.ppo
    vecnorm = VecNormalize(venv, norm_obs=n.obs, norm_reward=n.reward, clip_obs=n.clip_obs, gamma=p.gamma)
    model = PPO("MlpPolicy", vecnorm, learning_rate=p.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
                n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
                ent_coef=p.ent_coef, vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm, seed=config.seed,
                device=p.device, verbose=0,
                policy_kwargs={"net_arch": list(p.net_arch), "log_std_init": p.log_std_init})
    return vecnorm, model


def load_checkpoint(checkpoint: dict, venv, device: str = "cpu"):
    """Load a :func:`latest_checkpoint` entry onto ``venv``; return ``(VecNormalize, PPO)``.

    Raises:
        CheckpointError: naming the file, if the statistics are absent, or either file is
        garbage, truncated, of another type or made for other observation/action spaces.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    stats = checkpoint.get("vecnormalize")
    if stats is None:
        raise CheckpointError("the checkpoint has no VecNormalize statistics (field 'vecnormalize' of latest.json)")
    try:
        vecnorm = VecNormalize.load(str(stats), venv)
    except Exception as err:  # noqa: BLE001  a damaged pickle raises any type: name the file
        raise CheckpointError(f"cannot load the VecNormalize statistics {stats}: {type(err).__name__}: {err}") from None
    if not isinstance(vecnorm, VecNormalize):
        raise CheckpointError(f"{stats} holds a {type(vecnorm).__name__}, not VecNormalize statistics")
    try:
        model = PPO.load(checkpoint["model"], env=vecnorm, device=device)
    except Exception as err:  # noqa: BLE001  a corrupt zip raises any type: name the file
        raise CheckpointError(f"cannot load the model {checkpoint['model']}: {type(err).__name__}: {err}") from None
    return vecnorm, model


# ------------------------------------------------------------------------ curves
def read_scalars(logdir: str | Path, tags: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Tensorboard scalars of every event file under ``logdir``: tag -> (steps, values), by step."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list] = {tag: [] for tag in tags}
    for events in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in tags:
            if tag in acc.Tags()["scalars"]:
                out[tag] += [(e.step, e.value) for e in acc.Scalars(tag)]
    result = {}
    for tag, rows in out.items():
        rows = sorted(dict(rows).items())  # a resumed run may repeat a step: keep the last
        result[tag] = (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
    return result


def plot_training_curves(logdir: str | Path, path: str | Path, title: str = "") -> dict:
    """PNG of the intervention fraction, satisfaction rate, mission time and cost per rollout
    (from the tensorboard data). Returns the curves (tag -> (steps, values))."""
    from .plotting import _figure, save_figure

    tags = ["shield/intervention_fraction", "mission/satisfaction_rate", "mission/mean_total_time",
            "safety/cost_rate"]
    curves = read_scalars(logdir, tags)
    fig = _figure(10, 7)
    for i, tag in enumerate(tags):
        ax = fig.add_subplot(2, 2, i + 1)
        steps, values = curves[tag]
        ax.plot(steps, values, color="#1971c2", lw=1.0)
        if len(values) >= 5:
            k = max(len(values) // 20, 1)
            smooth = np.convolve(values, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1:], smooth, color="#e03131", lw=1.5, label=f"mean of {k}")
            ax.legend(fontsize=8)
        ax.set_title(tag, fontsize=9)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    fig.suptitle(title or "training, per rollout")
    fig.subplots_adjust(hspace=0.45, wspace=0.25)
    save_figure(fig, path)
    return curves

