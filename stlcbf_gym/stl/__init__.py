"""Signal Temporal Logic: formula trees, a text parser and a robustness monitor.

The control synthesis uses the paper's fragment (see :mod:`.formula`)::

    psi ::= true | mu | !mu | psi & psi
    phi ::= G[a,b] psi | F[a,b] psi | psi U[a,b] psi | phi & phi

where ``mu`` is a distance predicate ``dist(place) op c``.  :func:`parse` reads
the text form (checking the fragment unless ``fragment=False``); :func:`tasks`
splits a fragment formula into its temporal tasks; :mod:`.monitor` computes the
standard robustness on a sampled trajectory for any STL formula.
"""

from .formula import (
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
    in_fragment,
    tasks,
)
from .monitor import TIME_TOL, robustness, robustness_signal, satisfaction_time
from .parser import STLParseError, parse

__all__ = [
    "Always",
    "And",
    "Eventually",
    "Formula",
    "Not",
    "Or",
    "Predicate",
    "STLFragmentError",
    "STLParseError",
    "TIME_TOL",
    "TrueFormula",
    "Until",
    "check_fragment",
    "in_fragment",
    "parse",
    "robustness",
    "robustness_signal",
    "satisfaction_time",
    "tasks",
]
