"""evaluate --video: the first episode of a run as an mp4 in simulated time, the path checked first."""
import json

import pytest
import yaml

from stlcbf_gym.cli import evaluate

from helpers import minimal_dict

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed")


def _scenario_file(tmp_path, dt=0.01, horizon=2.02):
    path = tmp_path / "timed.yaml"
    path.write_text(yaml.safe_dump(minimal_dict(dt=dt, horizon=horizon, formula=f"G[0,{horizon}](dist(goal) >= 1)")))
    return path


def test_video_of_the_first_episode_lasts_as_long_as_it(tmp_path):
    video = tmp_path / "first.mp4"
    argv = ["--config", str(_scenario_file(tmp_path)), "--controller", "nominal", "--episodes", "1", "--workers", "1",
            "--out", str(tmp_path / "out"), "--no-progress", "--video", str(video)]
    assert evaluate.main(argv) == 0
    first = json.loads((tmp_path / "out" / "summary.json").read_text())["per_episode"][0]
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert first["steps"] == 202 and frames == 202 // 4 + 1  # dt = 0.01 s: every 4th step at 25 frames/s
    assert 202 * 0.01 <= seconds <= 202 * 0.01 + 4 * 0.01 + 1e-9


@pytest.mark.parametrize("name, message", [("first.avi", "mp4"), ("missing/first.mp4", "does not exist")])
def test_a_bad_video_path_is_refused_before_the_run(tmp_path, capsys, name, message):
    argv = ["--config", str(_scenario_file(tmp_path)), "--controller", "nominal", "--out", str(tmp_path / "out"),
            "--no-progress", "--video", str(tmp_path / name)]
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert "--video" in err and message in err and not (tmp_path / "out").exists()
