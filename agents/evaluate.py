"""Evaluate a controller on a scenario: Table I, summary.json, figures (``stlcbf-evaluate``).

    python agents/evaluate.py --config configs/train_station.yaml --controller nominal

The command line is :mod:`stlcbf_gym.cli.evaluate`.
"""
import sys

from stlcbf_gym.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
