"""The paper's Example 1 is symmetric about the line y = 3 m: start (1.5, 3) and goal
(18.5, 3) lie on it, the map (y in [0, 6]) and the slow zone are mirror images across it,
there are no obstacles, and the nominal controller (zero action, u_ref = 0) has no
preferred side. The filtered robot must therefore drive along y = 3: any lateral offset
can only come from rounding (~1e-15 m), and a stable controller keeps it there.

Found (probe of the batched engine against the single path): on rung 2 (the STL row
relaxed by a slack, weight ``filter.slack_weight`` = 100) the lateral offset is
multiplied by about -4.9 per step (fixed mode; about -21 in adaptive mode, where the
P_c rung rebuilds every step): rounding grows to a period-2 side-to-side chatter of
about 1 mm at lateral speeds of about 0.15 m/s within ~15 steps (adaptive: from step 775,
t = 7.76 s; fixed: from step 927, t = 9.28 s). The gain scales with the slack weight
(slack_weight 10 or 1: y stays exactly 3; 1000: about -54 per step), and not with
``polygon_sides``. Both the single filter (stlcbf_gym/shield/filter.py, _ladder ->
qp_stl_relaxed) and the batch (stlcbf_gym/core/shield.py, rung 2) do it, so the two
paths, which agree to ~1e-14 before, part at rung 2 and the batch-vs-single contract
(1e-9 over whole episodes) fails on this shipped scenario with the nominal controller.

Probable cause: the relaxed QP minimises |u|^2 + w s^2 with s the STL row's shortfall;
its lateral answer is about v_y ~ w s (dh/dy) / c, i.e. a lateral feedback gain per step
of order w s dt / (c |p - goal|) that exceeds 2 (a discrete-time instability) for the
default weight when the slack is large near the goal. A likely mechanism: with the heavy weight METHOD.md asks
for, the relaxed QP nearly maximises the STL row's progress over the speed polygon, whose
optimum jumps between the ends of the edge facing the goal (0.15 m/s is about
v_max tan(pi / 32)) as the gradient's direction turns by rounding.

A known limitation, not fixed: the remedy (a smaller slack weight, or a round speed
limit, which the QP cannot hold) changes the method METHOD.md fixes and the paper's
Example 1 results. The test is a strict xfail: it records the behaviour and fails as
soon as the chatter is gone, so that the marker goes with it.
"""
import numpy as np
import pytest
import yaml

from stlcbf_gym import CONFIG_DIR, ShieldWrapper, StationEnv

AXIS = 3.0  # m, the symmetry line of example1


@pytest.mark.xfail(strict=True, reason="rung 2 (STL relaxed, slack weight 100) chatters across the symmetry axis: "
                                       "a known limitation of the heavily weighted slack over the speed polygon")
@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_nominal_robot_stays_on_the_symmetry_axis_through_rung_2(mode):
    data = yaml.safe_load((CONFIG_DIR / "example1.yaml").read_text())
    data["filter"] = {"solver": "exact"}
    assert data["places"]["start"][1] == data["places"]["goal"][1] == AXIS
    env = ShieldWrapper(StationEnv(data), mode=mode, timing=False)
    env.reset(seed=0)
    offsets, rungs = [], []
    for _ in range(env.unwrapped.n_steps):
        _, _, terminated, truncated, info = env.step(np.zeros(3))
        offsets.append(abs(env.unwrapped.state[1] - AXIS))
        rungs.append(info["safety_filter"]["ladder"])
        if terminated or truncated:
            break
    assert 2 in rungs  # the relaxed rung was reached (the scenario's point: t* too early)
    worst = int(np.argmax(offsets))
    assert offsets[worst] <= 1e-6, f"lateral offset {offsets[worst]:.3g} m at step {worst} (rung {rungs[worst]})"
