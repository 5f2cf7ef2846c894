"""Ctrl-C while OSQP iterates stops the run; it is not a solver fault.

Regression: OSQP's C code installs its own SIGINT handler during ``solve()``. A Ctrl-C
that landed inside a solve (a third to a half of a step's time) was swallowed: OSQP
reported "interrupted", which the filter took for a failed solve and climbed the ladder,
or finished without noticing; either way the run went on (``--workers 1`` evaluations
ran to the end: a flaky failure of ``test_sigint_keeps_partial_summary.py``). Found by a
soak whose main process ignored SIGINT while its workers' OSQP caught it: the episodes
in flight recorded "interrupted" solves. Now SIGINT is blocked around OSQP's calls and
delivered to Python as they return, and pool workers block it (the main process stops
them).

The first test fails without the fix; the second guards what an interrupted pooled soak
keeps: the journal resumes to the same totals as an uninterrupted run.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from stlcbf_gym.shield.backend import QPBackend

ROOT = Path(__file__).resolve().parents[2]


class _SwallowingSolver:
    """Stands in for OSQP's compiled solver: while it solves, its own SIGINT handler is
    installed (as OSQP's C code does) and a Ctrl-C arrives."""

    info = SimpleNamespace(status_val=osqp.SolverStatus.OSQP_SOLVED, status="solved", iter=7)
    solution = SimpleNamespace(x=np.zeros(1))

    def update_data_vec(self, **_): pass

    def update_data_mat(self, **_): pass

    def solve(self):
        previous = signal.signal(signal.SIGINT, lambda *_: None)  # OSQP's listener: note it, go on
        try:
            signal.raise_signal(signal.SIGINT)  # the user's Ctrl-C, mid-solve
        finally:
            signal.signal(signal.SIGINT, previous)


def test_ctrl_c_during_a_solve_raises_keyboard_interrupt_after_it():
    backend = QPBackend(sp.csc_matrix(np.eye(1)), sp.csc_matrix(np.eye(1)), np.array([-1.0]), np.array([1.0]))
    backend._solver = _SwallowingSolver()
    with pytest.raises(KeyboardInterrupt):
        backend.solve(np.zeros(1), np.array([-1.0]), np.array([1.0]), np.array([1.0]))
    # and the signal mask is as it was: a later Ctrl-C is not held back
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())


def _soak(journal, episodes):
    return [sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--episodes", str(episodes), "--workers", "2",
            "--dt", "0.05", "--horizon-scale", "0.5", "--seed-start", "4000000", "--journal", str(journal)]


def test_ctrl_c_to_a_pooled_soak_leaves_the_recorded_episodes_untouched(tmp_path):
    episodes = 16
    journal = tmp_path / "interrupted.jsonl"
    proc = subprocess.Popen(_soak(journal, episodes), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while (not journal.exists() or len(journal.read_text().splitlines()) < 1 + 4) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
    out, err = proc.communicate(timeout=120)
    summary = json.loads(out.splitlines()[-1])
    assert proc.returncode == 130 and summary["partial"] is True, err
    assert 4 <= summary["episodes"] < episodes
    resumed = subprocess.run(_soak(journal, episodes), cwd=ROOT, capture_output=True, text=True, timeout=600)
    fresh = subprocess.run(_soak(tmp_path / "fresh.jsonl", episodes), cwd=ROOT, capture_output=True, text=True,
                           timeout=600)
    a, b = (json.loads(r.stdout.splitlines()[-1]) for r in (resumed, fresh))
    for key in ("episodes", "steps", "ladder_counts", "solver_faults", "negative_b_steps", "satisfied_episodes"):
        assert a[key] == b[key], key
