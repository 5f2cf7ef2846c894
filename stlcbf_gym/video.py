"""Videos of episodes that play in simulated time: an mp4 of one episode, and its frames.

An env renders one frame per step (``metadata["render_fps"] = 1/dt``, what Gymnasium's
``RecordVideo`` assumes), which at the paper's dt = 0.01 s is 100 frames/s: more than a
player shows and four times the rendering. :func:`record_video` therefore keeps every
``stride``-th frame (:func:`frame_stride`: the smallest stride with at most
:data:`MAX_FPS` frames/s) and plays them at ``1 / (stride dt)`` frames/s, so the video
lasts as long as the episode: frames at steps 0, stride, 2 stride, ... of an N-step
episode, ``N // stride + 1`` frames, ``N dt`` to ``N dt + stride dt`` seconds.

Writing mp4 needs the ``video`` extra (``pip install "stlcbf_gym[video]"``: imageio-ffmpeg,
which brings its own ffmpeg).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from .atomic import OutputError, atomic_write, check_path
from .evaluation import EpisodeRecord, Policy, run_episode

MAX_FPS = 30.0  # frames/s: at most this many in a video made with the default stride
GIF_COLOURS = 64  # a GIF's palette, taken from its first frame


def frame_stride(dt: float, max_fps: float = MAX_FPS) -> int:
    """The smallest number of env steps of ``dt`` (s) between frames with at most ``max_fps`` frames/s
    (dt = 0.01 s: 4, so 25 frames/s; dt = 0.05 s: 1, so 20 frames/s)."""
    if not dt > 0 or not max_fps > 0:
        raise ValueError(f"dt and max_fps must be > 0, got dt = {dt!r}, max_fps = {max_fps!r}")
    return max(1, math.ceil(1.0 / (dt * max_fps) - 1e-9))


class _FrameTap(gym.Wrapper):
    """Hands ``env.render()`` to ``on_frame`` after the reset and after every ``stride``-th step."""

    def __init__(self, env: gym.Env, stride: int, on_frame: Callable[[np.ndarray], None]):
        super().__init__(env)
        self.stride, self.on_frame = stride, on_frame

    def reset(self, **kwargs):
        result = self.env.reset(**kwargs)
        self.on_frame(self.env.render())
        return result

    def step(self, action):
        result = self.env.step(action)
        if self.env.unwrapped.step_index % self.stride == 0:
            self.on_frame(self.env.render())
        return result


def run_rendered_episode(env: gym.Env, policy: Policy, seed: int, stride: int,
                         on_frame: Callable[[np.ndarray], None], progress: bool = False) -> EpisodeRecord:
    """:func:`~stlcbf_gym.evaluation.run_episode` with a frame (H, W, 3) uint8 handed to
    ``on_frame`` after the reset and after every ``stride``-th step.

    ``env`` is a StationEnv (maybe shielded) made with ``render_mode="rgb_array"``.
    """
    if env.render_mode != "rgb_array":
        raise ValueError(f"a video needs an env made with render_mode='rgb_array', got {env.render_mode!r}")
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ValueError(f"stride must be an integer >= 1 (env steps per frame), got {stride!r}")
    with tqdm(total=env.unwrapped.n_steps, desc="video", unit="step", disable=not progress, leave=False) as bar:
        return run_episode(_FrameTap(env, int(stride), on_frame), policy, seed, on_step=lambda info: bar.update())


def check_video_path(path: str | Path, what: str = "video path") -> Path:
    """``path`` if an mp4 can be written there (``.mp4``, an existing folder), else
    :class:`~stlcbf_gym.atomic.OutputError` naming ``what``; checked before an episode runs."""
    path = check_path(path, what, extra_name_bytes=len(".tmp") + 10)
    if path.suffix.lower() != ".mp4":
        raise OutputError(f"{what} {path}: a video is written as mp4; give a file name that ends in .mp4")
    if not path.parent.absolute().is_dir():
        raise OutputError(f"{what} {path}: the folder {path.parent} does not exist")
    if path.is_dir():
        raise OutputError(f"{what} {path}: a folder of that name exists")
    return path


def record_video(env: gym.Env, policy: Policy, path: str | Path, seed: int = 0, stride: int | None = None,
                 progress: bool = False) -> EpisodeRecord:
    """Run one episode from ``reset(seed)`` and write it to ``path`` as an H.264 mp4 in
    simulated time (see the module docstring); the episode's record.

    Args:
        env: a StationEnv (maybe under a ShieldWrapper) made with ``render_mode="rgb_array"``.
        policy: obs -> action, as for :func:`~stlcbf_gym.evaluation.run_episode`.
        path: the ``.mp4`` file, written all or nothing (:func:`~stlcbf_gym.atomic.atomic_write`).
        stride: env steps per frame; None: :func:`frame_stride` of the env's dt.
        progress: show a progress bar over the episode's steps.
    """
    path = check_video_path(path)
    try:
        import imageio_ffmpeg
    except ImportError as err:
        raise gym.error.DependencyNotInstalled(
            'writing a video needs imageio-ffmpeg: pip install "stlcbf_gym[video]"') from err
    dt = env.unwrapped.dt
    stride = frame_stride(dt) if stride is None else stride
    record: list[EpisodeRecord] = []

    def write(tmp: str) -> None:
        writer = None

        def send(frame: np.ndarray) -> None:
            nonlocal writer
            h, w = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2  # yuv420p: even sizes
            if writer is None:
                writer = imageio_ffmpeg.write_frames(tmp, (w, h), fps=1.0 / (stride * dt),
                                                     macro_block_size=1, ffmpeg_log_level="error",
                                                     output_params=["-f", "mp4"])
                writer.send(None)  # start ffmpeg
            writer.send(np.ascontiguousarray(frame[:h, :w]))

        try:
            record.append(run_rendered_episode(env, policy, seed, stride, send, progress))
        finally:
            if writer is not None:
                writer.close()

    atomic_write(path, write)
    return record[0]


def record_gif(env: gym.Env, policy: Policy, path: str | Path, seed: int = 0, speedup: float = 4.0,
               fps: float = 10.0, width: int = 480, progress: bool = False) -> EpisodeRecord:
    """Run one episode from ``reset(seed)`` and write it to ``path`` as a looping animated GIF
    that plays ``speedup`` times faster than simulated time; the episode's record.

    Every ``round(speedup / (fps dt))``-th step becomes a frame, shown for ``1 / fps`` s (GIF
    delays are whole centiseconds), and frames are scaled to ``width`` px (README-sized files:
    a few hundred kB for the train station). ``env``, ``policy`` as for :func:`record_video`;
    written all or nothing.
    """
    from PIL import Image

    path = check_path(path, "GIF path", extra_name_bytes=len(".tmp") + 10)
    for name, value in (("speedup", speedup), ("fps", fps)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"{name} must be a number > 0, got {value!r}")
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width < 1:
        raise ValueError(f"width must be an integer >= 1 (px), got {width!r}")
    stride = max(1, round(speedup / (fps * env.unwrapped.dt)))
    frames: list[Image.Image] = []

    def keep(frame: np.ndarray) -> None:
        image = Image.fromarray(frame)
        image = image.resize((width, max(1, round(image.height * width / image.width))), Image.Resampling.LANCZOS)
        # one palette for all frames (octree: keeps the small discs' colours), without dithering,
        # so that unchanged pixels stay unchanged and the GIF stores only what moved
        if not frames:
            frames.append(image.quantize(GIF_COLOURS, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE))
        else:
            frames.append(image.quantize(palette=frames[0], dither=Image.Dither.NONE))

    record = run_rendered_episode(env, policy, seed, stride, keep, progress)
    atomic_write(path, lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                                                  duration=round(1000.0 / fps), loop=0, optimize=True))
    return record
