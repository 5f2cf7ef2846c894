"""Sweep the safety filter's parameters, dt and PPO on Ray Tune (``stlcbf-sweep``).

    python agents/sweep.py --config configs/sweep.yaml [--out results/sweep] [--workers 2] [--address ADDR]

The command line is :mod:`stlcbf_gym.cli.sweep`.
"""
import sys

from stlcbf_gym.cli.sweep import main

if __name__ == "__main__":
    sys.exit(main())
