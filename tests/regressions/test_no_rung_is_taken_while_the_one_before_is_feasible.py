"""No ladder rung is taken while the rung before it is feasible.

OSQP rejected feasible QPs (iteration limit, "solved inaccurate") on thin slivers of the
feasible set, and the filter fell down the ladder for nothing: needless ``P_c``
increments, STL slack, even the emergency rung. Now the exact active-set solver decides
whenever OSQP does not deliver.

The long test logs every QP the filter sets up over more than 50,000 shielded steps of
diverse policies, and judges each one independently: feasibility by a linear program
(HiGHS, through scipy: the largest margin by which every row can hold), the optimum by
quadprog (Goldfarb-Idnani in Fortran).
"""
import numpy as np
import pytest
import quadprog
from scipy.optimize import linprog

from stlcbf_gym import CONFIG_DIR, SafetyFilter, ShieldWrapper, StationEnv, load_scenario
from stlcbf_gym.policies import make_policy
from stlcbf_gym.shield.backend import QPResult

#: A QP counts as feasible when every row can hold with this margin (in z units, where
#: the tightened rows are about 1e-5 / 3 wide), infeasible below minus it; in between it
#: is too thin to judge and either verdict is fine.
MARGIN = 1e-9
NO_BOUND = 1e29


def lp_margin(A, lo, hi):
    """max delta s.t. lo + delta <= A z <= hi - delta (finite bounds only), |z_i| <= 1e3."""
    rows, rhs = [], []
    for sign, bound in ((-1.0, lo), (1.0, hi)):
        finite = np.abs(bound) < NO_BOUND
        rows.append(np.column_stack([sign * A[finite], np.ones(finite.sum())]))
        rhs.append(sign * bound[finite])
    n = A.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                  bounds=[(-1e3, 1e3)] * n + [(None, 1.0)], method="highs")
    assert res.status == 0, res.message
    return -res.fun


def quadprog_optimum(P, q, A, lo, hi):
    """Minimiser of 1/2 x'Px + q'x s.t. lo <= A x <= hi, by quadprog."""
    C, b = [], []
    for sign, bound in ((1.0, lo), (-1.0, hi)):
        finite = np.abs(bound) < NO_BOUND
        C.append(sign * A[finite])
        b.append(sign * bound[finite])
    return quadprog.solve_qp(P, -q, np.vstack(C).T, np.concatenate(b))[0]


class Log:
    """Records every QP that the filter's three problems receive, step by step."""

    def __init__(self, flt: SafetyFilter):
        self.calls = []
        for tag, qp in (("plain", flt.qp), ("stl_relaxed", flt.qp_stl_relaxed), ("emergency", flt.qp_emergency)):
            qp.solve = self._logged(tag, qp.solve)

    def _logged(self, tag, solve):
        def logged(z_ref, A, lo, hi):
            result = solve(z_ref, A, lo, hi)
            self.calls.append((tag, z_ref.copy(), A.copy(), lo.copy(), hi.copy()))
            return result
        return logged


def episodes():
    """(scenario file, mode, policy, seed): about 50,000 steps in all (a random-station
    episode takes about 1,150)."""
    yield "train_station.yaml", "adaptive", None, 0
    yield "example1.yaml", "fixed", None, 0
    yield "example2.yaml", "fixed", None, 0
    yield "example1.yaml", "adaptive", "ram", 1
    policies = ("random", "chase_person", "ram", "flip", "extremes", "ram_obstacle", "ram_corridor_edge", None)
    for k in range(36):
        yield "train_station_random.yaml", ("adaptive", "fixed")[k % 2], policies[k % len(policies)], 100 + k


@pytest.fixture(scope="module")
def logged_steps():
    """Per shielded step: the filter's report, and the QPs it set up in that step."""
    steps = []
    for config, mode, policy_name, seed in episodes():
        env = ShieldWrapper(StationEnv(load_scenario(CONFIG_DIR / config)), mode=mode, timing=False)
        log = Log(env.filter)
        obs, _ = env.reset(seed=seed)
        policy = make_policy(policy_name, env, seed) if policy_name else None
        done = False
        while not done:
            action = policy(obs) if policy else np.zeros(3)
            obs, _, terminated, truncated, info = env.step(action)
            steps.append((info["safety_filter"], log.calls, env.unwrapped.robot.u_max,
                          env.filter.params.slack_weight))
            log.calls = []
            done = terminated or truncated
    return steps


