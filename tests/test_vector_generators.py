"""Per-robot generators kept as PCG64 states draw exactly what Gymnasium's generators draw.

The reference is independent of the kept states: ``seeding.np_random(seed)`` drawing the
same sequence directly, and a single ``StationEnv`` reset with the same seed (then with
``seed=None`` after each episode, as the vector env's autoreset promises).
"""
import gymnasium
import numpy as np
import pytest
import yaml
from gymnasium.utils import seeding

from stlcbf_gym import CONFIG_DIR, StationEnv
from stlcbf_gym.core import generators
from stlcbf_gym.core.generators import RobotGenerators
from stlcbf_gym.envs.vector import StationVectorEnv


def draws(rng: np.random.Generator) -> np.ndarray:
    """Uniforms, exponentials and an odd count of 32-bit integers (which leaves a buffered half-draw)."""
    return np.concatenate([rng.uniform(-1.0, 1.0, size=3), rng.exponential(2.0, size=2),
                           rng.integers(0, 2**32, size=3, dtype=np.uint32).astype(float)])


def test_kept_states_draw_on_as_the_generators_themselves(monkeypatch):
    monkeypatch.setattr(generators, "CHUNK", 2)  # several chunks: the pool's generators are reused
    seeds = [3, 0, 12345, 2**40, 7]
    bank = RobotGenerators(len(seeds))
    bank.seed(range(len(seeds)), seeds)
    reference = [seeding.np_random(s)[0] for s in seeds]
    for order in ([0, 1, 2, 3, 4], [4, 2], [1, 3, 0, 4, 2]):
        got = {}
        for chunk, rngs in bank.drawing(order):
            for i, rng in zip(chunk.tolist(), rngs):
                got[i] = draws(rng)
        for i in order:
            np.testing.assert_array_equal(got[i], draws(reference[i]))


def test_a_bad_seed_is_gymnasiums_error():
    with pytest.raises(gymnasium.error.Error, match="greater or equal to zero"):
        RobotGenerators(1).seed([0], [-1])


def test_layouts_over_many_autoresets_are_the_single_envs():
    data = yaml.safe_load((CONFIG_DIR / "train_station_guided_random.yaml").read_text())
    data["formula"], data["horizon"] = "F[0,0.3](dist(platform_1) <= 0.2)", 0.3  # episodes of 6 steps
    data["user"]["hesitation"]["rate"] = 2.0  # the user's schedule draws too
    n, seed = 3, 11
    venv = StationVectorEnv(n, data, shield=None)
    envs = [StationEnv(data) for _ in range(n)]
    venv.reset(seed=seed)
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    episodes = np.ones(n, dtype=int)
    checked = 0
    for _ in range(60):
        for i, env in enumerate(envs):
            w, mine = env.unwrapped.world, venv.world
            np.testing.assert_array_equal(mine.static_centers[i], w.static_centers)
            np.testing.assert_array_equal(mine.radii[i], w.radii)
            for key in ("mov_center", "mov_amp", "mov_k", "mov_w", "mov_phase"):
                np.testing.assert_array_equal(getattr(mine, key)[i], getattr(w, key), err_msg=key)
            np.testing.assert_array_equal(mine.user.hesitation[i], w.user.hesitation[0])
            np.testing.assert_allclose(venv.state[i], env.unwrapped.state, rtol=0, atol=1e-9)
            checked += 1
        _, _, term, trunc, _ = venv.step(np.zeros((n, 3)))
        for i, env in enumerate(envs):
            _, _, t_single, tr_single, _ = env.step(np.zeros(3))
            assert (term[i], trunc[i]) == (t_single, tr_single)
            if term[i] or trunc[i]:
                env.reset()
                episodes[i] += 1
    assert episodes.min() >= 8 and checked == 60 * n
    assert np.isfinite(venv.world.user.hesitation).any()  # the schedules were drawn, not left empty
