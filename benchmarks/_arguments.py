"""Argument checks shared by the benchmark scripts (a helper module, not a benchmark).

A bad value is refused by its flag's name with ``parser.error`` (the usage line, the
message, exit status 2, no traceback) before any work starts, as the package's command
lines (:mod:`stlcbf_gym.cli`) do. The scripts run as ``python benchmarks/NAME.py``, whose
folder is on ``sys.path``, so they ``from _arguments import ...``.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path


def _values(args: argparse.Namespace, flag: str) -> tuple[object, list]:
    value = getattr(args, flag.lstrip("-").replace("-", "_"))
    return value, list(value) if isinstance(value, (list, tuple)) else [value]


def _shown(value) -> str:
    return " ".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)


def at_least(parser: argparse.ArgumentParser, args: argparse.Namespace, minimum: int, *flags: str) -> None:
    """``parser.error`` unless each of ``flags`` (``"--sizes"``; every value of an
    ``nargs`` flag; None is left alone) is ``>= minimum``."""
    for flag in flags:
        value, values = _values(args, flag)
        if any(v is not None and not v >= minimum for v in values):
            each = " each" if isinstance(value, (list, tuple)) else ""
            parser.error(f"{flag} must be >= {minimum}{each}, got {_shown(value)}")


def positive(parser: argparse.ArgumentParser, args: argparse.Namespace, *flags: str, unit: str = "") -> None:
    """``parser.error`` unless each of ``flags`` is a finite number > 0 (``unit``, e.g.
    ``" s"``, follows the bound in the message); None is left alone."""
    for flag in flags:
        value, values = _values(args, flag)
        if any(v is not None and not 0 < v < math.inf for v in values):
            parser.error(f"{flag} must be a finite number > 0{unit}, got {_shown(value)}")


def output_file(parser: argparse.ArgumentParser, flag: str, path: Path, suffix: str, what: str) -> None:
    """``parser.error`` unless ``path`` ends in ``suffix`` (``".gif"``; any case), its
    folder exists and it is not a folder: checked before the run, not after it."""
    if path.suffix.lower() != suffix:
        parser.error(f"{flag} {path}: {what} is written as {suffix[1:].upper()}; "
                     f"give a file name that ends in {suffix}")
    if not path.parent.absolute().is_dir():
        parser.error(f"{flag} {path}: the folder {path.parent} does not exist")
    if path.is_dir():
        parser.error(f"{flag} {path}: a folder of that name exists")
