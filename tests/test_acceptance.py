"""Accepted QP solutions keep the tightening margin (polishing puts them on the tightened
boundary), so every hard constraint holds to 1e-6 or better, without the margin being
needed to pass."""
import numpy as np

import stlcbf_gym as sg


def test_accepted_solutions_hold_with_the_tightening_margin():
    sc = sg.load_scenario(sg.CONFIG_DIR / "train_station.yaml")
    filt = sg.SafetyFilter.from_scenario(sc)
    robot = sg.OmniRobot(sc.robot.wheel_radius, sc.robot.body_radius, sc.robot.u_max)
    tight = filt.params.tightening
    state, solved = np.array([*sc.place("charge_pose"), 0.0]), 0
    for k in range(1500):
        u, info = filt.nominal(state, k * sc.dt)
        if info["ladder"] == 0 and info["solver_iterations"] > 0:
            c = filt.cons
            Au = c.A @ u
            slack = np.minimum(Au - c.lower, c.upper - Au)  # >= 0 where a constraint holds
            # polished onto the tightened set: every row has at least ~`tight` of room
            assert slack.min() >= tight - 1e-8, slack.min()
            solved += 1
        state = robot.step(state, u, sc.dt)
    assert solved > 500  # the check above ran on many solved steps
