"""Regression: the STL tokenizer's ``\\d`` and ``float()`` take the digits of every script,
so ``F[0,１０]`` (full-width) read as ``F[0,10]`` and ``dist(a) <= ٠.٢`` (Arabic-Indic) as
``<= 0.2``. Numbers are ASCII digits only now; others are refused at their position,
with a hint."""
import pytest

import stlcbf_gym as sg
from stlcbf_gym.stl import STLParseError, parse

from helpers import broken  # noqa: E402  (the scenario-mutation helper)

CASES = [  # (text, position of the first non-ASCII digit)
    ("F[0,１０](dist(a) <= 0.2)", 4),               # full-width
    ("F[٠,10](dist(a) <= 0.2)", 2),                 # Arabic-Indic
    ("F[0,10](dist(a) <= ०.2)", 19),                # Devanagari
    ("G[0,10](dist(a) >= 1) U[0,２] true", 26),     # full-width, in U's interval
]


@pytest.mark.parametrize("text,position", CASES)
def test_non_ascii_digits_are_refused_at_their_position(text, position):
    with pytest.raises(STLParseError, match=r"numbers are written with the ASCII digits 0-9") as err:
        parse(text, fragment=False)
    assert err.value.position == position


def test_a_scenario_formula_with_full_width_digits_is_refused_by_field():
    msg = broken(lambda d: d.__setitem__("formula", "F[0,１０](dist(home_pose) <= 0.2)"))
    assert "field 'formula': position 4: expected a number (end of the F interval) but found '１０'" in msg

