"""The vector env refuses bad arguments by name, at construction or at the call, never
later and never from deep inside torch, numpy or Gymnasium (the review's probe)."""
import numpy as np
import pytest
import torch

from stlcbf_gym import CONFIG_DIR
from stlcbf_gym.envs.vector import StationVectorEnv

CONFIG = CONFIG_DIR / "train_station_random.yaml"


@pytest.mark.parametrize("kwargs, words", [
    ({"device": "tpu"}, "device must be None (numpy) or a torch device"),
    ({"device": 3}, "device must be None (numpy), a torch device name"),
    ({"device": "mps"}, "device must be a CPU or CUDA torch device"),
    ({"render_index": 0.5}, "render_index must be an integer in [0, num_envs = 2)"),
    ({"render_index": True}, "render_index must be an integer"),
    ({"render_index": 2}, "render_index must be an integer in [0, num_envs = 2)"),
    ({"render_mode": "human"}, "render_mode must be None or one of ['rgb_array']"),
    ({"episode_seeds": 5}, "episode_seeds must be None or a callable"),
])
def test_bad_construction_arguments_are_named(kwargs, words):
    with pytest.raises(ValueError) as err:
        StationVectorEnv(2, CONFIG, **kwargs)
    assert words in str(err.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cuda_without_a_gpu_is_refused_at_construction():
    with pytest.raises(ValueError, match="torch sees no such CUDA device here"):
        StationVectorEnv(2, CONFIG, device="cuda")


@pytest.fixture(scope="module")
def venv():
    return StationVectorEnv(2, CONFIG, shield="adaptive")


@pytest.mark.parametrize("seed", [1.5, "ab", True, -1, [1, 2, 3], [1, "x"], {"a": 1}])
def test_bad_seeds_are_named(venv, seed):
    with pytest.raises(ValueError, match="seed must be an integer >= 0, None or a list of 2"):
        venv.reset(seed=seed)


def test_numpy_seeds_and_none_entries_are_seeds(venv):
    a, _ = venv.reset(seed=np.array([3, 4]))
    b, _ = venv.reset(seed=[3, 4])
    np.testing.assert_array_equal(a, b)
    c, _ = venv.reset(seed=[np.int64(3), None])
    np.testing.assert_array_equal(c[0], a[0])
    d, _ = venv.reset(seed=np.array(3))  # a 0-d array: the int seed 3, sub-env i gets 3 + i
    np.testing.assert_array_equal(d, a)


@pytest.mark.parametrize("actions, words", [
    ([["a", "b", "c"]] * 2, "actions must be a numeric array of shape (2, 3)"),
    (np.zeros((3, 3)), "actions must be an array of shape (2, 3)"),
    (np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]), "actions must be finite"),
])
def test_bad_actions_are_named(venv, actions, words):
    venv.reset(seed=0)
    with pytest.raises(ValueError) as err:
        venv.step(actions)
    assert words in str(err.value)
    if "finite" in words:
        assert "sub-env 1" in str(err.value)


@pytest.mark.parametrize("options, words", [
    ({"bogus": 1}, "options must be None or a dict with at most the key 'reset_mask'"),
    ("reset_mask", "options must be None or a dict"),
    ({"reset_mask": [True, False]}, "options['reset_mask'] must be a numpy bool array of shape (2,)"),
    ({"reset_mask": np.array([1, 0])}, "options['reset_mask'] must be a numpy bool array"),
    ({"reset_mask": np.array([True])}, "of shape (2,)"),
    ({"reset_mask": np.array([False, False])}, "with at least one True"),
])
def test_bad_reset_options_are_named(venv, options, words):
    with pytest.raises(ValueError) as err:
        venv.reset(seed=0, options=options)
    assert words in str(err.value)


def test_a_first_reset_must_reset_every_sub_env():
    with pytest.raises(ValueError, match="the first reset\\(\\) must reset all"):
        StationVectorEnv(2, CONFIG, shield=None).reset(seed=0, options={"reset_mask": np.array([True, False])})


def test_more_robots_than_the_memory_holds_are_refused_before_allocating():
    """10^9 robots at ~4 kB each (the 3,970 B measured on this station) would take ~4 TB:
    a MemoryError naming the estimate, rather than the OOM killer's silent end of the
    process."""
    with pytest.raises(MemoryError, match=r"num_envs = 1000000000 needs about 3\.97e\+03 GB \(about 4 kB a robot "
                                          r"for this scenario\), more than the .* GB of memory here; use fewer than"):
        StationVectorEnv(10**9, CONFIG)
