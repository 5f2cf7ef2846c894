"""Make the README's animation: the train station under the nominal controller (prints its size).

The paper's episode (``configs/train_station.yaml``, seed 0, the adaptive shield with the zero
action, i.e. the minimum-norm nominal controller: the first run of ``make reproduce``) as a
looping GIF, ``--speedup`` times faster than simulated time (:func:`stlcbf_gym.video.record_gif`).

    python benchmarks/make_gif.py [--out docs/train_station.gif] [--speedup 4] [--fps 10] [--width 480]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from _arguments import at_least, output_file, positive

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv
from stlcbf_gym.video import record_gif

DOCS = Path(__file__).resolve().parent.parent / "docs"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DOCS / "train_station.gif",
                        help="the GIF file, a name ending in .gif (default docs/train_station.gif)")
    parser.add_argument("--speedup", type=float, default=4.0,
                        help="playback speed over simulated time (> 0; default 4)")
    parser.add_argument("--fps", type=float, default=10.0, help="GIF frames per second (> 0; default 10)")
    parser.add_argument("--width", type=int, default=480, help="GIF width, px (>= 1; default 480)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    positive(parser, args, "--speedup", "--fps")
    at_least(parser, args, 1, "--width")
    output_file(parser, "--out", args.out, ".gif", "the animation")
    env = ShieldWrapper(StationEnv(CONFIG_DIR / "train_station.yaml", render_mode="rgb_array"), mode="adaptive")
    record = record_gif(env, lambda obs: np.zeros(3, dtype=np.float32), args.out, seed=0, speedup=args.speedup,
                        fps=args.fps, width=args.width, progress=not args.no_progress)
    env.close()
    print(f"{args.out}: {os.path.getsize(args.out) / 1e3:.0f} kB, {record.times[-1]:.2f} s of simulated time "
          f"at {args.speedup:g}x, {args.fps:g} frames/s, {args.width} px wide")


if __name__ == "__main__":
    main()
