"""OSQP refuses a data update with a row whose lower bound lies above its upper one and
keeps the previous problem: its solve then answered the previous problem as "solved".
The backend must report the new problem's infeasibility instead, with no stale point."""
import numpy as np

from stlcbf_gym.shield.backend import SlackQP

A = np.vstack([np.eye(3), [[1.0, 1.0, 0.0]]])  # the box |z_i| <= 1 and one more row
LO, HI = np.array([-1.0, -1.0, -1.0, -1e30]), np.array([1.0, 1.0, 1.0, 1e30])


def test_a_contradicting_row_is_infeasible_not_the_previous_answer(capfd):
    qp = SlackQP(np.eye(3), 4, solver="osqp")
    first = qp.solve(np.array([1.5, 0.6, 0.0]), A, LO, HI)
    assert first.status == "solved"
    np.testing.assert_allclose(first.x, [1.0, 0.6, 0.0], atol=1e-9)  # the box's nearest point, by hand
    lo, hi = LO.copy(), HI.copy()
    lo[3], hi[3] = 0.1, 0.0  # 0.1 <= z_0 + z_1 <= 0: no point
    second = qp.solve(np.array([-0.3, 0.9, 0.4]), A, lo, hi)
    assert second.x is None and second.status.startswith("primal infeasible")
    assert "ERROR" not in capfd.readouterr().out  # OSQP was never handed the bad data
    third = qp.solve(np.array([-0.3, 1.9, 0.4]), A, LO, HI)  # and the next problem is solved as new
    assert third.status == "solved"
    np.testing.assert_allclose(third.x, [-0.3, 1.0, 0.4], atol=1e-9)  # z_ref clipped to the box


def test_the_exact_certifier_still_decides_a_contradiction_within_its_tolerance():
    qp = SlackQP(np.eye(3), 4, solver="osqp")
    lo, hi = LO.copy(), HI.copy()
    lo[3], hi[3] = 0.5 + 1e-12, 0.5  # contradicts itself by 1e-12, inside the exact solver's tolerance
    assert qp.solve(np.array([1.0, 0.0, 0.0]), A, lo, hi).x is None
    exact = qp.certify(np.array([1.0, 0.0, 0.0]), A, lo, hi)
    assert exact.status == "solved"
    np.testing.assert_allclose(exact.x[:2].sum(), 0.5, atol=1e-9)  # on the row, as an equality
