"""The safety filter: QP assembly, OSQP backend and infeasibility ladder (no Gymnasium import)."""
from .backend import QPBackend, QPResult
from .constraints import ConstraintSet
from .filter import MODES, SafetyFilter

__all__ = ["ConstraintSet", "MODES", "QPBackend", "QPResult", "SafetyFilter"]
