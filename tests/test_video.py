"""Videos play in simulated time: the mp4 read back lasts as long as the episode, to one frame."""
import os

import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo

from stlcbf_gym import Scenario, ShieldWrapper, StationEnv
from stlcbf_gym.atomic import OutputError
from stlcbf_gym.video import frame_stride, record_video

from helpers import minimal_dict

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed")


def _timed_env(dt: float, horizon: float, render_mode="rgb_array") -> StationEnv:
    """An episode of exactly horizon / dt steps: a G task that holds until the horizon."""
    data = minimal_dict(dt=dt, horizon=horizon, formula=f"G[0,{horizon}](dist(goal) >= 1)")
    return StationEnv(Scenario.from_dict(data), render_mode=render_mode)


def _zero(obs):
    return np.zeros(3, dtype=np.float32)


def test_frame_stride_keeps_videos_at_most_30_fps():
    assert [frame_stride(dt) for dt in (0.01, 0.05, 1 / 30, 0.02, 0.001)] == [4, 1, 1, 2, 34]
    with pytest.raises(ValueError, match="dt"):
        frame_stride(0.0)


@pytest.mark.parametrize("dt, horizon, stride", [(0.01, 2.02, 4), (0.05, 1.0, 1)])
def test_video_lasts_as_long_as_the_episode(tmp_path, dt, horizon, stride):
    """Frames at steps 0, k, 2k, ... of N steps played at 1 / (k dt) frames/s: N // k + 1 frames,
    from N dt to one frame (k dt) longer."""
    path = tmp_path / "episode.mp4"
    record = record_video(ShieldWrapper(_timed_env(dt, horizon)), _zero, path, seed=0)
    n_steps = len(record.times) - 1
    assert n_steps == round(horizon / dt)
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(path))
    fps = next(imageio_ffmpeg.read_frames(str(path)))["fps"]
    assert fps == pytest.approx(1.0 / (stride * dt))
    assert frames == n_steps // stride + 1
    assert n_steps * dt <= frames / fps <= n_steps * dt + stride * dt + 1e-9
    assert seconds == pytest.approx(frames / fps, abs=1e-3)


def test_gymnasium_record_video_plays_in_simulated_time(tmp_path):
    """RecordVideo (moviepy, in the video extra) takes one frame per step at metadata['render_fps']."""
    pytest.importorskip("moviepy", reason="the video extra is not installed")
    folder = tmp_path / "videos"
    env = RecordVideo(_timed_env(0.05, 1.0), str(folder), episode_trigger=lambda episode: episode == 0)
    env.reset(seed=0)
    n_steps = 0
    while True:
        _, _, terminated, truncated, _ = env.step(_zero(None))
        n_steps += 1
        if terminated or truncated:
            break
    env.close()
    (video,) = folder.glob("*.mp4")
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert abs(seconds - (n_steps + 1) * 0.05) <= 0.05 + 1e-9  # the reset frame and one per step, to one frame


def test_bad_video_paths_and_envs_are_refused_before_the_episode(tmp_path):
    env = ShieldWrapper(_timed_env(0.05, 1.0))
    with pytest.raises(OutputError, match="mp4"):
        record_video(env, _zero, tmp_path / "episode.avi")
    with pytest.raises(OutputError, match="does not exist"):
        record_video(env, _zero, tmp_path / "missing" / "episode.mp4")
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        record_video(_timed_env(0.05, 1.0, render_mode=None), _zero, tmp_path / "episode.mp4")
    with pytest.raises(ValueError, match="stride"):
        record_video(env, _zero, tmp_path / "episode.mp4", stride=0)
    assert os.listdir(tmp_path) == []


def test_an_episode_that_fails_leaves_no_video(tmp_path):
    calls = []

    def failing(obs):
        calls.append(1)
        if len(calls) > 5:
            raise RuntimeError("policy failed")
        return _zero(obs)

    (tmp_path / "episode.mp4").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="policy failed"):
        record_video(ShieldWrapper(_timed_env(0.05, 1.0)), failing, tmp_path / "episode.mp4")
    assert os.listdir(tmp_path) == ["episode.mp4"] and (tmp_path / "episode.mp4").read_bytes() == b"old"


def test_gif_plays_speedup_times_faster_than_simulated_time(tmp_path):
    """speedup 2 at 10 frames/s and dt 0.05 s: a frame every 4 steps, 20 steps -> 6 frames of 0.1 s."""
    from PIL import Image

    from stlcbf_gym.video import record_gif

    path = tmp_path / "episode.gif"
    record_gif(ShieldWrapper(_timed_env(0.05, 1.0)), _zero, path, speedup=2.0, fps=10.0, width=200)
    with Image.open(path) as gif:
        assert (gif.n_frames, gif.info["duration"], gif.width) == (6, 100, 200)
    with pytest.raises(ValueError, match="speedup"):
        record_gif(ShieldWrapper(_timed_env(0.05, 1.0)), _zero, path, speedup=0.0)
