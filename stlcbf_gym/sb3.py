"""A stable-baselines3 ``VecEnv`` over :class:`~stlcbf_gym.envs.vector.StationVectorEnv`.

``PPO("MlpPolicy", SB3VecEnv(venv))`` trains on the batched engine (with
``VecNormalize`` and ``VecMonitor`` on top as usual). SB3's conventions: ``reset()``
returns the observations only, ``step`` returns ``(obs, rewards, dones, infos)`` with
``infos`` a list of N dicts; a finished sub-env's info carries
``"terminal_observation"`` and ``"TimeLimit.truncated"``. Both follow from the vector
env's same-step autoreset. Per sub-env infos hold only what training logs, shaped as
:class:`~stlcbf_gym.rl.CompactInfo` leaves the single env's (``cost``, ``collision``,
``mission_satisfied``, ``safety_filter`` with ``intervened``, ``intervention_norm`` and
``ladder``, ``reward_terms`` where the reward has terms), plus ``tasks`` at an episode's
end: building N dicts is the adapter's main cost.
"""
from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from .envs.vector import StationVectorEnv

#: info keys copied into every sub-env's dict (and of ``safety_filter``).
STEP_KEYS = ("cost", "collision", "mission_satisfied")
FILTER_KEYS = ("intervened", "intervention_norm", "ladder")


class SB3VecEnv(VecEnv):
    """SB3's VecEnv interface over a StationVectorEnv (``venv``)."""

    def __init__(self, venv: StationVectorEnv):
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None
        self.render_mode = venv.render_mode

    def reset(self) -> np.ndarray:
        seeds = [s for s in self._seeds] if any(s is not None for s in self._seeds) else None
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        step = zip(*(info[k].tolist() for k in STEP_KEYS))
        infos = [dict(zip(STEP_KEYS, values)) for values in step]
        if "safety_filter" in info:
            report = info["safety_filter"]
            for sub, values in zip(infos, zip(*(report[k].tolist() for k in FILTER_KEYS))):
                sub["safety_filter"] = dict(zip(FILTER_KEYS, values))
        if "reward_terms" in info:
            terms = info["reward_terms"]
            for sub, values in zip(infos, zip(*(v.tolist() for v in terms.values()))):
                sub["reward_terms"] = dict(zip(terms, values))
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["tasks"] = info["tasks"][i]
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return [self.venv.render()]
