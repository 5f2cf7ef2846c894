"""Tests of the STL formula tree, fragment check and parser."""

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlcbf_gym.stl import (
    Always,
    And,
    Eventually,
    Not,
    Or,
    Predicate,
    STLFragmentError,
    STLParseError,
    TrueFormula,
    Until,
    check_fragment,
    in_fragment,
    parse,
    tasks,
)

MISSION = (
    "F[0,10](dist(home_pose) <= 0.2) & F[10,40](dist(platform_1) <= 0.2) & "
    "F[40,50](dist(corridor) <= 0.2) & F[50,60](dist(charge_pose) <= 0.2)"
)


def near(place, c=1.0):
    return Predicate(place, "<=", c)


# ---------------------------------------------------------------- formula tree


def test_predicate_h_values_and_shapes():
    places = {"q": np.array([3.0, 4.0])}
    close, far = Predicate("q", "<=", 2.0), Predicate("q", ">", 2.0)
    # distance from the origin to (3, 4) is 5
    assert close.h(np.zeros(2), places) == pytest.approx(-3.0)
    assert far.h(np.zeros(2), places) == pytest.approx(3.0)
    h = close.h(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]]), places)
    assert h.shape == (3,)
    np.testing.assert_allclose(h, [-3.0, 2.0, 1.0])
    assert close.h_opt == 2.0
    assert far.h_opt == math.inf
    assert Predicate("q", "<", 0.5).h_opt == 0.5


def test_predicate_grad_matches_finite_differences():
    places = {"q": np.array([1.0, -2.0])}
    p = np.array([0.3, 0.7])
    for pred in (Predicate("q", "<=", 0.2), Predicate("q", ">=", 0.2)):
        eps = 1e-6
        numeric = [
            (pred.h(p + eps * e, places) - pred.h(p - eps * e, places)) / (2 * eps)
            for e in np.eye(2)
        ]
        np.testing.assert_allclose(pred.grad_h(p, places), numeric, atol=1e-8)
        assert pred.grad_h(p, places).shape == (2,)
        np.testing.assert_array_equal(pred.grad_h(places["q"], places), [0.0, 0.0])
    # analytic for <=: -(p - q)/||p - q||, (p - q) = (-0.7, 2.7)
    expected = -np.array([-0.7, 2.7]) / math.hypot(0.7, 2.7)
    np.testing.assert_allclose(Predicate("q", "<=", 1.0).grad_h(p, places), expected)


def test_predicate_unknown_place_lists_known():
    with pytest.raises(ValueError, match=r"unknown place 'x'.*\['a', 'b'\]"):
        near("x").h(np.zeros(2), {"b": np.zeros(2), "a": np.ones(2)})


@pytest.mark.parametrize(
    "kwargs",
    [dict(place="1a", op="<=", threshold=1.0), dict(place="a", op="==", threshold=1.0),
     dict(place="a", op="<=", threshold=-1.0), dict(place="a", op="<=", threshold=math.nan)],
)
def test_predicate_rejects_bad_fields(kwargs):
    with pytest.raises(ValueError):
        Predicate(**kwargs)


@pytest.mark.parametrize("a,b", [(5, 2), (-1, 2), (0, math.inf), (math.nan, 1)])
@pytest.mark.parametrize("cls", [Eventually, Always])
def test_bad_intervals_raise_naming_interval(cls, a, b):
    with pytest.raises(ValueError, match="interval"):
        cls(a, b, TrueFormula())


def test_until_bad_interval():
    with pytest.raises(ValueError, match=r"interval \[3.0, 1.0\] for U"):
        Until(3, 1, TrueFormula(), TrueFormula())


def test_horizon_places_and_sugar():
    x, y = near("x"), near("y")
    assert Eventually(0, 10, Always(0, 5, x)).horizon == 15
    assert Until(1, 4, Always(0, 2, x), Eventually(0, 3, y)).horizon == 7
    assert (Eventually(0, 3, x) & Always(2, 9, y)).horizon == 9
    assert Not(Eventually(1, 2, x)).horizon == 2
    assert x.horizon == 0 and TrueFormula().horizon == 0
    f = Eventually(0, 1, x) & Always(0, 1, ~y)
    assert f == And((Eventually(0, 1, x), Always(0, 1, Not(y))))
    assert f.places() == frozenset({"x", "y"})
    assert TrueFormula().places() == frozenset()


