"""Numba's on-disk cache of this package's kernels, kept per version of the sources.

The compiled kernels are cached (``numba.njit(cache=True)``). Numba invalidates a cached
kernel when its *own* file changes, but not when a function it calls from another module
does (a documented limitation): after an edit to ``core/rows.py``, ``core/shield.py``'s
cached ``_accept`` would go on running the old ``robot_violation``, silently. So at
import (:func:`refresh`, from the package's ``__init__``, before any kernel is defined)
the package's sources are hashed and numba's cache folder is set to one named by that
hash, ``stlcbf_gym/__pycache__/stlcbf_gym-numba-<hash>`` (or inside ``NUMBA_CACHE_DIR``
where that is set): code from other sources is never read, not even what a process that
imported the old sources compiles and writes after the edit (its folder is the old
one's). Folders of other hashes are deleted, and so are the cache files numba kept beside
the modules before this. After any edit all kernels compile afresh, once (about 30 s).

``numba.config.CACHE_DIR`` is process-wide: other packages' kernels decorated after this
import are cached in the same folder (and compiled afresh after an edit here). A
read-only install, where the folder cannot be made, falls back to numba's own places (its
files change only by a reinstall, which numba's own check catches).
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numba

PACKAGE = Path(__file__).resolve().parent
#: The cache folders' prefix (the sources' hash follows).
PREFIX = "stlcbf_gym-numba-"


def sources_digest(package: Path = PACKAGE) -> str:
    """sha256 (hex) of every ``.py`` file of ``package`` (names relative to it, and
    contents) and of numba's version."""
    digest = hashlib.sha256(f"numba=={numba.__version__}".encode())
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def refresh(package: Path = PACKAGE, base: Path | None = None) -> Path:
    """Point numba's cache at the folder of ``package``'s current sources (inside ``base``:
    ``NUMBA_CACHE_DIR`` if set, else ``package/__pycache__``), delete the folders of other
    sources and the cache files beside the modules; return the folder. Never raises for
    a folder it cannot write."""
    if base is None:  # the user's NUMBA_CACHE_DIR (numba.config's may be an earlier refresh's)
        base = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else package / "__pycache__"
    folder = base / f"{PREFIX}{sources_digest(package)[:16]}"
    try:
        for old in base.glob(f"{PREFIX}*"):
            if old != folder:
                shutil.rmtree(old, ignore_errors=True)
        for cached in (*package.rglob("__pycache__/*.nbi"), *package.rglob("__pycache__/*.nbc")):
            cached.unlink(missing_ok=True)  # numba's in-tree files (never written while the folder is set)
    except OSError:
        pass
    numba.config.CACHE_DIR = str(folder)
    return folder
