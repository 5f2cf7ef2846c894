"""The one rule for names that become a file or folder name (scenario names, run names).

A scenario's ``name`` is part of ``agents/evaluate.py``'s default ``--out``
(``results/<name>_<controller>_<mode>``) and a training config's ``name`` is the run folder
``runs/<name>``. Either must stay one path component inside its parent folder: no ``/``
or ``\\``, not ``.`` or ``..``, no NUL or other control character, and short enough that
the folder name built from it stays far below the 255-byte limit of common file systems
(:data:`MAX_NAME_LENGTH`).
"""
from __future__ import annotations

import re

MAX_NAME_LENGTH = 100  # characters; leaves room for the suffixes (e.g. "_nominal_adaptive") within 255 bytes
NAME_RULE = (f"1 to {MAX_NAME_LENGTH} characters from letters, digits, '_', '.' or '-' (ASCII), "
             "not '.' or '..'")
_NAME = re.compile(rf"[A-Za-z0-9_.-]{{1,{MAX_NAME_LENGTH}}}")


def is_safe_name(name: object) -> bool:
    """True if ``name`` is a str that is one safe path component under :data:`NAME_RULE`."""
    return isinstance(name, str) and name not in (".", "..") and _NAME.fullmatch(name) is not None
