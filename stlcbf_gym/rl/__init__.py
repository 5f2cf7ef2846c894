"""Reinforcement learning under the shield, one module per concern.

* :mod:`.config`: the training config's schema and loader (``configs/ppo.yaml``);
* :mod:`.wrappers`: the RL reward (its formula is documented there), the training seeds
  and a compact info for vec envs;
* :mod:`.factories`: picklable env constructors, the training VecEnv and a fresh PPO;
* :mod:`.callbacks`: per-rollout mission and shield statistics, atomic checkpoints;
* :mod:`.checkpoints`: atomic saves and the ``latest.json`` pointer, read back safely;
* :mod:`.curves`: training curves from the tensorboard logs.

The public names of all of them are importable from here (``from stlcbf_gym.rl import X``).
"""
from .callbacks import AtomicCheckpointCallback, MissionStatsCallback
from .checkpoints import (LATEST, MAX_POINTER_BYTES, CheckpointEntry, CheckpointError, latest_checkpoint,
                          load_checkpoint, save_model, save_vecnormalize, vecnormalize_path)
from .config import (HELD_OUT_SEEDS, MAX_PROCESS_ENVS, MAX_VECTOR_ENVS, RUN_NAME_RULE, ConfigError, NormalizeSpec,
                     PPOSpec, RewardSpec, TrainConfig, load_train_config)
from .curves import plot_training_curves, read_scalars
from .factories import build_env, env_factory, make_vec, new_model
from .wrappers import FILTER_KEYS, INFO_KEYS, CompactInfo, RLRewardWrapper, TrainingSeeds, training_seed

__all__ = [
    "AtomicCheckpointCallback", "CheckpointEntry", "CheckpointError", "CompactInfo", "ConfigError", "FILTER_KEYS",
    "HELD_OUT_SEEDS", "INFO_KEYS", "LATEST", "MAX_POINTER_BYTES", "MAX_PROCESS_ENVS", "MAX_VECTOR_ENVS",
    "MissionStatsCallback", "NormalizeSpec", "PPOSpec", "RLRewardWrapper", "RUN_NAME_RULE", "RewardSpec",
    "TrainConfig", "TrainingSeeds", "build_env", "env_factory", "latest_checkpoint", "load_checkpoint",
    "load_train_config", "make_vec", "new_model", "plot_training_curves", "read_scalars", "save_model",
    "save_vecnormalize", "training_seed", "vecnormalize_path",
]
