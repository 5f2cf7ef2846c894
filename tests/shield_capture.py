"""The plain QPs the batched shield poses, captured from its compiled plain rung."""
import numpy as np

from stlcbf_gym.core import rungs


def plain_qps(args):
    """The QPs a call ``_plain_rung(*args)`` solves, formed by the shield's own gather:
    H (3, 3), f (k, 3), A (k, m, 3), lo, hi (k, m) of the robots whose reference is not
    feasible, and ``inside`` (len(sub),) bool (those whose reference is)."""
    rows, sub, u_ref, checked_from, stl_off, qp = args[:6]
    A, lower, upper, scaled, u_max, A_fixed, tight, row_scale, stl = rows
    two_Q, L_inv, diagonal, H = qp[:4]
    n, m = len(sub), A.shape[1]
    Az, lo, hi, f, inside = np.empty((n, m, 3)), np.empty((n, m)), np.empty((n, m)), np.empty((n, 3)), np.zeros(n, bool)
    k = rungs._gather_qp_rows(A, lower, upper, sub, scaled, u_max, A_fixed, tight, row_scale, True, u_ref, two_Q,
                               checked_from, Az, lo, hi, f, inside)
    if stl_off:
        lo[:k, stl] = -rungs.NO_BOUND
    return np.array(H[0]), f[:k], Az[:k], lo[:k], hi[:k], inside


def record_plain_rungs(monkeypatch) -> list:
    """Monkeypatch the compiled plain rung (``core.rungs``) to record, at every call, ``(H, f, A,
    lo, hi)`` of the QPs it solves (:func:`plain_qps`) before it runs; returns the list."""
    posed, rung = [], rungs._plain_rung

    def record(*args):
        posed.append(plain_qps(args)[:5])
        return rung(*args)

    monkeypatch.setattr(rungs, "_plain_rung", record)
    return posed
