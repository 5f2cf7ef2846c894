"""STL formula trees for planar robot navigation.

A formula is an immutable tree of frozen dataclasses.  Predicates compare the
distance between the robot position ``p`` (metres, shape (2,)) and a named
place ``q`` with a threshold ``c`` (metres); their predicate function is
``h = c - ||p - q||`` for ``dist(q) <= c`` and ``h = ||p - q|| - c`` for
``dist(q) >= c`` (strict ``<`` / ``>`` give the same ``h``). A *literal* is a predicate or
its negation, ``h = s (c - ||p - q||)`` with a sign ``s`` (:func:`literal`); its value,
gradient and supremum (:func:`literal_value`, :func:`literal_slope`, :func:`literal_sup`)
are defined here once, for the predicates and for the mission's conjunctions alike.

The control synthesis (paper eq. (9), METHOD.md section 2) handles only the
fragment::

    psi ::= true | mu | !mu | psi & psi
    phi ::= G[a,b] psi | F[a,b] psi | psi U[a,b] psi | phi & phi

so a formula in the fragment is a conjunction of *tasks*, each a single
temporal operator over temporal-free formulas.  The tree itself (and the
robustness monitor) accept full STL with arbitrary nesting;
:func:`check_fragment` rejects what the barrier construction cannot handle.
Time bounds ``a``, ``b`` are seconds, relative to the time the enclosing
formula is evaluated at.
"""

from __future__ import annotations

import math
import re
from typing import ClassVar
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
COMPARISONS = ("<=", "<", ">=", ">")


class STLFragmentError(ValueError):
    """A formula is outside the fragment; ``node`` is the offending sub-formula."""

    def __init__(self, node: Formula, reason: str):
        super().__init__(f"{reason}: {node}")
        self.node = node
        self.reason = reason


