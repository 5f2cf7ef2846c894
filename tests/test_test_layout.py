"""Test files share code through helper modules (``tests/helpers.py``, ``tests/qp_helpers.py``,
``tests/core_replay.py``, ``tests/reference_mission.py``), never by importing another test file or conftest."""
import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_no_test_file_imports_a_test_file_or_conftest():
    offenders = {}
    for path in sorted(TESTS.rglob("*.py")):
        bad = sorted(m for m in _imported_modules(path) if m.startswith("test_") or m == "conftest")
        if bad:
            offenders[str(path.relative_to(TESTS))] = bad
    assert not offenders, f"import helpers (tests/helpers.py), not tests or conftest: {offenders}"
