"""Regression (fixed): the STL barrier drifts below zero on rung 0, unreported.

The filter enforces ``db/dp . v + db/dt >= -k_alpha b`` at the start of each step and the
input is held for ``dt``. ``h = eps - |p - q|`` is concave, so a held velocity with a
component ``v_perp`` across the goal direction loses ``v_perp^2 dt^2 / (2 d)`` more than
the linear prediction (``d = |p - q|``). Riding the constraint (``b`` near 0) this settles
at ``b* = -v_perp^2 dt / (2 d k_alpha)`` < 0, at *every* dt, while ``info["ladder"]`` stays
0: a negative ``b`` that no reported fallback explains (the soak counts these).

Set-up by hand: the robot 10 m west of its goal with a 12 s deadline (fixed mode: gamma
rises at (0.1 + 10.3) / 12 = 0.87 m/s) while the reference drives 1.5 m/s due north;
b0 = 0.1 m decays as b0 e^{-t} toward b*. With v_perp ~ 1.2 m/s and d ~ 5-10 m,
b* ~ -1.2^2 dt / (2 * 7) ~ -1e-3 m at dt = 0.01 and -5e-3 m at dt = 0.05.
"""
import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot


def run(dt):
    sc = sg.Scenario.from_dict({
        "name": "drift", "dt": dt, "horizon": 12.0, "map": {"x": [0.0, 20.0], "y": [0.0, 40.0]},
        "robot": {"start_place": "start"}, "places": {"start": [2.0, 5.0], "goal": [12.0, 5.0]},
        "formula": "F[0,12](dist(goal) <= 0.2)", "zones": {"default_limit": 1.5}, "filter": {"b0": 0.1},
    })
    filt = sg.SafetyFilter.from_scenario(sc, mode="fixed")
    robot = OmniRobot()
    x = np.array([2.0, 5.0, 0.0])
    worst = np.inf
    for k in range(int(round(10.0 / dt))):
        u_ref = robot.wheel_speeds(x[2], [0.0, 1.5, 0.0])
        u, info = filt(x, k * dt, u_ref)
        if info["ladder"] < 2 and np.isfinite(info["b"]):
            worst = min(worst, info["b"])
        x = robot.step(x, u, dt)
    return worst


@pytest.mark.parametrize("dt", [0.01, 0.05])
def test_b_stays_nonnegative_on_unrelaxed_rungs(dt):
    assert run(dt) >= 0.0