def test_and_flattens_and_needs_two_children():
    a, b, c = near("a"), near("b"), near("c")
    assert (a & b) & c == And((a, b, c)) == a & (b & c)
    assert And([a, b]).children == (a, b)
    with pytest.raises(ValueError):
        And((a,))
    with pytest.raises(TypeError):
        And((a, "b"))


def test_check_fragment_accepts_paper_forms():
    psi = near("a") & Not(near("b")) & TrueFormula()
    phi = Eventually(0, 1, psi) & Always(0, 2, near("c")) & Until(0, 3, psi, near("d"))
    check_fragment(phi)
    assert in_fragment(phi)
    assert tasks(phi) == phi.children
    assert tasks(Always(0, 1, near("a"))) == (Always(0, 1, near("a")),)


@pytest.mark.parametrize(
    "formula,reason",
    [
        (Eventually(0, 1, Eventually(0, 2, near("a"))), "F nested inside F"),
        (Always(0, 1, near("b") & Eventually(0, 2, near("a"))), "F nested inside G"),
        (Until(0, 1, Always(0, 1, near("a")), near("b")), "G nested inside U"),
        (Eventually(0, 1, Not(near("a") & near("b"))), "negation of a non-predicate"),
        (Eventually(0, 1, Not(Not(near("a")))), "negation of a non-predicate"),
        (near("a"), "predicate outside a temporal operator at top level"),
        (Eventually(0, 1, near("a")) & near("b"), "predicate outside a temporal operator"),
        (TrueFormula(), "'true' outside a temporal operator"),
        (Not(near("a")), "negated predicate outside a temporal operator"),
        (Not(Eventually(0, 1, near("a"))), "negation of a non-predicate at top level"),
    ],
)
def test_check_fragment_rejects_with_reason(formula, reason):
    with pytest.raises(STLFragmentError, match=reason):
        check_fragment(formula)
    assert not in_fragment(formula)
    with pytest.raises(STLFragmentError):
        tasks(formula)


def test_fragment_error_names_offending_node():
    inner = Eventually(0, 2, near("a"))
    with pytest.raises(STLFragmentError) as info:
        check_fragment(Eventually(0, 1, inner))
    assert info.value.node == inner
    assert isinstance(info.value, ValueError)


# ---------------------------------------------------------------- parser: good input


def test_mission_formula():
    f = parse(MISSION)
    expected = [("home_pose", 0, 10), ("platform_1", 10, 40), ("corridor", 40, 50),
                ("charge_pose", 50, 60)]
    ts = tasks(f)
    assert len(ts) == 4
    for task, (place, a, b) in zip(ts, expected):
        assert isinstance(task, Eventually)
        assert (task.a, task.b) == (a, b)
        assert task.child == Predicate(place, "<=", 0.2)
    assert f.horizon == 60


@pytest.mark.parametrize(
    "text,expected",
    [
        ("G[0,5](dist(obs) >= 0.5)", Always(0, 5, Predicate("obs", ">=", 0.5))),
        ("G [ 0 , 5 ] dist ( obs ) > .5", Always(0, 5, Predicate("obs", ">", 0.5))),
        ("F[1e-3,2.5E1](dist(a) < 1.)", Eventually(0.001, 25, Predicate("a", "<", 1))),
        ("F[0,1] true", Eventually(0, 1, TrueFormula())),
        ("F[0,1]!dist(a) <= 1", Eventually(0, 1, Not(near("a")))),
        ("F[0,1] not (dist(a) <= 1)", Eventually(0, 1, Not(near("a")))),
        ("F[0,1]((((dist(a) <= 1))))", Eventually(0, 1, near("a"))),
        ("F[0,1](dist(a) <= 1 and not dist(b) <= 1 and true)",
         Eventually(0, 1, And((near("a"), Not(near("b")), TrueFormula())))),
        ("dist(a) <= 1 U[2,3] dist(b) <= 1", Until(2, 3, near("a"), near("b"))),
        ("(dist(a) <= 1 & dist(c) <= 1) U[0,3] dist(b) <= 1",
         Until(0, 3, near("a") & near("c"), near("b"))),
        ("F[0,1](dist(F_1) <= 1) & G[0,1](dist(F) <= 1) & F[0,1](dist(U) <= 1)",
         And((Eventually(0, 1, near("F_1")), Always(0, 1, near("F")),
              Eventually(0, 1, near("U"))))),
        ("F[0,1](dist(true) <= 1 & dist(dist) <= 2 & dist(and) <= 3)",
         Eventually(0, 1, And((near("true"), near("dist", 2), near("and", 3))))),
        ("F[0,1]\n(dist(a)\t<=\n1)", Eventually(0, 1, near("a"))),
    ],
)
def test_parse_good(text, expected):
    assert parse(text) == expected


