"""Shielded PPO's env steps per second on the vector env and on today's process path (not a test).

``measure(kind, steps)`` trains a fresh PPO for ``steps`` env steps (rounded up to whole
rollouts) and returns SB3's fps: env steps over the wall time of ``learn()`` (rollouts,
VecNormalize and gradient updates together; the envs are built before the clock starts).

* ``"vector"``: ``configs/ppo_vector.yaml``: one StationVectorEnv of 64 robots, 32 steps each
  per rollout;
* ``"subproc"``: ``configs/ppo.yaml``: SB3's SubprocVecEnv of 2 single envs, 1024 steps each.

Both have the same reward, normalisation and PPO hyper-parameters and the same rollout of
2048 steps (so the same number of gradient steps per env step), torch on one thread as in
``agents/train_ppo.py``.

    python benchmarks/ppo_fps.py [--steps 20480]
"""
from __future__ import annotations

import argparse
import json
import time

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.rl import load_train_config, make_vec, new_model

CONFIGS = {"vector": CONFIG_DIR / "ppo_vector.yaml", "subproc": CONFIG_DIR / "ppo.yaml"}


def measure(kind: str, steps: int) -> float:
    """SB3 PPO's fps (env steps/s) under the shield for ``kind`` in :data:`CONFIGS`."""
    import torch

    if kind not in CONFIGS:
        raise ValueError(f"kind must be one of {sorted(CONFIGS)}, got {kind!r}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    torch.set_num_threads(1)
    config, scenario = load_train_config(CONFIGS[kind], total_timesteps=steps)
    venv, model = new_model(config, make_vec(config, scenario))
    try:
        tic = time.perf_counter()
        model.learn(total_timesteps=steps)
        return model.num_timesteps / (time.perf_counter() - tic)
    finally:
        venv.close()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_480, help="env steps per measurement (>= 1)")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    result = {f"ppo_fps_{kind}": measure(kind, args.steps) for kind in CONFIGS}
    for key, value in result.items():
        print(f"{key:18s} {value:10.0f} env steps/s")
    print(f"{'ratio':18s} {result['ppo_fps_vector'] / result['ppo_fps_subproc']:10.2f}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
