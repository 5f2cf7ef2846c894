"""Regression: a deep copy (or a pickle) of a filter filtered differently from the original.
Its World handed out obstacle positions as views of a complex buffer, which the copy
copied apart: the copy moved its buffer and read stale positions (v_max 1.05 where the
original had 1.5). And once the single filter's rows became views of a batch of one, the
copy also solved with stale rows and passed u_ref through (u = [200, 200, 200] where the
original gave [200, 200, 119.9]; found in review). The views are now bound again when a
copy is made. A filter on OSQP (the default solver) could not be copied at all (OSQP's
solver object does not pickle); a copy now sets OSQP up afresh."""
import copy
import pickle

import numpy as np
import pytest

from stlcbf_gym import CONFIG_DIR, load_scenario
from stlcbf_gym.shield import SafetyFilter


COPIES = [copy.deepcopy, lambda f: pickle.loads(pickle.dumps(f))]


@pytest.mark.parametrize("solver", ["exact", "osqp"])
@pytest.mark.parametrize("copy_of", COPIES, ids=["deepcopy", "pickle"])
def test_a_copied_filter_gives_what_the_original_gives(copy_of, solver):
    """Copied before its first step (OSQP freshly set up in both): the same inputs, bit for bit."""
    scenario = load_scenario(CONFIG_DIR / "train_station.yaml").with_solver(solver)
    original = SafetyFilter.from_scenario(scenario)
    twin = copy_of(original)
    state, u_ref = np.array([1.0, 1.0, 0.0]), np.full(3, 200.0)
    for k in range(5):
        u, info = original(state, 0.01 * k, u_ref)
        u_twin, info_twin = twin(state, 0.01 * k, u_ref)
        np.testing.assert_array_equal(u_twin, u)
        assert info_twin["ladder"] == info["ladder"]
    assert not np.allclose(u, u_ref)  # the rows bind here: a filter that passes u_ref through fails


@pytest.mark.parametrize("copy_of", COPIES, ids=["deepcopy", "pickle"])
def test_a_filter_on_osqp_copied_mid_episode_goes_on_from_a_cold_start(copy_of):
    """Copied after 3 steps: the copy's OSQP starts cold where the original's is warm, so
    the two agree to OSQP's polished accuracy, rung for rung."""
    original = SafetyFilter.from_scenario(load_scenario(CONFIG_DIR / "train_station.yaml"))
    state, u_ref = np.array([1.0, 1.0, 0.0]), np.full(3, 200.0)
    for k in range(3):
        original(state, 0.01 * k, u_ref)
    twin = copy_of(original)
    for k in range(3, 8):
        u, info = original(state, 0.01 * k, u_ref)
        u_twin, info_twin = twin(state, 0.01 * k, u_ref)
        np.testing.assert_allclose(u_twin, u, rtol=0, atol=1e-6)
        assert info_twin["ladder"] == info["ladder"] and info["solver_status"] == "solved"
