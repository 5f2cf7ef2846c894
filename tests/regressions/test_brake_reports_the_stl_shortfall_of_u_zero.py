"""Regression: when every rung failed and the filter braked (u = 0), the single filter
reported ``stl_slack`` 0 (its default) while the batched shield reported the STL row's
shortfall at u = 0, as for any applied input. The STL slack is now the shortfall of the
applied input on every path: ``max(0, lower_stl - A_stl u)`` = ``max(0, lower_stl)`` at
u = 0 (found by a probe of the vector env against the single path)."""
import numpy as np

import stlcbf_gym as sg
from stlcbf_gym.core.shield import BRAKE
from stlcbf_gym.envs.vector import StationVectorEnv
from stlcbf_gym.shield.backend import QPResult

CENTRE = [5.0, 8.0]  # the obstacle's centre: every rung's QP fails there (the batch's kernels)


def test_a_braking_single_filter_reports_the_shortfall_of_zero(make_scenario, monkeypatch):
    """Every solve fails (a solver fault, injected: which rung's QP a BLAS's rounding leaves
    unsolved at a degenerate point such as an obstacle's centre depends on the CPU), so
    the filter brakes."""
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


def test_a_braking_robot_of_the_batch_reports_the_shortfall_of_zero():
    venv = StationVectorEnv(4, sg.CONFIG_DIR / "train_station.yaml", shield="adaptive")
    venv.reset(seed=0)
    venv.step(np.zeros((4, 3)))
    state = venv.state.copy()
    state[1, :2] = venv.world.obstacles(venv.time)[0][1, 0]  # robot 1 at its first obstacle's centre
    u, report = venv.filter(state, venv.time, np.zeros((4, 3)), np.zeros_like(venv._activated))
    assert report["solver_status"][1] == BRAKE and not u[1].any()
    lower = venv.filter.rows.lower[1, venv.filter.rows.stl]
    assert lower > 0.0 and report["stl_slack"][1] == lower
