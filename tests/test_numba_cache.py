"""The package's numba cache is kept per version of its sources
(:mod:`stlcbf_gym.numba_cache`): numba alone keeps a cached kernel whose callee in another
module was edited, and a process that imported the old sources must not hand its
kernels to later ones."""
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numba

from stlcbf_gym import numba_cache

CALLER = """
import numba
from .callee import value

@numba.njit(cache=True)
def twice():
    return 2 * value()
"""
CALLEE = """
import numba

@numba.njit(cache=True)
def value():
    return {}
"""


def script(root: Path, guarded: bool, wait: bool = False) -> str:
    """A fresh interpreter's ``pkg.caller.twice()`` (after :func:`numba_cache.refresh` of pkg;
    with ``wait``, imported first and called after a line on stdin)."""
    return textwrap.dedent(f"""
        import sys
        from pathlib import Path
        sys.path.insert(0, {str(root)!r})
        from stlcbf_gym.numba_cache import refresh
        if {guarded}:
            refresh(Path({str(root / "pkg")!r}))
        from pkg.caller import twice
        if {wait}:
            print("imported", flush=True)
            sys.stdin.readline()
        print(twice(), flush=True)
    """)


def run_twice(root: Path, guarded: bool) -> int:
    done = subprocess.run([sys.executable, "-c", script(root, guarded)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return int(done.stdout.split()[-1])


def package(root: Path, value: int) -> None:
    (root / "pkg").mkdir(parents=True, exist_ok=True)
    (root / "pkg" / "__init__.py").write_text("")
    (root / "pkg" / "caller.py").write_text(CALLER)
    (root / "pkg" / "callee.py").write_text(CALLEE.format(value))


def test_an_edited_callee_is_compiled_afresh(tmp_path):
    plain, guarded = tmp_path / "plain", tmp_path / "guarded"
    for root, guard in ((plain, False), (guarded, True)):
        package(root, 1)
        assert run_twice(root, guard) == 2  # compiled and cached
        package(root, 5)  # the callee edited, the caller's file not
    assert run_twice(plain, False) == 2, "numba now tracks callees in other files: numba_cache may be unneeded"
    assert run_twice(guarded, True) == 10
    assert run_twice(guarded, True) == 10  # from the new cache
    assert len(list((guarded / "pkg" / "__pycache__").glob(f"{numba_cache.PREFIX}*"))) == 1  # the old one deleted


def test_a_process_of_the_old_sources_does_not_hand_on_its_kernels(tmp_path):
    """A imports, the callee is edited, B imports, then A compiles (the old callee in its
    memory) and caches: C, started after, must compile from the new sources."""
    package(tmp_path, 1)
    a = subprocess.Popen([sys.executable, "-c", script(tmp_path, True, wait=True)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert a.stdout.readline().strip() == "imported"
        time.sleep(0.05)
        package(tmp_path, 5)
        assert run_twice(tmp_path, True) == 10  # B
        out, err = a.communicate("go\n", timeout=120)
        assert out.split()[-1] == "2", err  # A runs what it imported
    finally:
        a.kill()
    assert run_twice(tmp_path, True) == 10  # C


def test_the_package_caches_in_the_folder_of_its_sources():
    folder = Path(numba.config.CACHE_DIR)
    assert folder.name == numba_cache.PREFIX + numba_cache.sources_digest()[:16]
    assert folder.parent in (numba_cache.PACKAGE / "__pycache__",) or "NUMBA_CACHE_DIR" in __import__("os").environ
