"""Recursive-descent parser for STL formulas written as text.

Grammar, lowest precedence first::

    formula   := implies END
    implies   := disj [ '->' implies ]                (right-associative; a -> b is !a | b)
    disj      := until { ('|' | 'or') until }
    until     := conj [ 'U' interval until ]          (right-associative)
    conj      := unary { ('&' | 'and') unary }
    unary     := ('!' | 'not') unary
               | ('F' | 'G') interval unary
               | primary
    primary   := '(' implies ')' | 'true' | 'dist' '(' NAME ')' CMP NUMBER
    interval  := '[' NUMBER ',' NUMBER ']'             (0 <= a <= b, seconds)
    CMP       := '<=' | '<' | '>=' | '>'
    NAME      := [A-Za-z_][A-Za-z0-9_]*
    NUMBER    := ASCII digits 0-9 with optional fraction and exponent (1, 0.2, .5, 1e-3)

So ``F[0,1] dist(a) <= 1 & dist(b) <= 2`` is ``(F[0,1] dist(a) <= 1) & dist(b) <= 2``,
``a & b U[0,1] c`` is ``(a & b) U[0,1] c`` and ``a U[0,1] b U[0,2] c`` is
``a U[0,1] (b U[0,2] c)``; ``a | b & c`` is ``a | (b & c)``. Disjunction and implication
are full STL (for the monitor, ``fragment=False``): the shield's fragment has neither.  ``F``, ``G`` and ``U`` are keywords only when followed by
``[``; inside ``dist(...)`` any NAME is a place (``dist(F_1)``, ``dist(U)``).
Whitespace is free.  Numbers carry no sign: bounds and thresholds are >= 0.  Digits are
ASCII only: ``float()`` and regular expressions' ``\\d`` also take other scripts' digits
(``F[0,１０]`` would read as ``F[0,10]``); those are refused instead.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .formula import (
    COMPARISONS,
    Always,
    And,
    Eventually,
    Formula,
    Not,
    Or,
    Predicate,
    STLFragmentError,
    TrueFormula,
    Until,
    check_fragment,
    format_number,
    suggest_fragment,
)

_TOKEN_RE = re.compile(
    r"(?P<space>\s+)"
    r"|(?P<number>(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<punct><=|>=|->|[<>()\[\],&!|])"
    r"|(?P<unknown>[^\sA-Za-z0-9_()\[\],&!.]+|.)",
    re.DOTALL,
)

_UNSUPPORTED = {
    "=>": "write implication as '->'",
}


#: Deepest nesting of operators and parentheses a formula may have (the parser and the
#: tree's walks are recursive; missions need a handful of levels).
MAX_DEPTH = 100


class STLParseError(ValueError):
    """Syntax error at 0-based character ``position`` of ``text``; ``expected`` says what fits there."""

    def __init__(self, text: str, position: int, expected: str, detail: str):
        line_start = text.rfind("\n", 0, position) + 1
        line_end = text.find("\n", position)
        line = text[line_start : None if line_end < 0 else line_end].replace("\t", " ")
        caret = " " * (position - line_start) + "^"
        super().__init__(f"position {position}: {detail}\n  {line}\n  {caret}")
        self.text = text
        self.position = position
        self.expected = expected


@dataclass(frozen=True)
class _Token:
    kind: str  # 'number', 'name', 'punct', 'unknown' or 'end'
    text: str
    position: int

    def describe(self) -> str:
        return "end of input" if self.kind == "end" else f"'{self.text}'"


def _tokenize(text: str) -> list[_Token]:
    tokens = []
    for match in _TOKEN_RE.finditer(text):
        if match.lastgroup != "space":
            tokens.append(_Token(match.lastgroup, match.group(), match.start()))
    tokens.append(_Token("end", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.tokens = _tokenize(text)
        self.index = 0
        self.depth = 0
        self.positions: dict[int, int] = {}  # id(node) -> position of its operator/atom (not And)

    # -- token helpers -------------------------------------------------------
    def peek(self, offset: int = 0) -> _Token:
        return self.tokens[min(self.index + offset, len(self.tokens) - 1)]

    def advance(self) -> _Token:
        token = self.peek()
        self.index += 1
        return token

    def at(self, text: str) -> bool:
        token = self.peek()
        return token.kind in ("punct", "name") and token.text == text

    def at_keyword(self, name: str) -> bool:
        """``name`` followed by ``[`` (temporal operators)."""
        nxt = self.peek(1)
        return self.at(name) and nxt.kind == "punct" and nxt.text == "["

    def fail(self, token: _Token, expected: str, hint: str = "") -> STLParseError:
        if not hint and token.kind != "end":
            hint = _UNSUPPORTED.get(token.text, "")
        detail = f"expected {expected} but found {token.describe()}"
        return STLParseError(self.text, token.position, expected, detail + (f" ({hint})" if hint else ""))

    def expect(self, text: str, hint: str = "") -> _Token:
        if not self.at(text):
            raise self.fail(self.peek(), f"'{text}'", hint)
        return self.advance()

    def number(self, what: str) -> tuple[float, _Token]:
        token = self.peek()
        if token.kind != "number":
            hint = f"{what} must be >= 0" if token.text in ("-", "+") else ""
            if any(ch.isdigit() and not ch.isascii() for ch in token.text):  # e.g. full-width digits
                hint = "numbers are written with the ASCII digits 0-9"
            raise self.fail(token, f"a number ({what})", hint)
        value = float(token.text)
        if not math.isfinite(value):
            raise self.fail(token, f"a finite number ({what})")
        return value, self.advance()

    def nest(self, token: _Token) -> None:
        """One level deeper (an operator or a parenthesis); the tree's recursive walks stay shallow."""
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise STLParseError(self.text, token.position, "a less deeply nested formula",
                                f"the formula nests deeper than {MAX_DEPTH} levels of operators and parentheses")

    def record(self, node: Formula, position: int) -> Formula:
        self.positions.setdefault(id(node), position)
        return node

    # -- grammar ---------------------------------------------------------------
    def formula(self) -> Formula:
        node = self.implies()
        token = self.peek()
        if token.kind != "end":
            hint = "unbalanced parenthesis: no matching '('" if token.text == ")" else ""
            raise self.fail(token, "'&', '|', '->', 'U[a,b]' or end of input", hint)
        return node

    def implies(self) -> Formula:
        left = self.disj()
        if not self.at("->"):
            return left
        operator = self.advance()
        self.nest(operator)
        node = self.record(Or((self.record(Not(left), operator.position), self.implies())), operator.position)
        self.depth -= 1
        return node

    def disj(self) -> Formula:
        first = self.peek()
        children = [self.until()]
        while self.at("|") or self.at("or"):
            self.advance()
            children.append(self.until())
        return children[0] if len(children) == 1 else self.record(Or(tuple(children)), first.position)

    def until(self) -> Formula:
        left = self.conj()
        if not self.at_keyword("U"):
            return left
        operator = self.advance()
        a, b = self.interval("U")
        self.nest(operator)
        node = self.record(Until(a, b, left, self.until()), operator.position)
        self.depth -= 1
        return node

    def conj(self) -> Formula:
        children = [self.unary()]
        while self.at("&") or self.at("and"):
            self.advance()
            children.append(self.unary())
        return children[0] if len(children) == 1 else And(tuple(children))

    def unary(self) -> Formula:
        token = self.peek()
        if self.at("!") or self.at("not"):
            self.advance()
            self.nest(token)
            node = self.record(Not(self.unary()), token.position)
        elif self.at_keyword("F") or self.at_keyword("G"):
            self.advance()
            a, b = self.interval(token.text)
            cls = Eventually if token.text == "F" else Always
            self.nest(token)
            node = self.record(cls(a, b, self.unary()), token.position)
        else:
            return self.primary()
        self.depth -= 1
        return node

    def primary(self) -> Formula:
        token = self.peek()
        if self.at("("):
            self.advance()
            self.nest(token)
            node = self.implies()
            self.expect(")", f"to close '(' at position {token.position}")
            self.depth -= 1
            return node
        if self.at("true"):
            self.advance()
            return self.record(TrueFormula(), token.position)
        if self.at("dist"):
            self.advance()
            return self.record(self.predicate(), token.position)
        hint = "true, dist(NAME) <= c, !, not, F[a,b], G[a,b] or '('"
        if token.kind == "name" and self.peek(1).text == "[":
            hint = f"unknown temporal operator '{token.text}'; use F[a,b], G[a,b] or U[a,b]"
        elif token.text in ("F", "G"):
            hint = f"'{token.text}' needs an interval: {token.text}[a,b]"
        raise self.fail(token, "a formula", hint)

    def predicate(self) -> Predicate:
        self.expect("(", "dist takes a place name: dist(NAME)")
        name = self.peek()
        if name.kind != "name":
            raise self.fail(name, "a place name")
        self.advance()
        self.expect(")")
        op = self.peek()
        if op.kind != "punct" or op.text not in COMPARISONS:
            raise self.fail(op, "a comparison ('<=', '<', '>=' or '>')")
        self.advance()
        threshold, _ = self.number("threshold in metres")
        return Predicate(name.text, op.text, threshold)

    def interval(self, symbol: str) -> tuple[float, float]:
        self.expect("[")
        a, _ = self.number(f"start of the {symbol} interval")
        self.expect(",", f"an interval is {symbol}[a,b]")
        b, b_token = self.number(f"end of the {symbol} interval")
        if b < a:
            raise self.fail(
                b_token,
                f"an interval end >= {format_number(a)}",
                f"interval [{format_number(a)},{format_number(b)}] of {symbol} is empty",
            )
        self.expect("]", f"an interval is {symbol}[a,b]")
        return a, b


def parse(text: str, fragment: bool = True) -> Formula:
    """Parse STL ``text`` into a :class:`Formula` tree.

    With ``fragment=True`` (default) the result must lie in the paper's fragment
    (see :mod:`stlcbf_gym.stl.formula`); ``fragment=False`` accepts full STL
    (nested temporal operators), e.g. for the monitor.  Raises
    :class:`STLParseError` (a ValueError) naming the position and what was expected.
    """
    if not isinstance(text, str):
        raise TypeError(f"text must be str, got {type(text).__name__}")
    if not text.strip():
        raise STLParseError(text, 0, "a formula", "expected a formula but found an empty string")
    parser = _Parser(text)
    node = parser.formula()
    if fragment:
        try:
            check_fragment(node)
        except STLFragmentError as err:
            fix = suggest_fragment(node)
            hint = (f"did you mean {fix}? (U binds weaker than &; F, G take the next operand only)" if fix is not None
                    else "the shield enforces a conjunction of F, G and U tasks over distance predicates")
            raise STLParseError(
                text,
                parser.positions[id(err.node)],
                "a formula in the STL fragment",
                f"{err.reason}; outside the STL fragment: {hint}",
            ) from err
    return node
