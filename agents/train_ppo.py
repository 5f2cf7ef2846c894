"""Train PPO on the station, under the shield or without it (``stlcbf-train``).

    python agents/train_ppo.py --config configs/ppo.yaml [--seed S] [--no-shield] [--resume]

The command line is :mod:`stlcbf_gym.cli.train`.
"""
import sys

from stlcbf_gym.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
