"""Benchmark ``render()`` on the train station (prints figures; not a test).

The paper's station (``configs/train_station.yaml``) runs under the shield with the zero
action (the minimum-norm nominal controller), so the robot moves and its trail grows as in
a recorded episode. Only the ``render()`` calls are timed, one every ``--stride`` steps
(the video stride, :func:`stlcbf_gym.video.frame_stride`):

* ``first_frame_ms``: the first frame, which imports matplotlib, builds the figure and draws the static map;
* ``ms_per_frame``: the median wall time of the following frames, over ``--repeats`` blocks of
  ``--frames`` frames each (the median of the blocks' medians), with ``p90_ms_per_frame`` beside it;
* ``cpu_ms_per_frame``: the same median of this process's CPU time per frame (on a shared
  machine less disturbed by the other processes than wall time);
* ``frames_per_s``: 1000 / ``ms_per_frame``; ``frame_shape``: (height, width, 3).

The last line is one JSON object with these keys.

    python benchmarks/bench_render.py [--frames 100] [--repeats 3] [--stride 4]
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _arguments import at_least

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv


def render_times(env, frames: int, stride: int) -> tuple[float, np.ndarray, np.ndarray, tuple[int, ...]]:
    """Reset, then time ``render()`` every ``stride`` steps: the first frame's wall time (s),
    the later frames' wall and CPU times (frames,) s, and the frame's shape."""
    env.reset(seed=0)
    tic = time.perf_counter()
    frame = env.render()
    first = time.perf_counter() - tic
    wall, cpu = [], []
    for _ in range(frames):
        for _ in range(stride):
            _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
            if terminated or truncated:
                env.reset(seed=0)
        tic, cpu_tic = time.perf_counter(), time.process_time()
        env.render()
        wall.append(time.perf_counter() - tic)
        cpu.append(time.process_time() - cpu_tic)
    return first, np.array(wall), np.array(cpu), frame.shape


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100, help="timed frames per block (>= 1; default 100)")
    parser.add_argument("--repeats", type=int, default=3, help="timed blocks (>= 1; default 3)")
    parser.add_argument("--stride", type=int, default=4, help="env steps between frames (>= 1; default 4)")
    args = parser.parse_args(argv)
    at_least(parser, args, 1, "--frames", "--repeats", "--stride")
    env = ShieldWrapper(StationEnv(CONFIG_DIR / "train_station.yaml", render_mode="rgb_array"))
    first, medians, p90s, cpu_medians = None, [], [], []
    for _ in range(args.repeats):
        block_first, wall, cpu, shape = render_times(env, args.frames, args.stride)
        first = block_first if first is None else first
        medians.append(np.median(wall))
        p90s.append(np.percentile(wall, 90))
        cpu_medians.append(np.median(cpu))
    env.close()
    ms = 1e3 * float(np.median(medians))
    result = {"first_frame_ms": 1e3 * first, "ms_per_frame": ms, "p90_ms_per_frame": 1e3 * float(np.median(p90s)),
              "cpu_ms_per_frame": 1e3 * float(np.median(cpu_medians)), "frames_per_s": 1e3 / ms,
              "frame_shape": list(shape), "frames": args.frames, "repeats": args.repeats, "stride": args.stride}
    print(f"train station, render_mode='rgb_array', frame {shape[1]}x{shape[0]} px, every {args.stride} steps")
    print(f"first frame      {result['first_frame_ms']:8.1f} ms")
    print(f"later frames     {ms:8.1f} ms/frame (median of {args.repeats} x {args.frames}; "
          f"p90 {result['p90_ms_per_frame']:.1f} ms), {result['frames_per_s']:.0f} frames/s")
    print(f"CPU per frame    {result['cpu_ms_per_frame']:8.1f} ms")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