def test_over_50000_steps_no_feasible_qp_is_rejected_on_any_rung(logged_steps):
    assert len(logged_steps) >= 50_000
    plain_fails = relaxed_fails = judged = 0
    for report, calls, *_ in logged_steps:
        rung = report["ladder"]
        plain = [c for c in calls if c[0] == "plain"]
        relaxed = [c for c in calls if c[0] == "stl_relaxed"]
        if rung >= 1:  # every plain QP solved in this step (rung 0, and the rebuilt one of rung 1) was left
            for _, _, A, lo, hi in plain[: rung if rung == 1 else None]:
                judged += 1
                plain_fails += lp_margin(A, lo, hi) > MARGIN
        if rung == 3 and relaxed:  # the STL-relaxed QP is feasible iff its hard rows are (the slack frees the STL row)
            _, _, A, lo, hi = relaxed[0]
            judged += 1
            relaxed_fails += lp_margin(A[1:], lo[1:], hi[1:]) > MARGIN
    assert judged > 100  # the log holds fallbacks to judge
    assert (plain_fails, relaxed_fails) == (0, 0)


def problem(rung, z_ref, A, lo, hi, weight):
    """The QP of rung 0 or 2 in the filter's variables (SlackQP's docstring, Q = I):
    rung 0 over z, rung 2 over (z, s) with the STL row (row 0) loosened by s >= 0."""
    if rung == 0:
        return 2.0 * np.eye(3), -2.0 * z_ref, A, lo, hi
    A = np.vstack([np.column_stack([A, np.eye(len(A), 1)]), [0.0, 0.0, 0.0, 1.0]])
    return (np.diag([2.0, 2.0, 2.0, 2.0 * weight]), np.r_[-2.0 * z_ref, weight], A,
            np.r_[lo, 0.0], np.r_[hi, 1e30])


def test_the_accepted_minimiser_matches_quadprog(logged_steps):
    """Rung 0 and rung 2 solutions against quadprog's optimum: the objective to 1e-6
    relative (relative to max(|f|, 1e-3): at optima near 0 OSQP's own tolerance rules)."""
    gaps = []
    for report, calls, u_max, weight in logged_steps:
        rung = report["ladder"]
        if rung not in (0, 2) or report["solver_status"] == "reference_feasible":
            continue
        _, z_ref, A, lo, hi = [c for c in calls if c[0] == ("plain" if rung == 0 else "stl_relaxed")][-1]
        P, q, A_full, lo_full, hi_full = problem(rung, z_ref, A, lo, hi, weight)
        z = report["u_safe"] / u_max
        ours = z if rung == 0 else np.r_[z, max(0.0, lo[0] - A[0] @ z)]
        best = quadprog_optimum(P, q, A_full, lo_full, hi_full)
        f_ours, f_best = (0.5 * x @ P @ x + q @ x + z_ref @ z_ref for x in (ours, best))
        gaps.append(abs(f_ours - f_best) / max(abs(f_best), 1e-3))
    assert len(gaps) > 1000
    assert max(gaps) <= 1e-6, np.quantile(gaps, [0.5, 0.99, 1.0])


def test_an_osqp_failure_on_a_feasible_qp_stays_on_rung_0():
    """OSQP hitting its iteration limit is not a verdict: the exact solver solves the same
    QP and the filter stays on rung 0, with the true minimiser, no P_c and no slack."""
    sc = load_scenario(CONFIG_DIR / "train_station.yaml")
    exact = sc.model_copy(update={"filter": sc.filter.model_copy(update={"solver": "exact"})})
    flt, reference = SafetyFilter.from_scenario(sc), SafetyFilter.from_scenario(exact)
    flt.qp.backend.solve = lambda *args: QPResult(None, "maximum iterations reached", 4000, 0.0)
    state, u_ref = np.array([*sc.places[sc.robot.start_place], 0.0]), np.array([20.0, -30.0, 5.0])
    u, info = flt(state, 0.0, u_ref)
    u_exact, _ = reference(state, 0.0, u_ref)
    assert info["ladder"] == 0 and info["P_c"] == 0 and info["stl_slack"] == 0.0
    assert info["solver_status"].startswith("exact solved (osqp: maximum iterations reached")
    np.testing.assert_allclose(u, u_exact, rtol=0, atol=1e-12)
