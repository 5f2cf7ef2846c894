"""The robot executes exactly the filter's u_safe, whatever wrappers the user stacks.

The shield used to turn u_safe back into an action and step the outer chain, so an
action wrapper underneath transformed it again (3x: 1227 of 5534 steps over the limit,
up to 2x); the round trip could also bend u_safe's direction where the action box
saturates per component.
"""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction, TransformAction, TransformObservation, TransformReward

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv, load_scenario

SCENARIO = load_scenario(CONFIG_DIR / "train_station.yaml")


def base():
    return StationEnv(SCENARIO)


class Tripler(gym.Wrapper):
    """Overrides step and changes the action: not an ActionWrapper, but just as bad."""

    def step(self, action):
        return self.env.step(3.0 * np.asarray(action))


@pytest.mark.parametrize("make", [
    lambda: TransformAction(base(), lambda a: 3 * np.asarray(a), base().action_space),
    lambda: RescaleAction(base(), -0.5, 0.5),
    lambda: Tripler(base()),
    lambda: TransformObservation(Tripler(base()), lambda o: o, base().observation_space),
], ids=["TransformAction", "RescaleAction", "step-override", "under-an-observation-wrapper"])
def test_a_shield_over_an_action_changing_wrapper_is_refused(make):
    with pytest.raises(TypeError, match="directly on the environment"):
        ShieldWrapper(make())


def run(env, policy, steps):
    """Steps the env; asserts at every step that the robot executed u_safe exactly."""
    env.reset(seed=3)
    robot = env.unwrapped
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(policy())
        u_safe = info["safety_filter"]["u_safe"]
        assert np.array_equal(robot.last_wheels, u_safe)
        assert not info["speed_violation"] and not info["collision"]
        if terminated or truncated:
            break


def test_observation_and_reward_wrappers_underneath_keep_the_guarantee():
    inner = TransformReward(TransformObservation(base(), lambda o: 2.0 * o, base().observation_space),
                            lambda r: -r)
    env = gym.wrappers.RecordEpisodeStatistics(ShieldWrapper(gym.wrappers.TimeLimit(inner, 10_000)))
    rng = np.random.default_rng(0)
    run(env, lambda: rng.uniform(-1.0, 1.0, 3), 400)


def test_an_action_wrapper_above_the_shield_is_filtered():
    env = TransformAction(ShieldWrapper(base()), lambda a: 3 * np.asarray(a), base().action_space)
    run(env, lambda: np.ones(3), 400)


def test_wheel_speeds_are_executed_as_given_even_beyond_the_action_box():
    """A twist beyond the action box (omega above twist_scale) is executed exactly: the
    old round trip through an action clipped it per component, bending u_safe."""
    env = base()
    env.reset(seed=0)
    u = np.array([0.9, 0.7, 0.8]) * env.robot.u_max
    assert abs(env.robot.twist(0.0, u)[2]) > env.twist_scale[2]
    before = env.state.copy()
    env.step_wheels(u)
    np.testing.assert_array_equal(env.last_wheels, u)
    np.testing.assert_array_equal(env.state, env.robot.step(before, u, env.dt))


def test_a_shielded_env_refuses_steps_that_bypass_the_shield():
    env = ShieldWrapper(base())
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="shielded"):
        env.unwrapped.step(np.ones(3))
    with pytest.raises(RuntimeError, match="shielded"):
        env.unwrapped.step_wheels(np.zeros(3))


class DoubleStep(gym.Wrapper):
    """Claims to pass the action unchanged, but steps twice: the second step must not run unfiltered."""

    passes_action_unchanged = True

    def step(self, action):
        self.env.step(action)
        return self.env.step(action)


class Swallow(gym.Wrapper):
    """Claims to pass the action unchanged, but never steps the env below."""

    passes_action_unchanged = True

    def step(self, action):
        return self.env.unwrapped._observation(), 0.0, False, False, {}


@pytest.mark.parametrize("wrapper", [DoubleStep, Swallow])
def test_a_lying_wrapper_is_a_fault_not_a_silent_bypass(wrapper):
    env = ShieldWrapper(wrapper(base()))
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="shield"):
        env.step(np.ones(3))


def test_one_shield_per_env():
    env = base()
    ShieldWrapper(env)
    with pytest.raises(ValueError, match="already has a shield"):
        ShieldWrapper(env)


def test_step_wheels_refuses_speeds_beyond_the_wheel_bound():
    env = base()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"wheel speeds u must lie within"):
        env.step_wheels(np.array([2.0 * env.robot.u_max, 0.0, 0.0]))
