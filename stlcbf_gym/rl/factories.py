"""Env and model constructors for training.

:func:`env_factory` and :func:`make_vec` build picklable env constructors for SB3's
``SubprocVecEnv``/``DummyVecEnv`` (or one batched vector env); the env id
``stlcbf_gym/TrainStation-v0`` with ``wrappers=[ShieldWrapper, RLRewardWrapper]`` works
with ``gymnasium.make_vec`` too. :func:`new_model` is a fresh run's PPO.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor

from ..envs import StationEnv
from ..scenario import Scenario
from ..wrappers import ShieldWrapper
from .config import RewardSpec, TrainConfig
from .wrappers import CompactInfo, RLRewardWrapper, TrainingSeeds, training_seed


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
        from ..envs.vector import StationVectorEnv
        from ..sb3 import SB3VecEnv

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
