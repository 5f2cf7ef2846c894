"""The package's numba cache is dropped when any of its sources changes
(:mod:`stlcbf_gym.numba_cache`): numba alone keeps a cached kernel whose callee in another
module was edited."""
import subprocess
import sys
import textwrap
from pathlib import Path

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


def run_twice(root: Path, refresh: bool) -> int:
    """``pkg.caller.twice()`` in a fresh interpreter (after :func:`numba_cache.refresh` of pkg)."""
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        sys.path.insert(0, {str(root)!r})
        from stlcbf_gym.numba_cache import refresh
        if {refresh}:
            refresh(Path({str(root / "pkg")!r}), Path({str(root / "pkg" / "__pycache__" / "stamp")!r}))
        from pkg.caller import twice
        print(twice())
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return int(done.stdout.split()[-1])


def package(root: Path, value: int) -> None:
    (root / "pkg").mkdir(exist_ok=True)
    (root / "pkg" / "__init__.py").write_text("")
    (root / "pkg" / "caller.py").write_text(CALLER)
    (root / "pkg" / "callee.py").write_text(CALLEE.format(value))


def test_an_edited_callee_is_compiled_afresh(tmp_path):
    plain, guarded = tmp_path / "plain", tmp_path / "guarded"
    for root, refresh in ((plain, False), (guarded, True)):
        root.mkdir()
        package(root, 1)
        assert run_twice(root, refresh) == 2  # compiled and cached
        package(root, 5)  # the callee edited, the caller's file not
    assert run_twice(plain, False) == 2, "numba now tracks callees in other files: numba_cache may be unneeded"
    assert run_twice(guarded, True) == 10
    assert run_twice(guarded, True) == 10  # from the new cache


def test_refresh_deletes_the_cache_only_when_the_sources_change(tmp_path):
    pkg, stamp = tmp_path / "pkg", tmp_path / "pkg" / "__pycache__" / "stamp"
    package(tmp_path, 1)
    cache = pkg / "__pycache__" / "caller.twice-5.py311.nbi"
    cache.parent.mkdir()
    cache.write_text("cached")
    assert numba_cache.refresh(pkg, stamp)  # no stamp yet: dropped
    assert not cache.exists() and stamp.read_text() == numba_cache.sources_digest(pkg)
    cache.write_text("cached")
    assert not numba_cache.refresh(pkg, stamp) and cache.exists()  # the same sources: kept
    (pkg / "callee.py").write_text(CALLEE.format(2))
    assert numba_cache.refresh(pkg, stamp) and not cache.exists()


def test_the_package_is_stamped_with_its_sources():
    assert numba_cache.STAMP.read_text() == numba_cache.sources_digest()
