"""The benchmark scripts refuse bad arguments by name (``parser.error``: exit status 2, the
flag and its allowed range on stderr, no traceback) before any work starts, and their
``--help`` gives every flag a help text with its default. Each case runs the script as a
user does, ``python benchmarks/NAME.py ...`` from the repository root; they exit in
argparse, so the cost is the scripts' imports."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# (script, arguments, what stderr must name: the flag, then any other text the message must hold)
BAD_ARGUMENTS = [
    ("bench_vector.py", ["--sizes", "0"], ["--sizes", ">= 1"]),
    ("bench_vector.py", ["--repeats", "0"], ["--repeats", ">= 1"]),
    ("bench_vector.py", ["--ppo-steps", "-1"], ["--ppo-steps", ">= 0"]),
    ("bench_vector.py", ["--memory-sizes", "65536", "8192"], ["--memory-sizes", "SMALL < LARGE"]),
    ("bench_vector.py", ["--memory-sizes", "8192"], ["--memory-sizes", "none"]),
    ("bench_render.py", ["--frames", "0"], ["--frames", ">= 1"]),
    ("bench_render.py", ["--stride", "0"], ["--stride", ">= 1"]),
    ("guided_user.py", ["--episodes", "0"], ["--episodes", ">= 1"]),
    ("guided_user.py", ["--envs", "0"], ["--envs", ">= 1"]),
    ("guided_user.py", ["--hesitation-rate", "-1"], ["--hesitation-rate", "user.hesitation.rate", "greater than"]),
    ("make_gif.py", ["--speedup", "0"], ["--speedup", "> 0"]),
    ("make_gif.py", ["--fps", "inf"], ["--fps", "> 0"]),
    ("make_gif.py", ["--width", "0"], ["--width", ">= 1"]),
    ("make_gif.py", ["--out", "/nonexistent-folder/g.gif"], ["--out", "does not exist"]),
    ("bench_active_set.py", ["--sizes", "0"], ["--sizes", ">= 1"]),
    ("bench_active_set.py", ["--repeats", "0"], ["--repeats", ">= 1"]),
    ("bench_active_set3.py", ["--repeats", "0"], ["--repeats", ">= 1"]),
    ("bench_active_set3.py", ["--sizes", "0"], ["--sizes", ">= 1"]),
    ("bench_active_set3.py", ["--threads", "0"], ["--threads", ">= 1"]),
    ("bench_backends.py", ["--episodes", "0"], ["--episodes", ">= 1"]),
    ("bench_backends.py", ["--dt", "0"], ["--dt", "> 0"]),
    ("bench_backends.py", ["--dt", "0.6"], ["--dt", "invalid station"]),
    ("bench_backends.py", ["--horizon-scale", "-1"], ["--horizon-scale", "> 0"]),
    ("bench_stall.py", ["--seed-start", "-1"], ["--seed-start", ">= 0"]),
    ("dt_study.py", ["--workers", "0"], ["--workers", ">= 1"]),
    ("dt_study.py", ["--seed-start", "-1"], ["--seed-start", ">= 0"]),
    ("dt_study.py", ["--horizon-scale", "0"], ["--horizon-scale", "> 0"]),
    ("dt_study.py", ["--dts", "0.6"], ["--dts", "invalid station"]),
]


def run(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("script, args, named", BAD_ARGUMENTS,
                         ids=[f"{s[:-3]} {' '.join(a)}" for s, a, _ in BAD_ARGUMENTS])
def test_a_bad_value_is_refused_by_name_before_any_work(script, args, named):
    out = run(script, *args)
    assert out.returncode == 2, (out.returncode, out.stdout[-2000:], out.stderr[-2000:])
    assert "Traceback" not in out.stderr
    error = out.stderr.split("error:", 1)[-1]
    assert "usage:" in out.stderr and all(text in error for text in named), out.stderr
    assert not out.stdout


def test_make_gif_refuses_a_name_that_is_not_a_gif(tmp_path):
    target = tmp_path / "g.png"
    out = run("make_gif.py", "--out", str(target))
    assert out.returncode == 2 and "--out" in out.stderr and ".gif" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and not target.exists()


def _option_help(text: str) -> dict[str, str]:
    """``--flag: its help text`` from an argparse ``--help``."""
    options = text.split("options:", 1)[1]
    entries = re.split(r"\n  (?=-)", "\n" + options)
    return {entry.split()[0].rstrip(","): " ".join(entry.split()) for entry in entries if entry.strip()}


@pytest.mark.parametrize("script, flags", [
    ("bench_vector.py", ["--repeats", "--sizes", "--workload", "--ppo-steps", "--memory-sizes"]),
    ("bench_active_set.py", ["--repeats", "--sizes", "--per-call"]),
    ("dt_study.py", ["--seed-start", "--workers", "--horizon-scale", "--seeds"]),
    ("guided_user.py", ["--episodes", "--envs", "--hesitation-rate"]),
    ("make_gif.py", ["--out", "--speedup", "--fps", "--width"]),
])
def test_the_help_gives_each_flag_a_text_and_its_default(script, flags):
    out = run(script, "--help")
    assert out.returncode == 0, out.stderr
    entries = _option_help(out.stdout)
    for flag in flags:
        assert flag in entries, (flag, sorted(entries))
        assert "default" in entries[flag], entries[flag]
    if script == "bench_vector.py":  # `make bench-vector` passes --workload nominal: the default is said
        assert "default random" in entries["--workload"], entries["--workload"]
