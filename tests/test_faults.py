"""Solver faults: replace the solver call, check the rung and the info.

Faults are injected at the two seams the filter uses: ``SlackQP.solve`` (the filter's
``qp``, ``qp_stl_relaxed``, ``qp_emergency`` objects) and ``QPBackend.solve`` under them.
The set-up is one where the reference *must* be solved (it asks for 2.5 m/s where the
limit is 1.5 m/s), so the shortcut for a feasible reference never hides the fault, and
where the STL row is slack at the answer, so every rung that keeps the speed rows hard
gives the same input: the speed polygon's face along +x, ``v = (1.5 cos(pi/32), 0)``.
"""
import re

import numpy as np
import pytest

import stlcbf_gym as sg
from stlcbf_gym.robot import OmniRobot
from stlcbf_gym.shield.backend import QPResult

pytestmark = pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")

STATE = np.array([2.0, 5.0, 0.0])  # goal (7, 5) is 5 m along +x; obstacle far off
V_FACE = 1.5 * np.cos(np.pi / 32)  # m/s: the projection of 2.5 m/s along +x on the polygon


def make_filter(make_scenario, mode="adaptive"):
    sc = make_scenario(obstacles={"static": [{"center": [12.0, 8.0], "radius": 0.3}]})
    r = sc.robot
    return sg.SafetyFilter.from_scenario(sc, mode=mode), OmniRobot(r.wheel_radius, r.body_radius, r.u_max)


def u_ref_fast(robot):
    return robot.wheel_speeds(0.0, [2.5, 0.0, 0.0])


# ---------------------------------------------------------------- fault makers


def not_solved(*args, **kwargs):
    return QPResult(None, "maximum iterations reached", 4000, 0.0)


def nan_solution(*args, **kwargs):
    return QPResult(np.full(8, np.nan), "solved", 25, 0.0)


def raises(*args, **kwargs):
    raise RuntimeError("injected fault")


def reference_as_solved(u_ref, robot, n_s=0):
    """A 'solved' answer that is the unfiltered reference (it breaks the speed rows)."""
    x = np.concatenate([u_ref / robot.u_max, np.zeros(n_s)])

    def solve(*args, **kwargs):
        return QPResult(x.copy(), "solved", 12, 0.0)

    return solve


FAULTS = {"not_solved": not_solved, "nan": nan_solution, "raises": raises}


def inject(qp, fault, level):
    """Replace the solves of one SlackQP (level 'slackqp': ``solve`` and ``certify``) or
    of its backends ('backend': OSQP's and the exact certifier's): a fault of the QP, which
    neither solver can rescue (OSQP alone failing is rescued: see tests/regressions/
    test_no_rung_is_taken_while_the_one_before_is_feasible.py)."""
    if level == "slackqp":
        qp.solve = qp.certify = fault
    else:
        qp.backend.solve = qp.certifier.solve = fault


def speed_of(robot, u):
    v = robot.g(0.0) @ u
    return np.hypot(v[0], v[1]), v


# ------------------------------------------------------------------- rung 0 faults


@pytest.mark.parametrize("level", ["slackqp", "backend"])
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_plain_qp_fault_adaptive_ends_on_rung_2(make_scenario, fault, level):
    """Plain QP fails twice (rung 0, and rung 1 after the P_c rebuild): the STL-relaxed QP
    answers, with P_c = 1 reported and the speed bound intact."""
    filt, robot = make_filter(make_scenario)
    inject(filt.qp, FAULTS[fault], level)
    u, info = filt(STATE, 0.0, u_ref_fast(robot))
    assert info["ladder"] == 2
    assert info["P_c"] == 1  # rung 1 was tried: the counter moved
    assert info["solver_status"] == "solved"  # the accepted rung's (relaxed QP's) status
    assert info["stl_slack"] == pytest.approx(0.0, abs=1e-6)  # the STL row is slack here
    speed, v = speed_of(robot, u)
    assert v[0] == pytest.approx(V_FACE, abs=1e-4) and abs(v[1]) < 1e-4
    assert info["intervened"] is True and np.all(np.isfinite(u))


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_plain_qp_fault_fixed_mode_skips_rung_1(make_scenario, fault):
    filt, robot = make_filter(make_scenario, mode="fixed")
    inject(filt.qp, FAULTS[fault], "slackqp")
    u, info = filt(STATE, 0.0, u_ref_fast(robot))
    assert info["ladder"] == 2 and info["P_c"] == 0
    assert speed_of(robot, u)[1][0] == pytest.approx(V_FACE, abs=1e-4)


