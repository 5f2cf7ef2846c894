"""Regression: hand-edited soak-journal lines crashed ``soak.py --report`` or hid collisions.

A 3-entry ``ladder_counts`` gave an IndexError, ``"exception": 5`` an AttributeError,
``"exception": ""`` an IndexError, ``"seed": "1000000"`` a TypeError; ``collisions`` -3 on
one line and +3 on another reported 0 collisions; a NaN ``min_clearance`` was accepted.
Now every record is checked (types, counts >= 0 and consistent, no NaN) and a bad line is
named by its number (exit 2, no traceback)."""
import json
import math

import pytest

from stlcbf_gym import stress
from stlcbf_gym.cli import soak as soak_cli

ARGS = dict(dt=0.2, horizon_scale=0.3, seed_start=3_000_000)
CLI = ["--episodes", "3", "--workers", "1", "--dt", "0.2", "--horizon-scale", "0.3", "--seed-start", "3000000"]


@pytest.fixture(scope="module")
def journal_lines(tmp_path_factory):
    """The lines of a real 3-episode journal: header, then episodes on lines 2-4."""
    path = tmp_path_factory.mktemp("soak") / "journal.jsonl"
    stress.soak(3, workers=1, journal=path, **ARGS)
    return path.read_text().splitlines()


def _report(tmp_path, lines, capsys) -> tuple[int, str, str]:
    path = tmp_path / "journal.jsonl"
    path.write_text("\n".join(lines) + "\n")
    rc = soak_cli.main([*CLI, "--journal", str(path), "--report"])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _edit(lines, number, **changes):
    """A copy of ``lines`` with the record on line ``number`` (1-based) changed."""
    record = {**json.loads(lines[number - 1]), **changes}
    return [*lines[: number - 1], json.dumps(record), *lines[number:]]


def test_the_untouched_journal_reports(tmp_path, journal_lines, capsys):
    rc, out, _ = _report(tmp_path, journal_lines, capsys)
    episodes = [json.loads(line) for line in journal_lines[1:]]
    summary = json.loads(out.splitlines()[-1])
    assert rc in (0, 1) and summary["episodes"] == 3
    assert summary["collisions"] == sum(e["collisions"] for e in episodes)


CASES = {  # id: (changes to line 3, what the message must name)
    "ladder_counts_of_3": ({"ladder_counts": [1, 2, 3]}, "field 'ladder_counts'"),
    "exception_a_number": ({"exception": 5}, "field 'exception' = 5"),
    "exception_empty": ({"exception": ""}, "field 'exception' = ''"),
    "seed_a_string": ({"seed": "3000001"}, "field 'seed' = '3000001'"),
    "negative_collisions": ({"collisions": -3}, "field 'collisions' = -3"),
    "nan_min_clearance": ({"min_clearance": math.nan}, "field 'min_clearance' = nan"),
    "minus_inf_min_b": ({"min_b": -math.inf}, "field 'min_b' = -inf"),
    "nan_elapsed": ({"run_elapsed_s": math.nan}, "field 'run_elapsed_s' = nan"),
    "fractional_steps": ({"steps": 1.5}, "field 'steps' = 1.5"),
    "satisfied_a_string": ({"satisfied": "yes"}, "field 'satisfied' = 'yes'"),
    "bool_count": ({"solver_faults": True}, "field 'solver_faults' = True"),
    "more_collisions_than_steps": ({"collisions": 10**6}, "exceeds 'steps'"),
    "rungs_not_summing_to_steps": ({"ladder_counts": [0, 0, 0, 0]}, "sums to 0"),
    "policy_of_another_seed": ({"policy": "ram"}, "field 'policy' = 'ram'"),
    "misspelt_key": ({"colisions": 3}, "field 'colisions'"),
}


@pytest.mark.parametrize("case", CASES)
def test_a_bad_record_is_named_by_its_line(tmp_path, journal_lines, capsys, case):
    changes, named = CASES[case]
    rc, _, err = _report(tmp_path, _edit(journal_lines, 3, **changes), capsys)
    assert rc == 2 and "line 3 is not an episode record" in err and named in err, err
    assert "Traceback" not in err


def test_plus_and_minus_collisions_cannot_cancel(tmp_path, journal_lines, capsys):
    lines = _edit(_edit(journal_lines, 2, collisions=-3), 3, collisions=3)
    rc, out, err = _report(tmp_path, lines, capsys)
    assert rc == 2 and "line 2 is not an episode record" in err and "field 'collisions' = -3" in err, out + err


@pytest.mark.parametrize("line, named", [
    ("[]", "a JSON list, not an object"),
    ('{"policy": "random", "seed": [[[[', "not valid JSON"),
])
def test_a_line_that_is_not_a_record_is_named(tmp_path, journal_lines, capsys, line, named):
    rc, _, err = _report(tmp_path, [*journal_lines[:2], line, *journal_lines[3:]], capsys)
    assert rc == 2 and "line 3 is not an episode record" in err and named in err, err


def test_a_seed_recorded_twice_is_named(tmp_path, journal_lines, capsys):
    """A second clean line for a seed would replace (hide) the first one's counts."""
    seed = json.loads(journal_lines[1])["seed"]
    rc, _, err = _report(tmp_path, [*journal_lines, journal_lines[1]], capsys)
    assert rc == 2 and "line 5 is not an episode record" in err
    assert f"seed {seed} is already recorded on line 2" in err, err
