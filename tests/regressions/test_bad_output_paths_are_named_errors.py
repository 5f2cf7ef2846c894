"""Paths that no OS call can take are refused by name, not with a raw traceback: a
300-character ``--out`` name (``File name too long``) and a NUL character in
``--out`` or a ``--compare`` path (``embedded null byte``)."""
from pathlib import Path

import stlcbf_gym
from stlcbf_gym.cli import evaluate

ROOT = Path(stlcbf_gym.__file__).resolve().parent.parent  # the checkout whose package is imported

ARGS = ["--config", str(ROOT / "configs" / "example1.yaml"), "--controller", "zero", "--no-shield",
        "--episodes", "1", "--workers", "1", "--no-progress"]


def test_overlong_out_name(tmp_path, capsys):
    assert evaluate.main([*ARGS, "--out", str(tmp_path / ("a" * 300))]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out: the name 'aaaa") and "is 300 bytes long; at most" in err
    assert list(tmp_path.iterdir()) == []


def test_nul_in_out(tmp_path, capsys):
    assert evaluate.main([*ARGS, "--out", str(tmp_path / "a\0b")]) == 2
    assert "--out" in (err := capsys.readouterr().err) and "cannot contain a NUL character" in err


def test_nul_in_a_compare_path(tmp_path, capsys):
    assert evaluate.main(["--compare", str(tmp_path / "summary\0.json")]) == 2
    assert "--compare" in (err := capsys.readouterr().err) and "cannot contain a NUL character" in err
