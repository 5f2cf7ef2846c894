"""Distance literals: one definition of h, its gradient and its sup (stl.formula), used by
the predicates and by the mission's conjunctions (core.tasks.Literals, whose smooth minimum
the batched mission computes); hand-derived values."""
import math

import numpy as np
import pytest

from stlcbf_gym.core.mission import BatchMission
from stlcbf_gym.core.tasks import Literals
from stlcbf_gym.stl import Not, Predicate, parse
from stlcbf_gym.stl.formula import literal, literal_slope, literal_sup, literal_value

PLACES = {"q": np.array([0.0, 0.0]), "r": np.array([6.0, 0.0])}
P = np.array([3.0, 4.0])  # 5 m from q (3-4-5), hypot(3, 4) m from r


def smooth(psi, p, eta=20.0):
    """The package's h_psi (m) and dh_psi/dp (2,) of the inner formula psi at p (2,)."""
    h, grad = BatchMission(parse(f"F[0,1] ({psi})"), PLACES, eta, 1).literal_values(np.asarray(p)[None])
    return float(h[0, 0]), grad[0, 0]

# (text of the literal, its sign, h at P, dh/dp at P, sup of h) by hand
CASES = [
    ("dist(q) <= 2", 1.0, 2.0 - 5.0, [-0.6, -0.8], 2.0),
    ("dist(q) >= 2", -1.0, 5.0 - 2.0, [0.6, 0.8], math.inf),
    ("!(dist(q) <= 2)", -1.0, 5.0 - 2.0, [0.6, 0.8], math.inf),
    ("!(dist(q) >= 2)", 1.0, 2.0 - 5.0, [-0.6, -0.8], 2.0),
]


@pytest.mark.parametrize("text, sign, h, grad, sup", CASES)
def test_one_literal_by_hand(text, sign, h, grad, sup):
    psi = parse(f"F[0,1] ({text})").child
    pred, s = literal(psi)
    assert s == sign and pred.place == "q" and pred.threshold == 2.0
    assert literal_value(s, 2.0, 5.0) == pytest.approx(h)
    np.testing.assert_allclose(literal_slope(s, 5.0) * (P - PLACES["q"]), grad)
    assert literal_sup(s, 2.0) == sup
    value, gradient = smooth(psi, P)
    assert value == pytest.approx(h) and Literals(psi, PLACES, eta=20.0).h_opt == sup
    np.testing.assert_allclose(gradient, grad, atol=1e-15)
    if isinstance(psi, Predicate):  # the predicate's own methods agree
        assert psi.h(P, PLACES) == pytest.approx(h) and psi.h_opt == sup
        np.testing.assert_allclose(psi.grad_h(P, PLACES), grad, atol=1e-15)
    else:
        assert isinstance(psi, Not) and psi.child.h(P, PLACES) == pytest.approx(-h)


def test_gradient_is_regularised_at_the_place():
    """Beyond 1e-12 m the slope is -sign / d; within it the gradient shrinks to zero at the place."""
    assert literal_slope(1.0, 4.0) == -0.25 and literal_slope(-1.0, 1e-13) == 1e12
    np.testing.assert_array_equal(literal_slope(np.array([1.0, -1.0]), np.array([0.0, 2.0])), [-1e12, 0.5])
    np.testing.assert_array_equal(smooth("dist(q) <= 1", PLACES["q"])[1], [0.0, 0.0])
    np.testing.assert_array_equal(Predicate("q", "<=", 1.0).grad_h(PLACES["q"], PLACES), [0.0, 0.0])


def test_conjunction_smooth_minimum_by_hand():
    """Two literals at P: dist(q) <= 6 gives 1, dist(r) >= 4 gives 5 - 4 = 1 (P is 5 m from r
    too): equal values, so h = 1 - ln(2) / eta and the gradient is the mean of theirs."""
    eta = 10.0
    value, gradient = smooth("dist(q) <= 6 & dist(r) >= 4", P, eta)
    lits = Literals(parse("F[0,1] (dist(q) <= 6 & dist(r) >= 4)").child, PLACES, eta)
    assert value == pytest.approx(1.0 - math.log(2.0) / eta)
    np.testing.assert_allclose(gradient, 0.5 * (np.array([-0.6, -0.8]) + np.array([-0.6, 0.8])))
    assert lits.h_opt == 6.0  # min of the sups 6 and inf


def test_a_non_literal_is_refused_by_name():
    with pytest.raises(ValueError, match="is not a literal"):
        literal(parse("F[0,1] dist(q) <= 1"))
