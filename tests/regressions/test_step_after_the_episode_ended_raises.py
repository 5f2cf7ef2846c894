"""Regression: ``step()`` after ``terminated`` kept moving the robot and charging the
failure penalty every step, and the step after a truncation returned
``terminated=True`` (the window had closed meanwhile). Both now raise ``RuntimeError``
saying to call ``reset()``, through ``step`` and ``step_wheels`` alike, with or without
the shield; ``reset()`` starts a fresh episode."""
import numpy as np
import pytest

import stlcbf_gym as sg

from helpers import minimal_dict  # noqa: E402

AFTER_END = r"step\(\) was called after the episode {} at t = {} s; call reset\(seed=\.\.\.\) to start a new episode"


def env_of(shield: bool, **overrides):
    env = sg.StationEnv(minimal_dict(**overrides))
    return sg.ShieldWrapper(env) if shield else env


def run_to_the_end(env) -> tuple[bool, bool, np.ndarray]:
    env.reset(seed=0)
    for _ in range(10_000):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        if terminated or truncated:
            return terminated, truncated, env.unwrapped.state.copy()
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("shield", [False, True])
def test_a_step_after_termination_raises(shield):
    # a 0.5 s window at 5 m: the zero action misses it, and the mission fails just after t = 0.5 s
    env = env_of(shield, formula="F[0,0.5](dist(goal) <= 0.2)", horizon=2.0, dt=0.05)
    terminated, truncated, state = run_to_the_end(env)
    assert terminated and not truncated and env.unwrapped.time == pytest.approx(0.55)
    with pytest.raises(RuntimeError, match=AFTER_END.format("terminated", "0.55")):
        env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(env.unwrapped.state, state)  # the robot did not move


@pytest.mark.parametrize("shield", [False, True])
def test_a_step_after_truncation_raises(shield):
    # horizon = window end: the horizon is reached at t = 1 s, before the mission is decided
    env = env_of(shield, formula="F[0,1](dist(goal) <= 0.2)", horizon=1.0, dt=0.05)
    terminated, truncated, _ = run_to_the_end(env)
    assert truncated and not terminated and env.unwrapped.time == pytest.approx(1.0)
    with pytest.raises(RuntimeError, match=AFTER_END.format("truncated", "1")):
        env.step(np.zeros(3, dtype=np.float32))


def test_step_wheels_after_the_end_raises_and_reset_starts_afresh():
    env = env_of(False, formula="F[0,1](dist(goal) <= 0.2)", horizon=1.0, dt=0.05)
    run_to_the_end(env)
    with pytest.raises(RuntimeError, match=AFTER_END.format("truncated", "1")):
        env.step_wheels(np.zeros(3))
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step_wheels(np.zeros(3))
    assert (reward, terminated, truncated, info["time"]) == (0.0, False, False, 0.05)