def test_plain_and_relaxed_fault_ends_on_emergency(make_scenario):
    filt, robot = make_filter(make_scenario)
    inject(filt.qp, raises, "slackqp")
    inject(filt.qp_stl_relaxed, not_solved, "backend")
    u, info = filt(STATE, 0.0, u_ref_fast(robot))
    assert info["ladder"] == 3
    assert info["solver_status"] == "solved"  # the emergency QP itself solved
    # nothing conflicts here, so the emergency minimiser keeps every row (slacks 0)
    speed, v = speed_of(robot, u)
    assert v[0] == pytest.approx(V_FACE, abs=1e-3) and speed <= 1.5 + 1e-6


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_rung_fails_brakes(make_scenario, fault):
    filt, robot = make_filter(make_scenario)
    for qp in (filt.qp, filt.qp_stl_relaxed, filt.qp_emergency):
        inject(qp, FAULTS[fault], "slackqp")
    u, info = filt(STATE, 0.0, u_ref_fast(robot))
    assert info["ladder"] == 3
    np.testing.assert_array_equal(u, np.zeros(3))
    assert info["solver_status"].endswith("; braking (u = 0)")
    assert info["speed"] == 0.0 and info["intervened"] is True
    if fault == "raises":
        assert info["solver_status"].startswith("solver error: RuntimeError: injected fault")


def test_violating_solution_reported_solved_is_rejected(make_scenario):
    """The plain QP returns the unfiltered reference (2.5 m/s in a 1.5 m/s zone) as
    'solved': it is rejected, and the next rungs take over."""
    filt, robot = make_filter(make_scenario)
    u_ref = u_ref_fast(robot)
    inject(filt.qp, reference_as_solved(u_ref, robot), "slackqp")
    u, info = filt(STATE, 0.0, u_ref)
    assert info["ladder"] == 2
    assert not np.allclose(u, u_ref)
    assert speed_of(robot, u)[0] <= 1.5 + 1e-6


def test_violating_solution_at_backend_is_rejected(make_scenario):
    filt, robot = make_filter(make_scenario, mode="fixed")
    u_ref = u_ref_fast(robot)
    inject(filt.qp, reference_as_solved(u_ref, robot), "backend")
    inject(filt.qp_stl_relaxed, reference_as_solved(u_ref, robot, n_s=1), "backend")
    u, info = filt(STATE, 0.0, u_ref)
    assert info["ladder"] == 3  # both rungs that keep the speed hard were rejected
    assert speed_of(robot, u)[0] <= 1.5 + 1e-6  # the real emergency QP respected it


def test_rejection_names_the_violation(make_scenario):
    filt, robot = make_filter(make_scenario)
    u_ref = u_ref_fast(robot)
    inject(filt.qp, reference_as_solved(u_ref, robot), "slackqp")
    filt(STATE, 0.0, u_ref)  # assembles this step's rows
    attempt = filt._solve(filt.qp, u_ref, slice(0, filt.cons.m))
    assert attempt.u is None
    # 2.5 m/s along +x against the face bound 1.5 cos(pi/32) (untightened): about 1.0 m/s
    assert "rejected: constraint violated by" in attempt.result.status
    violation = float(re.search(r"violated by (\S+)", attempt.result.status).group(1))
    assert violation == pytest.approx(2.5 - 1.5 * np.cos(np.pi / 32), rel=5e-3)  # printed to 3 digits


