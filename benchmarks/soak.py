"""Safety soak: many shielded episodes on the randomised train station (``stlcbf-soak``).

    python benchmarks/soak.py --episodes 10000 --workers 2 --progress --journal results/soak/journal.jsonl

The command line is :mod:`stlcbf_gym.cli.soak`; the soak itself :mod:`stlcbf_gym.stress`.
"""
import sys

from stlcbf_gym.cli.soak import main

if __name__ == "__main__":
    sys.exit(main())
