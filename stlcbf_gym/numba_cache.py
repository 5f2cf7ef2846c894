"""Numba's on-disk cache of this package's kernels, dropped whole when any source changes.

The compiled kernels are cached (``numba.njit(cache=True)``) beside their modules, in
``__pycache__``. Numba invalidates a cached kernel when its *own* file changes, but not
when a function it calls from another module does (a documented limitation): after an
edit to ``core/rows.py``, ``core/shield.py``'s cached ``_accept`` would go on running the
old ``robot_violation``, silently. So at import (:func:`refresh`, from the package's
``__init__`` before any kernel can run) the package's sources are hashed, and when the
hash differs from the one stamped in ``stlcbf_gym/__pycache__`` every cache file of the
package (``*.nbi``, ``*.nbc``) is deleted before the new stamp is written: after any edit
all kernels compile afresh, once. A read-only install (its files change only by a
reinstall, which numba's own check catches) is left alone. Caches that ``NUMBA_CACHE_DIR``
puts elsewhere are not covered.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

PACKAGE = Path(__file__).resolve().parent
#: The stamp: the sha256 of the sources (and numba's version) the cached kernels were compiled from.
STAMP = PACKAGE / "__pycache__" / "numba-sources.sha256"


def sources_digest(package: Path = PACKAGE) -> str:
    """sha256 (hex) of every ``.py`` file of ``package`` (names relative to it, and
    contents) and of numba's version."""
    digest = hashlib.sha256(f"numba=={numba.__version__}".encode())
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def refresh(package: Path = PACKAGE, stamp: Path = STAMP) -> bool:
    """Delete ``package``'s numba cache files unless ``stamp`` holds the digest of its
    current sources; then stamp it. True if the cache was dropped. Never raises for a
    folder it cannot write (nothing is cached there then, or nothing changes)."""
    digest = sources_digest(package)
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:  # no stamp yet (a fresh checkout, or caches from before stamps)
        pass
    try:
        for cached in (*package.rglob("__pycache__/*.nbi"), *package.rglob("__pycache__/*.nbc")):
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        staged = stamp.with_name(f"{stamp.name}.{os.getpid()}")
        staged.write_text(digest)
        os.replace(staged, stamp)  # whole or not at all, for processes starting side by side
    except OSError:
        return False
    return True
