"""The vector env and ``ShieldWrapper(StationEnv)`` with ``solver: exact`` solved each
step's QPs with two solvers (the batch's compiled kernels from warm starts, the single
filter's array code from a cold start): each step agreed to ~1e-11, but the closed loop
amplified that where a layout has a tie that rounding breaks, and an independent review's
robot on the straight line to the goal behind an obstacle (left or right round it)
parted by 1.7 m, with steps on other rungs and another robustness. The single filter now
climbs the batch's compiled rungs with N = 1: the two take the same numbers, so the whole
episodes agree bit for bit, on that tie and under random references, in both modes,
the solver's iteration counts included."""
import warnings

import numpy as np
import pytest

from stlcbf_gym import ShieldWrapper, StationEnv
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.policies import make_policy
from stlcbf_gym.scenario import ScenarioWarning

TIE = {  # an obstacle on the straight line from start to goal, a 5-gon speed set, a stay-away task
    "name": "tie", "dt": 0.05, "horizon": 25.0,
    "map": {"x": [0.0, 20.0], "y": [0.0, 10.0]},
    "robot": {"start_place": "start"},
    "places": {"start": [2.0, 5.0], "goal": [12.0, 5.0], "b": [15.0, 8.0]},
    "formula": "F[0,15](dist(goal) <= 0.2) & G[0,25](dist(b) >= 1.0)",
    "zones": {"default_limit": 1.5},
    "obstacles": {"static": [{"center": [7.0, 5.0], "radius": 0.6}]},
    "filter": {"solver": "exact", "polygon_sides": 5},
}


# the last case has a rung-1 step that takes u_ref: its iterations (0) are not rung 0's
@pytest.mark.parametrize("shield,policy,n,seed", [("adaptive", None, 3, 11), ("fixed", None, 3, 11),
                                                  ("adaptive", "random", 3, 11), ("adaptive", "random", 4, 0)])
def test_whole_episodes_agree_bit_for_bit(shield, policy, n, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioWarning)
        venv = StationVectorEnv(n, TIE, shield=shield)
        envs = [ShieldWrapper(StationEnv(TIE), mode=shield) for _ in range(n)]
    venv.reset(seed=seed)
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    policies = [make_policy(policy, env, seed + i) if policy else None for i, env in enumerate(envs)]
    done, steps, rungs = [False] * n, 0, set()
    while not all(done):
        actions = np.array([p(o) if p else np.zeros(3) for p, o in zip(policies, obs)])
        info_v = venv.step(actions)[4]["safety_filter"]
        for i, env in enumerate(envs):
            if done[i]:
                continue
            obs[i], _, terminated, truncated, info = env.step(actions[i])
            report = info["safety_filter"]
            np.testing.assert_array_equal(info_v["u_safe"][i], report["u_safe"])
            assert info_v["ladder"][i] == report["ladder"] and info_v["stl_slack"][i] == report["stl_slack"]
            assert info_v["solver_iterations"][i] == report["solver_iterations"]
            rungs.add(report["ladder"])
            if terminated or truncated:
                done[i] = True
            else:
                np.testing.assert_array_equal(venv.state[i], env.unwrapped.state)
            steps += 1
    assert steps > 1000 and rungs >= {0, 2}  # whole episodes, through the tie's relaxed rung