def test_precedence_and_associativity_full_stl():
    a, b, c, d = near("a"), near("b"), near("c"), near("d")
    # F binds tighter than &
    assert parse("F[0,1] dist(a) <= 1 & dist(b) <= 1", fragment=False) == And(
        (Eventually(0, 1, a), b))
    # & binds tighter than U, on both sides
    assert parse("dist(a) <= 1 & dist(b) <= 1 U[0,1] dist(c) <= 1 & dist(d) <= 1") == Until(
        0, 1, a & b, c & d)
    # U is right-associative
    assert parse("dist(a) <= 1 U[0,1] dist(b) <= 1 U[0,2] dist(c) <= 1", fragment=False) == Until(
        0, 1, a, Until(0, 2, b, c))
    # nested temporal operators and negations
    assert parse("!F[0,10] G[0,5] !dist(a) <= 1", fragment=False) == Not(
        Eventually(0, 10, Always(0, 5, Not(a))))
    assert parse("F[0,10] G[0,5](dist(a) <= 1)", fragment=False).horizon == 15


# ---------------------------------------------------------------- parser: bad input


def expect_error(text, position, expected_substring, fragment=True):
    with pytest.raises(STLParseError) as info:
        parse(text, fragment=fragment)
    err = info.value
    assert err.position == position, str(err)
    assert expected_substring in err.expected, err.expected
    assert str(err).startswith(f"position {position}: ")
    assert isinstance(err, ValueError)
    return err


def test_error_message_layout():
    # index 26 is the second ')' after 0.2: 'F[0,10](' is 8 chars, 'dist(home)' ends at 17,
    # ' <= ' 18..21, '0.2' 22..24, ')' 25.
    err = expect_error("F[0,10](dist(home) <= 0.2))", 26, "end of input")
    lines = str(err).split("\n")
    assert lines[0] == (
        "position 26: expected '&', '|', '->', 'U[a,b]' or end of input but found ')' "
        "(unbalanced parenthesis: no matching '(')"
    )
    assert lines[1] == "  F[0,10](dist(home) <= 0.2))"
    assert lines[2] == "  " + " " * 26 + "^"


def test_unbalanced_extra_open_paren():
    # text length is 21: the ')' that should close '(' at 0 is missing at the end
    err = expect_error("(F[0,1](dist(a) <= 1)", 21, "')'")
    assert "to close '(' at position 0" in str(err)
    assert "found end of input" in str(err)


def test_unbalanced_inner_paren():
    # 'F[0,1](' is 0..6, 'dist(a' 7..12, then ' <=' : the ')' of dist(...) is missing at 14
    expect_error("F[0,1](dist(a <= 1)", 14, "')'")


def test_unbalanced_extra_close_paren():
    err = expect_error("F[0,1](dist(a) <= 1))", 20, "end of input")
    assert "no matching '('" in str(err)
    expect_error(")", 0, "a formula")


@pytest.mark.parametrize(
    "text,position,expected,message",
    [
        ("X[0,1](dist(a) <= 1)", 0, "a formula", "unknown temporal operator 'X'"),
        ("F[0,1](dist(a) <= 1) => F[0,1](dist(b) <= 1)", 21, "end of input", "write implication as '->'"),
        ("F[0,1](dist(a) == 1)", 15, "comparison", "found '=='"),
        ("F[0,1](dist(a) <= 1) && G[0,1] true", 22, "a formula", "found '&'"),
        ("F(dist(a) <= 1)", 0, "a formula", "needs an interval"),
        ("F[0,1](near(a) <= 1)", 7, "a formula", "found 'near'"),
        ("F[0,1](dist a <= 1)", 12, "'('", "dist(NAME)"),
        ("F[0,1](dist(1) <= 1)", 12, "a place name", "found '1'"),
    ],
)
def test_unknown_operators_and_tokens(text, position, expected, message):
    err = expect_error(text, position, expected)
    assert message in str(err)


