"""Determinism: the same seed gives bit-identical trajectories in one
process, in two separate processes, and inside stable-baselines3's SubprocVecEnv.

The episodes run on the randomised station (obstacles and start drawn from the env's
seeded generator) under the shield, with a fixed action sequence; "trajectory" means
every observation, reward and state, compared as raw bytes (SHA-256).
"""
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.stress import randomised_station

pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")

ROOT = Path(__file__).resolve().parents[1]
STEPS = 300
SEEDS = (3, 4)


def make_env():
    return sg.ShieldWrapper(sg.StationEnv(randomised_station()), timing=False)


def actions(n=STEPS):
    return np.random.default_rng(99).uniform(-1.0, 1.0, size=(n, 3)).astype(np.float32)


def rollout(env, seed):
    obs, _ = env.reset(seed=seed)
    h = hashlib.sha256(obs.tobytes())
    for a in actions():
        obs, reward, terminated, truncated, info = env.step(a)
        h.update(obs.tobytes())
        h.update(np.float64(reward).tobytes())
        h.update(env.unwrapped.state.tobytes())
        h.update(info["safety_filter"]["u_safe"].tobytes())
        assert not (terminated or truncated)
    return h.hexdigest()


def test_same_seed_same_process_bit_identical():
    env = make_env()
    first = rollout(env, SEEDS[0])
    rollout(env, SEEDS[1])  # another episode in between must not leak into the next
    assert rollout(env, SEEDS[0]) == first
    assert rollout(make_env(), SEEDS[0]) == first  # a fresh env agrees too
    assert rollout(make_env(), SEEDS[1]) != first  # and the hash does see the seed


SCRIPT = f"""
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
import test_determinism as t
print(t.rollout(t.make_env(), int(sys.argv[1])))
"""


def test_same_seed_two_processes_bit_identical():
    def run():
        out = subprocess.run([sys.executable, "-c", SCRIPT, str(SEEDS[0])], capture_output=True, text=True,
                             timeout=300, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        return out.stdout.strip().splitlines()[-1]

    a, b = run(), run()
    assert a == b == rollout(make_env(), SEEDS[0])


def test_subproc_vec_env_bit_identical():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = SubprocVecEnv([make_env, make_env])
    try:
        vec.seed(SEEDS[0])  # env i gets seed SEEDS[0] + i on the next reset
        obs = vec.reset()
        hashes = [hashlib.sha256(obs[i].tobytes()) for i in range(2)]
        acts = actions()
        for a in acts:
            obs, rewards, dones, _ = vec.step(np.stack([a, a]))
            assert not dones.any()
            for i in range(2):
                hashes[i].update(obs[i].tobytes())
                hashes[i].update(np.float64(rewards[i]).tobytes())
        states = vec.get_attr("state")
    finally:
        vec.close()
    for i in range(2):
        env = make_env()
        obs, _ = env.reset(seed=SEEDS[0] + i)
        h = hashlib.sha256(obs.tobytes())
        for a in acts:
            obs, reward, *_ = env.step(a)
            h.update(obs.tobytes())
            h.update(np.float64(reward).tobytes())
        assert h.hexdigest() == hashes[i].hexdigest()
        assert env.unwrapped.state.tobytes() == np.asarray(states[i]).tobytes()
