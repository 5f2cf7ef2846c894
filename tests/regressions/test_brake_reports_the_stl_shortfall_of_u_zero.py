"""Regression: when every rung failed and the filter braked (u = 0), the single filter
reported ``stl_slack`` 0 (its default) while the batched shield reported the STL row's
shortfall at u = 0, as for any applied input. The STL slack is now the shortfall of the
applied input on every path: ``max(0, lower_stl - A_stl u)`` = ``max(0, lower_stl)`` at
u = 0 (found by a probe of the vector env against the single path)."""
import numpy as np

import stlcbf_gym as sg
from stlcbf_gym.core.rungs import BRAKE
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.shield.backend import QPResult

CENTRE = [5.0, 8.0]


def test_a_braking_single_filter_reports_the_shortfall_of_zero(make_scenario, monkeypatch):
    """Every solve fails (a solver fault, injected), so the filter brakes."""
    sc = make_scenario(obstacles={"static": [{"center": CENTRE, "radius": 0.3}]})
    filt = sg.SafetyFilter.from_scenario(sc)
    fault = lambda *args: QPResult(None, "injected solver fault", 0, 0.0)  # noqa: E731
    for qp in (filt.qp, filt.qp_stl_relaxed, filt.qp_emergency):
        monkeypatch.setattr(qp, "solve", fault)
        monkeypatch.setattr(qp, "certify", fault)
    u, info = filt.nominal(np.array([1.0, 1.0, 0.0]), 0.0)  # far from the goal: the STL row asks for progress
    assert info["solver_status"].endswith("injected solver fault); braking (u = 0)") and not u.any()
    assert info["ladder"] == 3
    lower = filt.cons.lower[filt.cons.stl]
    assert lower > 0.0  # the shortfall of u = 0 is positive
    assert info["stl_slack"] == lower


def test_a_braking_robot_of_the_batch_reports_the_shortfall_of_zero(monkeypatch):
    """Every answer is rejected (an acceptance tolerance below zero, injected: the batch's
    rungs run compiled, so no solver can be swapped out), so every robot brakes."""
    venv = StationVectorEnv(4, sg.CONFIG_DIR / "train_station.yaml", shield="adaptive")
    venv.reset(seed=0)
    venv.step(np.zeros((4, 3)))
    monkeypatch.setattr(venv.filter, "params", venv.filter.params.model_copy(update={"feasibility_tol": -1.0}))
    u, report = venv.filter(venv.state, venv.time, np.ones((4, 3)), np.zeros_like(venv._activated))
    assert (report["solver_status"] == BRAKE).all() and not u.any()
    assert (report["ladder"] == 3).all()
    lower = venv.filter.rows.lower[:, venv.filter.rows.stl]
    assert (lower > 0.0).all()  # the shortfall of u = 0 is positive
    np.testing.assert_array_equal(report["stl_slack"], lower)