@pytest.mark.parametrize(
    "text,position,expected,message",
    [
        ("F[5,2](dist(a) <= 1)", 4, "interval end >= 5", "[5,2] of F is empty"),
        ("G[0,1](dist(a) <= 1 U[3,2.5] dist(b) <= 1)", 24, "interval end >= 3", "of U"),
        ("F[0](dist(a) <= 1)", 3, "','", "found ']'"),
        ("F[0,1,2](dist(a) <= 1)", 5, "']'", "found ','"),
        ("F[a,b](dist(a) <= 1)", 2, "a number", "found 'a'"),
        ("F[0,b](dist(a) <= 1)", 4, "a number", "found 'b'"),
        ("F[-1,2](dist(a) <= 1)", 2, "a number", "must be >= 0"),
        ("F[0,-2](dist(a) <= 1)", 4, "a number", "must be >= 0"),
        ("F[](dist(a) <= 1)", 2, "a number", "found ']'"),
        ("F[0,1e400](dist(a) <= 1)", 4, "a finite number", "1e400"),
        ("F[0,1", 5, "']'", "end of input"),
    ],
)
def test_bad_intervals(text, position, expected, message):
    err = expect_error(text, position, expected)
    assert message in str(err)


@pytest.mark.parametrize("text", ["", "   ", "\n\t "])
def test_empty_formula(text):
    err = expect_error(text, 0, "a formula")
    assert "empty" in str(err)


@pytest.mark.parametrize(
    "text,position,message",
    [
        ("F[0,1](dist(a) <= 1) G[0,1](dist(b) <= 1)", 21, "found 'G'"),
        ("F[0,1](dist(a) <= 1) 3", 21, "found '3'"),
        ("F[0,1](dist(a) <= 1) &", 22, "end of input"),
        ("F[0,1](dist(a) <= 1) U", 21, "found 'U'"),
    ],
)
def test_trailing_garbage(text, position, message):
    err = expect_error(text, position, "")
    assert message in str(err)


@pytest.mark.parametrize(
    "text,position,expected",
    [
        ("F[0,1](dist(a) <=)", 17, "a number (threshold"),
        ("F[0,1](dist(a))", 14, "a comparison"),
        ("dist(a) <=", 10, "a number (threshold"),
        ("F[0,1](dist(a) <= -0.2)", 18, "a number (threshold"),
    ],
)
def test_missing_threshold(text, position, expected):
    expect_error(text, position, expected)


@pytest.mark.parametrize(
    "text,position,reason",
    [
        ("F[0,1] F[0,2] dist(a) <= 1", 7, "F nested inside F"),
        ("F[0,1](dist(b) <= 1 & G[0,2] dist(a) <= 1)", 22, "G nested inside F"),
        ("G[0,1](dist(a) <= 1 U[0,1] dist(b) <= 1)", 20, "U nested inside G"),
        ("F[0,1] !(dist(a) <= 1 & dist(b) <= 1)", 7, "negation of a non-predicate"),
        ("!F[0,1](dist(a) <= 1)", 0, "negation of a non-predicate"),
        ("dist(a) <= 1", 0, "predicate outside a temporal operator"),
        ("F[0,1](dist(a) <= 1) & (dist(b) <= 1)", 24, "predicate outside a temporal operator"),
        ("F[0,1](dist(a) <= 1) and true", 25, "'true' outside a temporal operator"),
    ],
)
def test_fragment_errors_point_at_subformula(text, position, reason):
    err = expect_error(text, position, "fragment")
    assert reason in str(err)
    assert isinstance(err.__cause__, STLFragmentError)
    parse(text, fragment=False)  # valid full STL


def test_non_string_input():
    with pytest.raises(TypeError):
        parse(None)


# ---------------------------------------------------------------- round trip

names = st.one_of(
    st.sampled_from(["a", "home_pose", "F", "G", "U", "F_1", "true", "dist", "and", "not", "_"]),
    st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}", fullmatch=True),
)
distances = st.one_of(
    st.sampled_from([0.0, 0.2, 1.0, 10.0, 1e-3, 1e20, 5e-324]),
    st.floats(min_value=0.0, max_value=1e9, allow_nan=False, allow_infinity=False),
)
intervals = st.tuples(distances, distances).map(sorted)
predicates = st.builds(Predicate, names, st.sampled_from(["<=", "<", ">=", ">"]), distances)
state_formulas = st.recursive(
    st.one_of(st.just(TrueFormula()), predicates, predicates.map(Not)),
    lambda sub: st.lists(sub, min_size=2, max_size=3).map(tuple).map(And),
    max_leaves=4,
)


def _temporal(sub):
    return st.one_of(
        st.builds(lambda ab, c: Eventually(*ab, c), intervals, sub),
        st.builds(lambda ab, c: Always(*ab, c), intervals, sub),
        st.builds(lambda ab, l, r: Until(*ab, l, r), intervals, sub, sub),
        st.builds(Not, sub),
        st.lists(sub, min_size=2, max_size=3).map(tuple).map(And),
    )


