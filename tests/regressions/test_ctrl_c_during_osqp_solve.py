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

Second regression: blocking SIGINT in the solving thread is not enough. The kernel gives a
process's signal to any thread that does not block it (BLAS's, tqdm's monitor), and there
OSQP's handler took it: ``evaluate --workers 1`` ran on after a Ctrl-C in 2 of 30 tries
(CI failed on ``test_sigint_keeps_partial_summary.py``). Now the solve asks OSQP whether
its handler took a SIGINT and raises it again, to be delivered as the mask is restored;
where SIGINT is ignored (a pool worker), a solve it cut short is solved again.

The first test fails without the first fix, those with a second thread without the
second (9 of 10 Ctrl-Cs lost or turned into "interrupted" solves; in a solving thread
that blocks SIGINT, 3 of 4 were lost while the signal was raised again in that thread
only); the last guards what an
interrupted pooled soak keeps: the journal resumes to the same totals as an uninterrupted
run.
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


# A process that solves a QP big enough (80 unknowns, 400 rows) for a signal to land inside
# OSQP, with a second thread that does not block SIGINT. It prints "ready", then solves
# until interrupted (exit 130), or exits 3 at the first solve that is not solved. Modes:
# "default"; "thread", the solves in a thread that blocks SIGINT (the main thread waits);
# "ignore", SIGINT ignored: solves until OSQP's handler took 3 signals (at most 60 s), then
# how many it took.
_SOLVING_CHILD = """
import os, signal, sys, threading, time
import numpy as np, scipy.sparse as sp
import stlcbf_gym.shield.backend as backend
mode = sys.argv[1]
if mode == "ignore":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
caught, taken = [0], backend._osqp_caught_sigint
def counting(*args):  # how many signals OSQP's handler took
    hit = taken(*args)
    caught[0] += hit
    return hit
backend._osqp_caught_sigint = counting
rng = np.random.default_rng(0)
n, m = 80, 400
M = rng.standard_normal((n, n))
P, A = sp.csc_matrix(M @ M.T + n * np.eye(n)), sp.csc_matrix(rng.standard_normal((m, n)))
l, u, q = -np.ones(m), np.ones(m), 50 * rng.standard_normal(n)
qp = backend.QPBackend(P, A, l, u)
stop = threading.Event()
def solve_on(count):
    if mode == "thread":  # a worker thread that leaves Ctrl-C to the main thread
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    for k in range(count):
        if stop.is_set():
            return
        result = qp.solve(q if k % 2 else -q, l, u, A.data)  # alternating: never a warm finish
        if result.x is None:
            print(result.status, flush=True)
            sys.exit(3)
print("ready", flush=True)
try:
    if mode == "ignore":  # solve on until OSQP's handler has taken 3 signals (or 60 s went by)
        threading.Thread(target=time.sleep, args=(3600,), daemon=True).start()
        deadline = time.monotonic() + 60.0
        while caught[0] < 3 and time.monotonic() < deadline:
            solve_on(20)
        print("caught", caught[0], flush=True)
    elif mode == "thread":
        worker = threading.Thread(target=solve_on, args=(10 ** 9,), daemon=True)
        worker.start()
        try:
            while worker.is_alive():
                worker.join(0.1)
        except KeyboardInterrupt:  # what the test asks for; then out at once: a daemon thread still
            os._exit(130)  # in OSQP's C++ code when the interpreter ends aborts it ("terminate called")
    else:
        threading.Thread(target=time.sleep, args=(3600,), daemon=True).start()
        solve_on(10 ** 9)
except KeyboardInterrupt:
    sys.exit(130)
"""


def _solving_child(mode):
    proc = subprocess.Popen([sys.executable, "-c", _SOLVING_CHILD, mode], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n", proc.communicate()
    return proc


@pytest.mark.parametrize("mode", ["default", "thread"])
@pytest.mark.parametrize("trial", range(3))
def test_ctrl_c_taken_by_another_thread_during_a_solve_raises_keyboard_interrupt(trial, mode):
    proc = _solving_child(mode)
    time.sleep(0.1 + 0.1 * trial)
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the Ctrl-C was lost: the solves went on")
    assert proc.returncode == 130, out + err


def test_a_solve_cut_short_by_an_ignored_sigint_is_solved_again():
    """Ctrl-Cs every 20 ms until the child has had 3 of them land inside a solve (five at
    fixed times all landed between solves, under load, once: the test proved nothing)."""
    proc = _solving_child("ignore")
    while proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        time.sleep(0.02)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, out + err  # every solve solved
    assert int(out.split()[-1]) >= 3, out  # and OSQP's handler took 3 of the signals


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
