"""Env rendering: frames drawn by reused artists over a kept background show the present state."""
from types import SimpleNamespace

import gymnasium as gym
import matplotlib.colors as mcolors
import numpy as np
import pytest

import stlcbf_gym
from stlcbf_gym import CONFIG_DIR, StationEnv, load_scenario
from stlcbf_gym.plotting import OBSTACLE_COLOURS, StationRenderer


def _fresh_frame(env, mission=None):
    """The env's present state drawn by a renderer that has drawn nothing before."""
    renderer = StationRenderer(env.scenario)
    return renderer.draw(env.world, env.time, env.state, np.array(env._trail), mission or env.mission)


def _pixel(renderer, frame, xy):
    """The frame's RGB (3,) at the data point xy (2,) m."""
    x, y = renderer.fig.axes[0].transData.transform(xy)
    return frame[int(round(frame.shape[0] - y)), int(round(x))]


def test_a_reused_renderer_draws_what_a_fresh_one_draws():
    """After frames of other states, other layouts and other tasks, the frame is exactly
    that of a renderer that never drew before: nothing of an earlier frame stays behind."""
    env = StationEnv(CONFIG_DIR / "train_station_random.yaml", render_mode="rgb_array")
    rng = np.random.default_rng(0)
    env.reset(seed=1)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        env.render()
    np.testing.assert_array_equal(env.render(), _fresh_frame(env))
    env.reset(seed=2)  # a new obstacle layout
    assert env.render().shape == _fresh_frame(env).shape
    np.testing.assert_array_equal(env.render(), _fresh_frame(env))
    done = SimpleNamespace(current=None)
    np.testing.assert_array_equal(env._renderer.draw(env.world, env.time, env.state, np.array(env._trail), done),
                                  _fresh_frame(env, done))
    np.testing.assert_array_equal(env.render(), _fresh_frame(env))
    env.close()


def test_people_and_robot_are_drawn_where_they_are_now():
    """Pixels at the present centres of the people and the robot have their colours; where a
    person stood 10 s earlier (farther than its radius plus a crowd area), nothing orange is left."""
    env = StationEnv(CONFIG_DIR / "train_station.yaml", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    world = env.world
    earlier = world.obstacles(env.time)[0][world.n_static:].copy()
    env.step_index = 1000  # 10 s later: the people have moved on (the robot stays put)
    frame = env.render()
    now, _, radii = world.obstacles(env.time)
    now, radii = now[world.n_static:], radii[world.n_static:]
    renderer = env._renderer
    person = np.array(mcolors.to_rgb(OBSTACLE_COLOURS[True])) * 255
    robot = np.array(mcolors.to_rgb("#1971c2")) * 255
    for centre_then, centre_now, r in zip(earlier, now, radii):
        assert np.abs(_pixel(renderer, frame, centre_now) - person).max() <= 2
        if np.hypot(*(centre_now - centre_then)) > r + world.crowd_radius + 0.5:
            assert np.abs(_pixel(renderer, frame, centre_then) - person).max() > 40
    behind = env.state[:2] - 0.5 * env.scenario.robot.body_radius * np.array([np.cos(env.state[2]), np.sin(env.state[2])])
    assert np.abs(_pixel(renderer, frame, behind) - robot).max() <= 15  # a 4-pixel disc; the white heading bar points ahead
    env.close()


def test_the_vector_env_draws_its_chosen_sub_env_as_the_single_env_draws_it():
    """Sub-env 2 (seed 2) of an unshielded vector env, trail included, is the single env from seed 2."""
    from stlcbf_gym.envs.vector import StationVectorEnv

    venv = StationVectorEnv(3, CONFIG_DIR / "example1.yaml", shield=None, render_mode="rgb_array", render_index=2)
    env = StationEnv(CONFIG_DIR / "example1.yaml", render_mode="rgb_array")
    venv.reset(seed=0)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(30):
        actions = rng.uniform(-1, 1, (3, 3))
        venv.step(actions)
        env.step(actions[2].astype(np.float32))
    np.testing.assert_allclose(venv.state[2], env.state, atol=1e-9)
    np.testing.assert_array_equal(venv.render(), env.render())
    venv.close()
    env.close()


@pytest.mark.parametrize("env_id", sorted(stlcbf_gym.ENV_IDS))
def test_every_id_renders_at_one_frame_per_step_of_its_own_dt(env_id):
    """render_fps = 1 / dt of the id's scenario file, for the single and the vector env."""
    dt = load_scenario(gym.spec(env_id).kwargs["config"]).dt
    env = gym.make(env_id, render_mode="rgb_array")
    assert env.metadata["render_fps"] == pytest.approx(1.0 / dt)
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    assert venv.metadata["render_fps"] == pytest.approx(1.0 / dt)
    env.close()
    venv.close()
