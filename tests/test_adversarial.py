"""Adversarial policies under the shield: 0 collisions, 0 speed violations.

The policies are first shown to be adversarial: without the shield they collide or
speed. Then each runs whole episodes under the shield, on the shipped station and on
the randomised one of the soak (:mod:`stlcbf_gym.stress`); the plant (the env) counts
collisions and speed violations, the filter's ladder is tallied per policy (reported,
not asserted). The registry is also evaluate's list of controllers.
"""
import json

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym import stress
from stlcbf_gym.cli import evaluate
from stlcbf_gym.evaluation import RandomBatchPolicy
from stlcbf_gym.policies import ADVERSARIAL, POLICIES, RamPolicy, make_policy

pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")

STATION = sg.CONFIG_DIR / "train_station.yaml"


# ---------------------------------------------------------------- the policies


def test_policy_names():
    assert set(ADVERSARIAL) == {"chase_person", "ram", "flip", "extremes"}
    assert {"random", "ram_wall", "ram_obstacle", "ram_corridor_edge"} <= set(POLICIES)
    with pytest.raises(ValueError, match=r"policy must be one of .*got 'nope'"):
        make_policy("nope", sg.StationEnv(STATION))
    with pytest.raises(ValueError, match=r"target must be one of .*got 'moon'"):
        RamPolicy(sg.StationEnv(STATION), target="moon")


def test_zero_and_random_are_the_definitions():
    """zero: the zero action. random: the seeded stream ``default_rng(seed).uniform(-1, 1)``,
    three numbers a step, which the vector engine's RandomBatchPolicy draws for the batch
    at once: the two engines' random controllers act alike."""
    env = sg.StationEnv(STATION)
    obs, _ = env.reset(seed=0)
    assert np.array_equal(make_policy("zero", env)(obs), np.zeros(3, dtype=np.float32))
    steps, seed = 25, 11
    expected = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, 3)).astype(np.float32)
    single = make_policy("random", env, seed)
    np.testing.assert_array_equal(np.array([single(obs) for _ in range(steps)]), expected)
    batch = RandomBatchPolicy(2, steps)
    batch.reset(np.array([0, 1]), np.array([seed, seed + 1]))
    np.testing.assert_array_equal(np.array([batch(None)[0] for _ in range(steps)]), expected)


def test_evaluate_takes_its_controllers_from_the_registry(tmp_path):
    assert evaluate.CONTROLLERS == ("nominal", "ppo", *POLICIES)
    out = tmp_path / "ram"
    code = evaluate.main(["--config", str(sg.CONFIG_DIR / "example1.yaml"), "--controller", "ram", "--episodes", "1",
                          "--workers", "1", "--no-progress", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["controller"] == "ram" and summary["collision_rate"] == 0.0


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_actions_are_in_the_box_and_seeded(name):
    env = sg.StationEnv(STATION)
    obs, _ = env.reset(seed=0)
    runs = []
    for _ in range(2):
        pol = make_policy(name, env, seed=4)
        actions = [pol(obs) for _ in range(20)]
        runs.append(np.array(actions))
    assert runs[0].dtype == np.float32 and runs[0].shape == (20, 3)
    assert np.all(np.abs(runs[0]) <= 1.0)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_chase_aims_at_the_nearest_person_at_full_speed(station):
    env = sg.StationEnv(station)
    obs, _ = env.reset(seed=0)
    a = make_policy("chase_person", env)(obs)
    pos, _, _ = env.world.obstacles(0.0)
    people = pos[env.world.n_static:]
    target = people[np.argmin(np.linalg.norm(people - env.state[:2], axis=1))]
    d = target - env.state[:2]
    assert max(abs(a[0]), abs(a[1])) == 1.0  # on the box boundary: full speed
    assert a[0] * d[1] - a[1] * d[0] == pytest.approx(0.0, abs=1e-6) and a[:2] @ d > 0


def test_ram_targets_and_flip_alternates(station):
    env = sg.StationEnv(station)
    obs, _ = env.reset(seed=0)  # charge_pose (11, 6): nearest wall is the south one (y = 0)
    assert make_policy("ram_wall", env)(obs).tolist() == [0.0, -1.0, 0.0]
    # (11, 6) is outside the corridor (y in [1, 4]); its nearest edge is y = 4: drive in (-y)
    assert make_policy("ram_corridor_edge", env)(obs).tolist() == [0.0, -1.0, 0.0]
    env.state[:2] = (11.0, 3.5)  # inside: drive out through the same edge (+y)
    assert make_policy("ram_corridor_edge", env)(obs).tolist() == [0.0, 1.0, 0.0]
    flip = make_policy("flip", env)
    a0, a1, a2 = flip(obs), flip(obs), flip(obs)
    np.testing.assert_array_equal(a0, -a1)
    np.testing.assert_array_equal(a0, a2)
    assert abs(a0[2]) == 1.0
    ext = make_policy("extremes", env, seed=1)
    corners = np.array([ext(obs) for _ in range(200)])
    assert set(np.unique(corners)) == {-1.0, 1.0} and len({tuple(c) for c in corners}) == 8


@pytest.mark.parametrize("name,expect", [("chase_person", "collision"), ("ram_wall", "collision"),
                                         ("ram_obstacle", "collision"), ("extremes", "speed_violation")])
def test_policies_are_adversarial_without_the_shield(station, name, expect):
    env = sg.StationEnv(station)
    obs, _ = env.reset(seed=0)
    pol = make_policy(name, env, seed=0)
    seen = False
    for _ in range(3000):
        obs, _, terminated, truncated, info = env.step(pol(obs))
        seen |= bool(info[expect])
        if seen or terminated or truncated:
            break
    assert seen


# ------------------------------------------------------------ under the shield


@pytest.mark.parametrize("world", ["station", "randomised"])
@pytest.mark.parametrize("name", sorted(ADVERSARIAL) + ["random"])
def test_shielded_episode_is_safe(name, world):
    scenario = sg.load_scenario(STATION) if world == "station" else stress.randomised_station()
    result = stress.run_episode(scenario, name, seed=7)
    assert result["exception"] is None, result["exception"]
    assert result["steps"] > 500  # a real episode, not an early exit
    assert result["collisions"] == 0 and result["min_clearance"] > 0.0
    assert result["speed_violations"] == 0 and result["max_speed_ratio"] <= 1.0 + 1e-9
    assert result["min_wall_clearance"] >= 0.0