full_formulas = st.recursive(
    st.one_of(st.just(TrueFormula()), predicates), _temporal, max_leaves=8
)
task_formulas = st.one_of(
    st.builds(lambda ab, c: Eventually(*ab, c), intervals, state_formulas),
    st.builds(lambda ab, c: Always(*ab, c), intervals, state_formulas),
    st.builds(lambda ab, l, r: Until(*ab, l, r), intervals, state_formulas, state_formulas),
)
fragment_formulas = st.one_of(
    task_formulas, st.lists(task_formulas, min_size=2, max_size=4).map(tuple).map(And)
)


@settings(max_examples=300, deadline=None)
@given(full_formulas)
def test_round_trip_full_stl(f):
    assert parse(str(f), fragment=False) == f


@settings(max_examples=200, deadline=None)
@given(fragment_formulas)
def test_round_trip_fragment(f):
    assert in_fragment(f)
    g = parse(str(f))
    assert g == f
    assert tasks(g) == (f.children if isinstance(f, And) else (f,))


def test_str_examples():
    assert str(parse(MISSION)) == MISSION
    assert str(Until(0, 2.5, near("a") & near("b"), Not(near("c")))) == (
        "(dist(a) <= 1 & dist(b) <= 1) U[0,2.5] !(dist(c) <= 1)"
    )
    assert str(Eventually(0, 1, Always(0, 1e-7, TrueFormula()))) == "F[0,1] G[0,1e-07] true"


@pytest.mark.parametrize("text, meant", [
    ("F[0,1] dist(a) <= 1 & dist(b) <= 2", "F[0,1](dist(a) <= 1 & dist(b) <= 2)"),
    ("dist(a) <= 1 U[0,5] dist(b) <= 1 & F[5,9] dist(c) <= 1",
     "(dist(a) <= 1 U[0,5] dist(b) <= 1) & F[5,9](dist(c) <= 1)"),
    ("G[0,9] dist(x) >= 1 & dist(y) >= 1 & F[0,4] dist(a) <= 1", "G[0,9](dist(x) >= 1 & dist(y) >= 1) & F[0,4](dist(a) <= 1)"),
])
def test_outside_the_fragment_the_error_suggests_the_parentheses(text, meant):
    with pytest.raises(STLParseError) as err:
        parse(text)
    assert f"did you mean {meant}?" in str(err.value)
    assert parse(meant) is not None  # the suggestion is in the fragment


@pytest.mark.parametrize("text", ["F[0,5] G[0,2] dist(a) <= 1", "dist(a) <= 1", "dist(x) >= 1 & F[0,4] dist(a) <= 1"])
def test_no_suggestion_where_no_reading_fits(text):
    with pytest.raises(STLParseError) as err:
        parse(text)
    message = str(err.value)
    assert "did you mean" not in message and "conjunction of F, G and U tasks" in message
    assert "fragment=False" not in message  # no scenario file can set it


def test_disjunction_and_implication_are_full_stl():
    """'|' (or 'or') and '->' parse with fragment=False: '&' binds tighter than '|', '|'
    than '->' (right-associative), and a -> b is !a | b."""
    a, b, c = (Predicate(q, "<=", 1.0) for q in "abc")
    assert parse("dist(a) <= 1 | dist(b) <= 1 & dist(c) <= 1", fragment=False) == Or((a, And((b, c))))
    assert parse("dist(a) <= 1 or dist(b) <= 1", fragment=False) == Or((a, b))
    assert parse("dist(a) <= 1 -> dist(b) <= 1 -> dist(c) <= 1", fragment=False) == Or((Not(a), Or((Not(b), c))))
    text = "F[0,5](dist(a) <= 1) | G[0,2](dist(b) <= 1)"
    assert parse(str(parse(text, fragment=False)), fragment=False) == parse(text, fragment=False)


@pytest.mark.parametrize("text, reason", [
    ("F[0,5](dist(a) <= 1) | F[0,3](dist(b) <= 1)", "disjunction ('|' or '->') of tasks"),
    ("F[0,5](dist(a) <= 1 | dist(b) <= 1)", "disjunction ('|' or '->') inside a task"),
    ("F[0,5](dist(a) <= 1 -> dist(b) <= 1)", "disjunction ('|' or '->') inside a task"),
])
def test_the_shield_refuses_disjunction_by_name(text, reason):
    with pytest.raises(STLParseError, match=re.escape(reason)):
        parse(text)