def test_feasible_reference_needs_no_solver(make_scenario):
    """A reference inside every tightened row is its own minimiser: a broken solver is
    never called, the step stays on rung 0 and passes the reference unchanged."""
    filt, robot = make_filter(make_scenario)
    for qp in (filt.qp, filt.qp_stl_relaxed, filt.qp_emergency):
        inject(qp, raises, "slackqp")
    u_ref = robot.wheel_speeds(0.0, [1.2, 0.0, 0.0])  # toward the goal, under the limit
    u, info = filt(STATE, 0.0, u_ref)
    assert info["ladder"] == 0 and info["solver_status"] == "reference_feasible"
    np.testing.assert_array_equal(u, u_ref)


def test_fault_then_recovery_next_step(make_scenario):
    """A transient fault does not poison later steps: restoring the solver gives rung 0."""
    filt, robot = make_filter(make_scenario)
    real = filt.qp.solve
    inject(filt.qp, nan_solution, "slackqp")
    _, info = filt(STATE, 0.0, u_ref_fast(robot))
    assert info["ladder"] == 2
    filt.qp.solve = real
    u, info = filt(STATE, 0.01, u_ref_fast(robot))
    assert info["ladder"] == 0 and info["solver_status"] == "solved"
    assert speed_of(robot, u)[1][0] == pytest.approx(V_FACE, abs=1e-4)


# ------------------------------------------------------- the env keeps running


class FlakySolver:
    """Wraps a solve: on a seeded fraction of calls returns one of the four faults."""

    def __init__(self, real, rng, rate, robot, n_s):
        self.real, self.rng, self.rate, self.robot, self.n_s = real, rng, rate, robot, n_s
        self.faults = 0

    def __call__(self, z_ref, A, l, u):
        if self.rng.random() >= self.rate:
            return self.real(z_ref, A, l, u)
        self.faults += 1
        kind = self.rng.integers(4)
        if kind == 0:
            return not_solved()
        if kind == 1:
            return nan_solution()
        if kind == 2:
            raise RuntimeError("injected fault")
        # a 'solved' answer 3x the reference: outside the speed rows (and maybe the wheels)
        return QPResult(np.concatenate([3.0 * z_ref, np.zeros(self.n_s)]), "solved", 1, 0.0)


def test_env_keeps_running_under_random_faults():
    """600 shielded steps with 30% of the plain and relaxed solves (OSQP's and the
    certifier's, independently) faulted: no exception,
    no NaN, every accepted rung-0..2 input keeps the speed limit and the wheel bounds."""
    env = sg.ShieldWrapper(sg.StationEnv(sg.CONFIG_DIR / "train_station.yaml"), timing=False)
    env.reset(seed=0)
    filt, robot = env.filter, env.unwrapped.robot
    rng = np.random.default_rng(5)
    flaky = [FlakySolver(getattr(qp, name), rng, 0.3, robot, qp.n_s)
             for qp in (filt.qp, filt.qp_stl_relaxed) for name in ("solve", "certify")]
    filt.qp.solve, filt.qp.certify, filt.qp_stl_relaxed.solve, filt.qp_stl_relaxed.certify = flaky
    env.action_space.seed(1)
    rungs = []
    for _ in range(600):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        sf = info["safety_filter"]
        u = sf["u_safe"]
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(obs))
        assert np.max(np.abs(u)) <= robot.u_max * (1 + 1e-9)
        if sf["ladder"] <= 2:
            assert sf["speed"] <= sf["v_max"] * (1 + 1e-6)
        assert not info["collision"] and not info["speed_violation"]
        rungs.append(sf["ladder"])
        assert not (terminated or truncated)
    assert sum(f.faults for f in flaky) > 50  # the faults really happened
    assert max(rungs) >= 2  # and pushed steps down the ladder, each one reported
