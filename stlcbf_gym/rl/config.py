"""The training config's schema (``configs/ppo.yaml``) and its loader.

Every field is validated by pydantic; :func:`load_train_config` turns a validation
failure into a :class:`ConfigError` that names the field and the allowed range.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..barrier import MODES
from ..config_files import format_validation_errors, read_yaml_mapping
from ..evaluation import HELD_OUT_SEEDS
from ..names import NAME_RULE, is_safe_name
from ..scenario import ScenarioError, load_scenario

MAX_PROCESS_ENVS = 64  # n_envs of the subproc/dummy vec envs (one env object, or process, each)
MAX_VECTOR_ENVS = 8192  # n_envs of the batched vector env
RUN_NAME_RULE = f"must name a folder inside the runs folder: {NAME_RULE}"


class ConfigError(ValueError):
    """A training config is invalid; the message names the field and what is allowed."""


class StrictModel(BaseModel):
    """A frozen pydantic model that refuses unknown fields (a typo in a config is an error)
    and NaN or infinite numbers ("Input should be a finite number"), as the scenario does."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


NonNegative = Annotated[float, Field(ge=0)]


class RewardSpec(StrictModel):
    """Weights of the RL reward terms (module docstring). All >= 0."""

    holding: NonNegative = 1.0        # per m of progress toward the next goal while holding
    time: NonNegative = 0.2           # per s with an active task
    intervention: NonNegative = 1.0   # per (m/s of rim speed) s
    jerk: NonNegative = 5e-4          # per (m/s^3) s
    comfort: NonNegative = 1.0        # per s, summed over people
    comfort_distance: Annotated[float, Field(gt=0)] = 1.0  # m beyond the hard margin
    user: NonNegative = 1.0           # per s, the guided user's discomfort (view angle, distance)
    cost: NonNegative = 1.0           # per cost step, on top of the env's -1


class NormalizeSpec(StrictModel):
    """VecNormalize: running mean/std of observations (and of returns for the reward)."""

    obs: bool = True
    reward: bool = True
    clip_obs: Annotated[float, Field(gt=0)] = 10.0


class PPOSpec(StrictModel):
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


class TrainConfig(StrictModel):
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
    mode: Literal[MODES] = MODES[0]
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
        raise ConfigError(f"training config {str(path)!r}:\n" + format_validation_errors(err, TrainConfig)) from None
    scenario_path = Path(config.scenario)
    if not scenario_path.is_absolute():
        scenario_path = (path.parent / scenario_path).resolve()
    try:
        load_scenario(scenario_path)
    except ScenarioError as err:
        raise ConfigError(f"training config {str(path)!r}: field 'scenario': {err}") from None
    return config, scenario_path