def format_number(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` (``10.0`` -> ``'10'``)."""
    if x.is_integer() and abs(x) < 1e16:
        return str(int(x))
    return repr(x)


#: Within this distance (m) of a predicate's place the literal's gradient is regularised
#: (:func:`literal_slope`): the direction to the place is undefined at the cone's tip.
CENTRE_DISTANCE = 1e-12


def literal_value(sign, threshold, distance):
    """A distance literal's predicate function ``h = sign (threshold - distance)`` (m).

    ``sign`` is +1 for ``dist <= c`` and -1 for ``dist >= c`` (a negation flips it; see
    :func:`literal`). Floats or broadcasting arrays: the one definition that
    :class:`Predicate` and the mission's conjunctions (:class:`stlcbf_gym.core.tasks.Literals`) use.
    """
    return sign * (threshold - distance)


def literal_slope(sign, distance):
    """``slope = -sign / max(||p - q||, CENTRE_DISTANCE)`` (1/m): the gradient of
    :func:`literal_value` is ``slope * (p - q)``, the unit vector's ``-sign`` beyond
    :data:`CENTRE_DISTANCE`, shrinking to zero at the place (the cone's tip).

    A float for a float ``distance`` (no numpy call: the single robot's hot path), else
    an array of the broadcast shape of ``sign`` and ``distance``.
    """
    if isinstance(distance, float):
        return -sign / (distance if distance > CENTRE_DISTANCE else CENTRE_DISTANCE)
    return -np.asarray(sign) / np.maximum(distance, CENTRE_DISTANCE)


def literal_sup(sign, threshold):
    """sup of :func:`literal_value` over the plane (m): ``threshold`` for sign +1, +inf for -1."""
    return threshold if sign > 0 else math.inf


def _check_interval(a: float, b: float, symbol: str) -> tuple[float, float]:
    a, b = float(a) + 0.0, float(b) + 0.0  # + 0.0 turns -0.0 into 0.0
    if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a <= b):
        raise ValueError(
            f"invalid interval [{a!r}, {b!r}] for {symbol}: need finite 0 <= a <= b"
        )
    return a, b


class Formula(ABC):
    """Base class of all STL formulas."""

    @property
    @abstractmethod
    def horizon(self) -> float:
        """Seconds of signal after the evaluation time needed to decide the formula."""

    @abstractmethod
    def places(self) -> frozenset[str]:
        """Names of the places the formula's predicates refer to."""

    def __and__(self, other: Formula) -> And:
        return And((self, other))

    def __invert__(self) -> Not:
        return Not(self)


# Printing: operands of unary operators are bare only if they are unary
# themselves or `true`; operands of & and U are parenthesised unless unary or
# atomic.  This is stricter than the parser needs, for readability.
def _unary_operand(f: Formula) -> str:
    if isinstance(f, (TrueFormula, Not, Eventually, Always)):
        return str(f)
    return f"({f})"


def _binary_operand(f: Formula) -> str:
    if isinstance(f, (_Junction, Until)):
        return f"({f})"
    return str(f)


@dataclass(frozen=True)
class TrueFormula(Formula):
    """The constant ``true`` (robustness +inf)."""

    @property
    def horizon(self) -> float:
        return 0.0

    def places(self) -> frozenset[str]:
        return frozenset()

    def __str__(self) -> str:
        return "true"


@dataclass(frozen=True)
class Predicate(Formula):
    """``dist(place) op threshold``: op in ``<=, <, >=, >``, threshold in metres (>= 0)."""

    place: str
    op: str
    threshold: float

    def __post_init__(self):
        if not isinstance(self.place, str) or not NAME_RE.fullmatch(self.place):
            raise ValueError(
                f"invalid place name {self.place!r}: must match [A-Za-z_][A-Za-z0-9_]*"
            )
        if self.op not in COMPARISONS:
            raise ValueError(f"invalid comparison {self.op!r}: expected one of {COMPARISONS}")
        threshold = float(self.threshold) + 0.0
        if not (math.isfinite(threshold) and threshold >= 0.0):
            raise ValueError(f"invalid threshold {self.threshold!r}: need a finite distance >= 0")
        object.__setattr__(self, "threshold", threshold)

    @property
    def horizon(self) -> float:
        return 0.0

    def places(self) -> frozenset[str]:
        return frozenset((self.place,))

    @property
    def is_upper_bound(self) -> bool:
        """True for ``dist <= c`` / ``dist < c`` (stay close), False for ``>=`` / ``>``."""
        return self.op in ("<=", "<")

    @property
    def sign(self) -> float:
        """+1 for ``<=``/``<``, -1 for ``>=``/``>``: ``h = sign (c - ||p - q||)`` (:func:`literal_value`)."""
        return 1.0 if self.is_upper_bound else -1.0

    @property
    def h_opt(self) -> float:
        """sup of h over the plane (metres): ``c`` for ``<=``/``<``, +inf for ``>=``/``>``."""
        return literal_sup(self.sign, self.threshold)

    def place_position(self, places: Mapping[str, np.ndarray]) -> np.ndarray:
        """Position of this predicate's place from ``places`` (raises ValueError if unknown)."""
        if self.place not in places:
            raise ValueError(
                f"unknown place {self.place!r} in places; known places: {sorted(places)}"
            )
        return np.asarray(places[self.place], dtype=float)

    def h(self, positions: np.ndarray, places: Mapping[str, np.ndarray]) -> np.ndarray | float:
        """Predicate function (metres) at robot positions (N, 2) -> (N,), or (2,) -> float.

        ``places[place]`` has shape (2,), or (N, 2) for a place moving with the samples.
        """
        positions = np.asarray(positions, dtype=float)
        if positions.shape[-1:] != (2,) or positions.ndim > 2:
            raise ValueError(f"positions must have shape (2,) or (N, 2), got {positions.shape}")
        dist = np.linalg.norm(positions - self.place_position(places), axis=-1)
        h = literal_value(self.sign, self.threshold, dist)
        return float(h) if h.ndim == 0 else h

    def grad_h(self, position: np.ndarray, places: Mapping[str, np.ndarray]) -> np.ndarray:
        """dh/dp (dimensionless), shape (2,) for position (2,) or (N, 2) for (N, 2).

        ``-(p - q)/||p - q||`` for ``<=``/``<``, ``+(p - q)/||p - q||`` for ``>=``/``>``;
        zero at the place (:func:`literal_slope`).
        """
        diff = np.asarray(position, dtype=float) - self.place_position(places)
        return np.asarray(literal_slope(self.sign, np.linalg.norm(diff, axis=-1)))[..., None] * diff

    def __str__(self) -> str:
        return f"dist({self.place}) {self.op} {format_number(self.threshold)}"


@dataclass(frozen=True)
class Not(Formula):
    """Negation ``!child``."""

    child: Formula

    @property
    def horizon(self) -> float:
        return self.child.horizon

    def places(self) -> frozenset[str]:
        return self.child.places()

    def __str__(self) -> str:
        return "!" + _unary_operand(self.child)


@dataclass(frozen=True)
class _Junction(Formula):
    """An n-ary ``&`` or ``|``; nested children of the same kind are flattened, at least 2."""

    SYMBOL: ClassVar[str]
    children: tuple[Formula, ...]

    def __post_init__(self):
        flat: list[Formula] = []
        for child in self.children:
            if not isinstance(child, Formula):
                raise TypeError(f"{type(self).__name__} children must be Formula, got {type(child).__name__}")
            flat.extend(child.children if type(child) is type(self) else (child,))
        if len(flat) < 2:
            raise ValueError(f"{type(self).__name__} needs at least 2 children, got {len(flat)}")
        object.__setattr__(self, "children", tuple(flat))

    @property
    def horizon(self) -> float:
        return max(child.horizon for child in self.children)

    def places(self) -> frozenset[str]:
        return frozenset().union(*(child.places() for child in self.children))

    def __str__(self) -> str:
        return f" {self.SYMBOL} ".join(_binary_operand(child) for child in self.children)


@dataclass(frozen=True)
class And(_Junction):
    """n-ary conjunction (robustness: the minimum)."""

    SYMBOL: ClassVar[str] = "&"


@dataclass(frozen=True)
class Or(_Junction):
    """n-ary disjunction (robustness: the maximum); ``a -> b`` is read as ``!a | b``.
    Full STL only: the shield's fragment has no disjunction (the monitor evaluates it)."""

    SYMBOL: ClassVar[str] = "|"


@dataclass(frozen=True)
class _UnaryTemporal(Formula):
    """A unary temporal operator ``OP[a,b] child`` (seconds); ``SYMBOL`` names it."""

    SYMBOL: ClassVar[str]
    a: float
    b: float
    child: Formula

    def __post_init__(self):
        _set_interval(self, self.SYMBOL)

    @property
    def horizon(self) -> float:
        return self.b + self.child.horizon

    def places(self) -> frozenset[str]:
        return self.child.places()

    def __str__(self) -> str:
        return f"{self.SYMBOL}[{format_number(self.a)},{format_number(self.b)}]" + _spaced(self.child)


@dataclass(frozen=True)
class Eventually(_UnaryTemporal):
    """``F[a,b] child``: child holds at some time in [t+a, t+b] (seconds)."""

    SYMBOL: ClassVar[str] = "F"


@dataclass(frozen=True)
class Always(_UnaryTemporal):
    """``G[a,b] child``: child holds at every time in [t+a, t+b] (seconds)."""

    SYMBOL: ClassVar[str] = "G"


def _set_interval(node: Formula, symbol: str) -> None:
    """Validate and normalise a frozen node's ``a, b`` in place."""
    a, b = _check_interval(node.a, node.b, symbol)
    object.__setattr__(node, "a", a)
    object.__setattr__(node, "b", b)


@dataclass(frozen=True)
class Until(Formula):
    """``left U[a,b] right``: right holds at some t1 in [t+a, t+b], left on all of [t, t1]."""

    a: float
    b: float
    left: Formula
    right: Formula

    def __post_init__(self):
        _set_interval(self, "U")

    @property
    def horizon(self) -> float:
        return self.b + max(self.left.horizon, self.right.horizon)

    def places(self) -> frozenset[str]:
        return self.left.places() | self.right.places()

    def __str__(self) -> str:
        interval = f"U[{format_number(self.a)},{format_number(self.b)}]"
        return f"{_binary_operand(self.left)} {interval} {_binary_operand(self.right)}"


def _spaced(child: Formula) -> str:
    text = _unary_operand(child)
    return text if text.startswith("(") else " " + text


_SYMBOLS = {Eventually: "F", Always: "G", Until: "U"}


def _check_state_formula(f: Formula, outer: Formula) -> None:
    """Check that ``f`` is a psi (temporal-free) formula inside the task ``outer``."""
    if isinstance(f, (TrueFormula, Predicate)):
        return
    if isinstance(f, Not):
        if isinstance(f.child, Predicate):
            return
        raise STLFragmentError(f, "negation of a non-predicate (only !(dist(...) op c) is allowed)")
    if isinstance(f, And):
        for child in f.children:
            _check_state_formula(child, outer)
        return
    if isinstance(f, Or):
        raise STLFragmentError(f, "disjunction ('|' or '->') inside a task")
    raise STLFragmentError(f, f"{_SYMBOLS[type(f)]} nested inside {_SYMBOLS[type(outer)]}")


def _top_level_reason(f: Formula) -> str:
    if isinstance(f, Or):
        return "disjunction ('|' or '->') of tasks"
    if isinstance(f, Predicate):
        return "predicate outside a temporal operator at top level"
    if isinstance(f, TrueFormula):
        return "'true' outside a temporal operator at top level"
    if isinstance(f.child, Predicate):
        return "negated predicate outside a temporal operator at top level"
    return "negation of a non-predicate at top level"


def literal(f: Formula) -> tuple[Predicate, float]:
    """The predicate of a literal ``mu`` or ``!mu`` and the sign of its predicate function
    (:func:`literal_value`): ``mu``'s :attr:`Predicate.sign`, flipped by the negation.

    Raises:
        ValueError: ``f`` is not a literal.
    """
    if isinstance(f, Predicate):
        return f, f.sign
    if isinstance(f, Not) and isinstance(f.child, Predicate):
        return f.child, -f.child.sign
    raise ValueError(f"{f} is not a literal: expected dist(place) op c or its negation")


def check_fragment(formula: Formula) -> None:
    """Raise :class:`STLFragmentError` if ``formula`` is outside the paper's fragment."""
    for task in formula.children if isinstance(formula, And) else (formula,):
        if isinstance(task, (Eventually, Always)):
            _check_state_formula(task.child, task)
        elif isinstance(task, Until):
            _check_state_formula(task.left, task)
            _check_state_formula(task.right, task)
        else:
            raise STLFragmentError(task, _top_level_reason(task))


def suggest_fragment(formula: Formula) -> Formula | None:
    """A formula in the fragment that the text most likely meant, or None.

    Two readings of the precedence trip users up: ``U`` binds weaker than ``&``, so
    ``a U[..] b & F[..] c`` is ``a U[..] (b & F[..] c)`` (meant: ``(a U[..] b) & F[..] c``);
    and a temporal operator takes only the next operand, so ``F[..] a & b`` is
    ``(F[..] a) & b`` (meant: ``F[..](a & b)``). Both are rewritten; the result is
    returned only if it lies in the fragment."""
    def split_until(node: Formula) -> tuple[Formula, ...]:
        if isinstance(node, Until) and isinstance(node.right, And):
            state = [c for c in node.right.children if not _temporal(c)]
            rest = [c for c in node.right.children if _temporal(c)]
            if state and rest:
                right = state[0] if len(state) == 1 else And(tuple(state))
                return (Until(node.a, node.b, node.left, right), *(c for r in rest for c in split_until(r)))
        return (node,)

    children = [c for child in (formula.children if isinstance(formula, And) else (formula,))
                for c in split_until(child)]
    merged: list[Formula] = []
    for child in children:
        if _temporal(child):
            merged.append(child)
        elif merged and isinstance(merged[-1], (Eventually, Always)):  # F[..] a & b: meant F[..](a & b)
            last = merged[-1]
            merged[-1] = type(last)(last.a, last.b, And((last.child, child)))
        else:
            return None  # a state formula that belongs to no task: no guess
    fixed = merged[0] if len(merged) == 1 else And(tuple(merged))
    return fixed if fixed != formula and in_fragment(fixed) else None


def _temporal(node: Formula) -> bool:
    return isinstance(node, (Eventually, Always, Until))


def in_fragment(formula: Formula) -> bool:
    """True if ``formula`` is in the paper's fragment (see module docstring)."""
    try:
        check_fragment(formula)
    except STLFragmentError:
        return False
    return True


def tasks(formula: Formula) -> tuple[Eventually | Always | Until, ...]:
    """The temporal tasks of a fragment formula, in written order (checks the fragment)."""
    check_fragment(formula)
    return formula.children if isinstance(formula, And) else (formula,)
