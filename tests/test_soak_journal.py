"""The soak's journal (``benchmarks/soak.py --journal``): a long soak survives an interrupt.

Checked against an uninterrupted run of the same seeds: the resumed totals are identical
(episodes are seeded one by one), a journal from other arguments is refused by name, and
a torn last line (a kill mid-write) is dropped and re-run. Tiny, coarse episodes (a
18 s mission at dt = 0.2 s) keep this fast; the counts only need to be comparable.
"""
import json

import pytest

from stlcbf_gym import stress
from stlcbf_gym.cli import soak as soak_cli

ARGS = dict(dt=0.2, horizon_scale=0.3, seed_start=3_000_000)
COUNTS = ("episodes", "steps", "collisions", "speed_violations", "uncovered_negative_b_steps", "ladder_counts",
          "negative_b_steps", "solver_faults", "satisfied_episodes", "exceptions", "per_policy")


def counts(result: dict) -> dict:
    return {k: result[k] for k in COUNTS}


@pytest.fixture(scope="module")
def uninterrupted():
    return stress.soak(6, workers=1, **ARGS)


def test_resumed_soak_counts_what_an_uninterrupted_one_does(tmp_path, uninterrupted):
    journal = tmp_path / "soak.jsonl"
    first = stress.soak(4, workers=1, journal=journal, **ARGS)
    assert first["episodes"] == 4 and not first["partial"]
    resumed = stress.soak(6, workers=2, journal=journal, **ARGS)
    assert counts(resumed) == counts(uninterrupted) and not resumed["partial"]
    lines = journal.read_text().splitlines()
    assert json.loads(lines[0])["soak_journal"] == 1 and len(lines) == 1 + 6
    assert sorted(json.loads(line)["run"] for line in lines[1:]) == [1, 1, 1, 1, 2, 2]
    # nothing is run twice: a third call only reads
    assert counts(stress.soak(6, workers=1, journal=journal, **ARGS)) == counts(uninterrupted)
    assert len(journal.read_text().splitlines()) == 1 + 6


def test_torn_last_line_is_dropped_and_rerun(tmp_path, uninterrupted):
    journal = tmp_path / "soak.jsonl"
    stress.soak(3, workers=1, journal=journal, **ARGS)
    text = journal.read_text()
    journal.write_text(text[: len(text) - 40])  # killed while writing episode 3
    resumed = stress.soak(6, workers=1, journal=journal, **ARGS)
    assert counts(resumed) == counts(uninterrupted)
    assert len(journal.read_text().splitlines()) == 1 + 6


@pytest.mark.parametrize("change,named", [({"dt": 0.1}, "settings"), ({"seed_start": 7}, "settings")])
def test_journal_from_other_arguments_is_refused(tmp_path, change, named):
    journal = tmp_path / "soak.jsonl"
    stress.soak(1, workers=1, journal=journal, **ARGS)
    with pytest.raises(ValueError, match=f"written with {named}.*use a new journal file"):
        stress.soak(1, workers=1, journal=journal, **{**ARGS, **change})


def test_journal_from_other_code_is_refused(tmp_path, monkeypatch):
    journal = tmp_path / "soak.jsonl"
    stress.soak(1, workers=1, journal=journal, **ARGS)
    monkeypatch.setattr(stress, "code_fingerprint", lambda: "0123456789abcdef")
    with pytest.raises(ValueError, match="written with code .* this run has 0123456789abcdef"):
        stress.soak(1, workers=1, journal=journal, **ARGS)


@pytest.mark.parametrize("text", ["my notes\n", "my notes"])
def test_a_file_that_is_not_a_journal_is_refused(tmp_path, text):
    journal = tmp_path / "notes.txt"
    journal.write_text(text)
    with pytest.raises(ValueError, match="not a soak journal"):
        stress.soak(1, workers=1, journal=journal, **ARGS)
    assert journal.read_text() == text  # left untouched


@pytest.mark.parametrize("missing", ["run", "run_elapsed_s", "steps", "ladder_counts"])
def test_an_episode_record_without_a_count_is_named_as_damaged(tmp_path, missing):
    journal = tmp_path / "soak.jsonl"
    stress.soak(2, workers=1, journal=journal, **ARGS)
    header, first, second = journal.read_text().splitlines()
    record = json.loads(second)
    del record[missing]
    journal.write_text("\n".join([header, first, json.dumps(record)]) + "\n")
    with pytest.raises(ValueError, match="line 3 is not an episode record.*the file is damaged"):
        stress.soak(2, workers=1, journal=journal, **ARGS)


