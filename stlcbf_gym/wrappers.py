"""ShieldWrapper: puts the CBF-STL safety filter between any policy and the environment."""
from __future__ import annotations

import gymnasium as gym

from .shield import SafetyFilter


class ShieldWrapper(gym.Wrapper):
    """Filter every action through :class:`~stlcbf_gym.shield.SafetyFilter`.

    The policy's action (normalised world twist, see :class:`~stlcbf_gym.envs.StationEnv`)
    becomes ``u_ref`` (wheel speeds); the filter returns ``u_safe``, which is stepped as
    the equivalent normalised action. The filter's diagnostics go to
    ``info["safety_filter"]`` (the info contract in the README). A zero action makes the
    filter the paper's minimum-norm nominal controller.

    Args:
        env: a :class:`~stlcbf_gym.envs.StationEnv`, possibly wrapped.
        mode: ``"adaptive"`` (the paper) or ``"fixed"`` (Lindemann 2018).
        timing: put wall-clock solve times in the info (``False``: zeros, for bit-exact
            reproducible info).
    """

    def __init__(self, env: gym.Env, mode: str = "adaptive", timing: bool = True):
        super().__init__(env)
        base = env.unwrapped
        self.filter = SafetyFilter.from_scenario(base.scenario, mode=mode, world=base.world, timing=timing)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.filter.reset(world=self.env.unwrapped.world)
        return obs, info

    def step(self, action):
        base = self.env.unwrapped
        u_ref = base.action_to_wheels(action)
        u_safe, report = self.filter(base.state, base.time, u_ref)
        obs, reward, terminated, truncated, info = self.env.step(base.wheels_to_action(u_safe))
        info["safety_filter"] = report
        return obs, reward, terminated, truncated, info
