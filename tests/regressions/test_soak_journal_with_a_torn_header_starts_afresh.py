"""Regression: the soak journal's header was written (``write_text``) before the file
was locked, so a soak killed while writing it left a file that every later run refused
as "not a soak journal" (and two soaks started together could truncate each other's
file). Now nothing is written before the lock, and a file that holds only a prefix of
the header is started afresh."""
from stlcbf_gym import stress


def test_a_torn_header_starts_the_journal_afresh(tmp_path):
    settings = {"any": 1}
    stress.Journal(tmp_path / "whole.jsonl", settings).close()
    header = (tmp_path / "whole.jsonl").read_text()
    journal = tmp_path / "torn.jsonl"
    journal.write_text(header[:20])  # killed while writing the header
    stress.Journal(journal, settings).close()
    assert journal.read_text() == header