def test_report_runs_nothing_and_leaves_the_file_alone(tmp_path, uninterrupted):
    journal = tmp_path / "soak.jsonl"
    stress.soak(6, workers=1, journal=journal, **ARGS)
    text = journal.read_text()
    torn = text + '{"policy": "random", "se'  # a writer mid-line: report must not repair it
    journal.write_text(torn)
    report = stress.soak(10, workers=1, journal=journal, report_only=True, **ARGS)
    assert journal.read_text() == torn
    assert report["partial"] is True and report["episodes"] == 6
    assert {k: report[k] for k in COUNTS if k != "episodes"} == {k: uninterrupted[k] for k in COUNTS if k != "episodes"}


def test_report_without_a_journal_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no such journal"):
        stress.soak(1, workers=1, journal=tmp_path / "absent.jsonl", report_only=True, **ARGS)


def test_a_second_writer_is_refused(tmp_path):
    journal = tmp_path / "soak.jsonl"
    settings = {"any": 1}
    first = stress.Journal(journal, settings)
    try:
        with pytest.raises(ValueError, match="another soak is writing it"):
            stress.Journal(journal, settings)
        assert stress.Journal(journal, settings, read_only=True).done == {}  # a reader may look
    finally:
        first.close()
    stress.Journal(journal, settings).close()  # free again once the first is closed


def test_plot_is_a_png_written_whole(tmp_path, uninterrupted):
    path = tmp_path / "soak.png"
    stress.plot_soak(uninterrupted["episode_results"], path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["soak.png"]  # no temporary file left


def test_report_reads_a_journal_of_other_code_and_says_whose(tmp_path, monkeypatch, capsys):
    journal = tmp_path / "soak.jsonl"
    stress.soak(2, workers=1, journal=journal, **ARGS)
    written_by = stress.code_fingerprint()
    monkeypatch.setattr(stress, "code_fingerprint", lambda: "0123456789abcdef")
    report = stress.soak(2, workers=1, journal=journal, report_only=True, **ARGS)
    assert report["episodes"] == 2 and report["journal_code"] == written_by
    code = soak_cli.main(["--episodes", "2", "--dt", "0.2", "--horizon-scale", "0.3", "--seed-start", "3000000",
                          "--journal", str(journal), "--report"])
    clean = not any(report[k] for k in ("collisions", "speed_violations", "exceptions", "uncovered_negative_b_steps"))
    assert code == (0 if clean else 1) and f"written by code {written_by}" in capsys.readouterr().err


def test_replay_finds_identical_episodes_and_catches_a_changed_one(uninterrupted):
    results = [dict(r) for r in uninterrupted["episode_results"]]
    assert stress.replay(results, 3, **{k: ARGS[k] for k in ("dt", "horizon_scale")}) == []
    results[0]["steps"] += 1  # a record that this code would not reproduce
    assert stress.replay(results, 6, **{k: ARGS[k] for k in ("dt", "horizon_scale")}) == [results[0]["seed"]]


def test_replay_picks_every_policy_in_turn(monkeypatch):
    """Seeds alternate over the policies, so a plain stride (every 5th of 5 policies)
    would replay one policy only. 100 records: 20 per policy, 10 replayed."""
    policies = ["random", "chase_person", "ram", "flip", "extremes"]
    results = [{"policy": policies[i % 5], "seed": 1_000_000 + i} for i in range(100)]
    ran = []
    monkeypatch.setattr(stress, "run_episode", lambda _sc, policy, seed, _mode: ran.append((policy, seed)) or
                        next(r for r in results if r["seed"] == seed))
    assert stress.replay(results, 10) == []
    assert len(ran) == 10 and len(set(ran)) == 10
    assert sorted(policy for policy, _ in ran) == sorted(policies * 2)
    assert {seed for policy, seed in ran if policy == "ram"} == {1_000_002, 1_000_052}  # spread over the seeds


def test_replay_of_nothing_runs_nothing(uninterrupted):
    assert stress.replay(uninterrupted["episode_results"], 0) == [] and stress.replay([], 5) == []
