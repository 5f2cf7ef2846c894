"""Regression: a deep copy (or a pickle) of a filter filtered differently from the original.
Its World handed out obstacle positions as views of a complex buffer, which the copy
copied apart: the copy moved its buffer and read stale positions (v_max 1.05 where the
original had 1.5). And once the single filter's rows became views of a batch of one, the
copy also solved with stale rows and passed u_ref through (u = [200, 200, 200] where the
original gave [200, 200, 119.9]; found in review). The views are now properties."""
import copy
import pickle

import numpy as np
import pytest

from stlcbf_gym import CONFIG_DIR, load_scenario
from stlcbf_gym.shield import SafetyFilter


@pytest.mark.parametrize("copy_of", [copy.deepcopy, lambda f: pickle.loads(pickle.dumps(f))], ids=["deepcopy", "pickle"])
def test_a_copied_filter_gives_what_the_original_gives(copy_of):
    scenario = load_scenario(CONFIG_DIR / "train_station.yaml").with_solver("exact")
    original = SafetyFilter.from_scenario(scenario)
    twin = copy_of(original)
    state, u_ref = np.array([1.0, 1.0, 0.0]), np.full(3, 200.0)
    for k in range(5):
        u, info = original(state, 0.01 * k, u_ref)
        u_twin, info_twin = twin(state, 0.01 * k, u_ref)
        np.testing.assert_array_equal(u_twin, u)
        assert info_twin["ladder"] == info["ladder"]
    assert not np.allclose(u, u_ref)  # the rows bind here: a filter that passes u_ref through fails
