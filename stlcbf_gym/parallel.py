"""Episodes over a process pool that Ctrl-C stops cleanly and whose workers die with it.

Used by ``agents/evaluate.py`` and ``benchmarks/soak.py``: results arrive as they finish,
so the caller can record each one at once; on Ctrl-C the workers (which ignore SIGINT)
are terminated and ``KeyboardInterrupt`` reaches the caller, which keeps what finished.
When the parent dies without a chance to clean up (``kill -9``, the OOM killer), the
workers exit too instead of waiting on its pipe forever (:func:`_die_with_parent`).
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from itertools import islice
from typing import Any, Callable, Iterable, Iterator

IN_FLIGHT_PER_WORKER = 2  # jobs queued per worker: keeps each busy without queuing them all
PARENT_POLL_S = 0.5  # how often a worker checks that its parent is still there, s
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent(owner: int) -> None:
    """Make this worker exit when its parent process dies; ``owner`` is the pool's process id.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, so the kernel kills the worker the moment
    its parent goes (the parent *thread* that started the pool, strictly: consume
    :func:`run_unordered` from one thread). Everywhere, and as a fallback: a daemon
    thread that polls ``os.getppid()`` every ``PARENT_POLL_S`` and exits once it changes
    (the worker was handed to a reaper). A parent that died before either was in place
    is caught by checking the parent and ``owner`` once after setting them up.
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl in this libc: the thread alone watches
            pass
    if os.getppid() != parent or (parent != owner and not _alive(owner)):
        os._exit(1)  # the parent is already gone (a forkserver parent counts via ``owner``)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _worker_setup(owner: int, initializer: Callable | None, *initargs) -> None:
    _die_with_parent(owner)
    # The main process handles Ctrl-C. Ignored, and blocked in this thread: OSQP's C code
    # installs its own SIGINT handler while it solves; a signal that reaches it through
    # another thread is solved through (shield.backend._sigint_deferred).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):  # absent on Windows
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    if initializer is not None:
        initializer(*initargs)


def run_unordered(fn: Callable, jobs: Iterable, workers: int, initializer: Callable | None = None,
                  initargs: tuple = ()) -> Iterator[Any]:
    """Yield ``fn(job)`` for every job, in the order they finish.

    ``workers == 1`` runs in this process (``initializer`` called first), with no pool to
    start. Otherwise each of ``workers`` processes runs ``initializer(*initargs)`` once.
    ``fn``, ``initializer`` and the jobs must be picklable (module-level functions).
    At most ``IN_FLIGHT_PER_WORKER * workers`` jobs are submitted at a time, so ``jobs``
    may be a long (lazy) iterable. Raises ``KeyboardInterrupt`` after terminating the
    workers when Ctrl-C arrives. The workers exit when this process dies.
    """
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        for job in jobs:
            yield fn(job)
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_setup,
                               initargs=(os.getpid(), initializer, *initargs))
    try:
        jobs = iter(jobs)
        pending = {pool.submit(fn, job) for job in islice(jobs, IN_FLIGHT_PER_WORKER * workers)}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            pending |= {pool.submit(fn, job) for job in islice(jobs, len(finished))}  # refill first
            for future in finished:
                yield future.result()
    except BaseException:  # Ctrl-C, an error in a job, or the consumer closing the generator
        alive = list((getattr(pool, "_processes", None) or {}).values())  # before shutdown clears it
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in alive:  # our own workers, by object
            proc.terminate()
        raise
    pool.shutdown()
