"""Episodes over a process pool that Ctrl-C stops cleanly.

Used by ``agents/evaluate.py`` and ``benchmarks/soak.py``: results arrive as they finish,
so the caller can record each one at once; on Ctrl-C the workers (which ignore SIGINT)
are terminated and ``KeyboardInterrupt`` reaches the caller, which keeps what finished.
"""
from __future__ import annotations

import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from itertools import islice
from typing import Any, Callable, Iterable, Iterator

IN_FLIGHT_PER_WORKER = 2  # jobs queued per worker: keeps each busy without queuing them all


def _ignore_sigint_then(initializer: Callable | None, *initargs) -> None:
    # The main process handles Ctrl-C. Blocked, not only ignored: OSQP's C code installs
    # its own SIGINT handler while it solves, and would otherwise turn a Ctrl-C into an
    # "interrupted" solve inside the episode that is running.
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
    workers when Ctrl-C arrives.
    """
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        for job in jobs:
            yield fn(job)
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint_then,
                               initargs=(initializer, *initargs))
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
