"""Benchmark the shield on the train station (``stlcbf-bench``, ``make bench``).

    python benchmarks/bench_shield.py [--config configs/train_station.yaml] [--repeats 5]

The command line is :mod:`stlcbf_gym.cli.bench`.
"""
import sys

from stlcbf_gym.cli.bench import main

if __name__ == "__main__":
    sys.exit(main())
