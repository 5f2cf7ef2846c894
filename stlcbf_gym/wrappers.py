"""ShieldWrapper: puts the CBF-STL safety filter between any policy and the environment."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import (HumanRendering, OrderEnforcing, PassiveEnvChecker, RecordEpisodeStatistics,
                                RecordVideo, RenderCollection, TimeLimit)

from .envs import StationEnv
from .shield import SafetyFilter

#: Gymnasium wrappers that override ``step`` but pass the action through unchanged.
ACTION_PRESERVING = (TimeLimit, OrderEnforcing, PassiveEnvChecker, RecordEpisodeStatistics, RecordVideo,
                     HumanRendering, RenderCollection)


def check_action_path(env: gym.Env) -> None:
    """Refuse (``TypeError``) a wrapper chain that may change the action on its way to
    the base env: an ``ActionWrapper``, or any wrapper that overrides ``step`` other
    than an observation or reward wrapper's own and :data:`ACTION_PRESERVING`. A wrapper
    class may declare ``passes_action_unchanged = True`` to be let through."""
    layer = env
    while isinstance(layer, gym.Wrapper):
        cls = type(layer)
        plain = (cls.step is gym.Wrapper.step
                 or (isinstance(layer, gym.ObservationWrapper) and cls.step is gym.ObservationWrapper.step)
                 or (isinstance(layer, gym.RewardWrapper) and cls.step is gym.RewardWrapper.step))
        passes = plain or type(layer) in ACTION_PRESERVING or getattr(cls, "passes_action_unchanged", False)
        if isinstance(layer, gym.ActionWrapper) or not passes:
            raise TypeError(f"ShieldWrapper cannot sit over {cls.__name__}: it may change the action, so the "
                            "filter would judge one input and the robot execute another. Put the ShieldWrapper "
                            "directly on the environment (observation and reward wrappers underneath are fine; "
                            "action wrappers go above the shield)")
        layer = layer.env
    if not isinstance(layer, StationEnv):
        raise TypeError(f"ShieldWrapper needs a StationEnv underneath, got {type(layer).__name__}")


class ShieldWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Filter every action through :class:`~stlcbf_gym.shield.SafetyFilter`.

    The policy's action (normalised world twist, see :class:`~stlcbf_gym.envs.StationEnv`)
    becomes ``u_ref`` (wheel speeds); the filter returns ``u_safe``, which the base env
    executes exactly (:meth:`StationEnv.execute_next`): action -> wheels -> filter ->
    robot, with no conversion back to an action. The action still travels through the
    wrappers underneath, which may only be observation, reward and bookkeeping wrappers
    (:func:`check_action_path`); the base env then refuses any step that does not come
    through this shield, and the wrapper checks that the executed wheel speeds are
    ``u_safe`` (``RuntimeError`` if not). The filter's diagnostics go to
    ``info["safety_filter"]`` (the info contract in the README). A zero action makes the
    filter the paper's minimum-norm nominal controller.

    Args:
        env: a :class:`~stlcbf_gym.envs.StationEnv`, possibly under observation or reward wrappers.
        mode: ``"adaptive"`` (the paper) or ``"fixed"`` (Lindemann 2018).
        timing: put wall-clock solve times in the info; off by default, so that the info
            is deterministic (zeros in its place; Gymnasium's checker compares two infos).
    """

    def __init__(self, env: gym.Env, mode: str = "adaptive", timing: bool = False):
        check_action_path(env)
        gym.utils.RecordConstructorArgs.__init__(self, mode=mode, timing=timing)  # env.spec can rebuild it
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        self.filter = SafetyFilter.from_scenario(base.scenario, mode=mode, world=base.world, timing=timing)
        base.attach_shield(self)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.filter.reset(world=self.env.unwrapped.world)
        return obs, info

    def step(self, action):
        base = self.env.unwrapped
        u_ref = base.action_to_wheels(action)
        u_safe, report = self.filter(base.state, base.time, u_ref)
        base.execute_next(u_safe, self)
        obs, reward, terminated, truncated, info = self.env.step(action)
        if base.last_wheels is not u_safe or not np.array_equal(base.last_wheels, u_safe):
            raise RuntimeError(f"shield fault: the robot executed {base.last_wheels} rad/s, not the filter's "
                               f"u_safe = {u_safe.tolist()} rad/s")
        info["safety_filter"] = report
        return obs, reward, terminated, truncated, info
