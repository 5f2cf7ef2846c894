"""Episodes as Ray tasks, on this machine or on a cluster (``--backend ray [--address ADDR]``).

Each job is one Ray task (a seed, or a batch of seeds on the vector engine, as the
caller cuts them: tasks of seconds, not microseconds). The job's function, initializer
and its arguments are put in Ray's object store once per run; a worker process
unpickles them and runs the initializer on its first task of the run, then keeps both
for the run's later tasks (the env and the solver are built there, once per worker).
Functions of a script (``__main__``) travel by value, with the module globals they
share, so the command lines' worker functions run unchanged.

Faults: a task whose worker process dies (``kill -9``, the OOM killer, a lost node) is
rerun by Ray on another worker, up to ``MAX_RETRIES`` times; its result is taken once,
from the run that finished, so nothing is lost or counted twice. An exception inside
``fn`` is not retried: it reaches the caller (the command lines catch their episodes'
errors inside ``fn`` and return them as results).

Ctrl-C (or an error, or a consumer that stops early) ends the run at once: no task is
submitted after it and ``KeyboardInterrupt`` reaches the caller. The tasks already
submitted (at most ``IN_FLIGHT_PER_WORKER`` per worker) are not cancelled from here; a
command line's exit ends its Ray job, and Ray then stops them at once, while in a
process that goes on they finish in the background and their results are dropped.
The reason: ``ray.cancel`` (forced or not) races with a task's reply in Ray 2.61's
owner and aborts the driver ("Check failed: it != submissible_tasks_.end() Tried to
complete task that was not pending"), in 3 of 12 Ctrl-Cs either way here, once before
the partial summary was written.

Workers need the package (the same version) and the scenario files at the paths the
command line names: on a cluster, install both on every node, or pass a ``runtime_env``
when starting Ray (README, "Scaling out").
"""
from __future__ import annotations

import signal
import uuid
from itertools import islice
from typing import Any, Callable, Iterable, Iterator

from . import WorkerLost, check_address

IN_FLIGHT_PER_WORKER = 2  # tasks submitted per worker: each stays busy without queuing them all
MAX_RETRIES = 3  # reruns of a task whose worker died
_RUN: dict = {}  # in a worker: the current run's token, function and whether it was set up


def _ray():
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs Ray: pip install 'stlcbf_gym[ray]' (Ray core and Tune)") from None
    return ray


def _run_job(token: str, setup: list, job):
    """Worker side of one task: set the run up on its first task here, then ``fn(job)``.

    ``setup`` is ``[ObjectRef of (fn, initializer, initargs)]``, wrapped in a list so that
    Ray does not fetch it for the tasks of a worker that already holds it.
    """
    if _RUN.get("token") != token:
        import ray

        fn, initializer, initargs = ray.get(setup[0])
        # The caller handles Ctrl-C (module docstring); here it would stop the running
        # episode half way. Ignored, a SIGINT that OSQP's handler takes is solved through
        # (shield.backend._sigint_deferred).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _RUN.clear()
        if initializer is not None:
            initializer(*initargs)
        _RUN.update(token=token, fn=fn)
    return _RUN["fn"](job)


def connect(address: str | None, workers: int):
    """Ray, started (``address`` None: on this machine with ``workers`` CPUs) or joined
    (``address``) unless this process already did; returns the ``ray`` module. An
    ``address`` where nothing answers within ``ADDRESS_TIMEOUT_S`` s raises ValueError
    naming it (:func:`stlcbf_gym.backends.check_address`; ``ray.init`` alone would retry
    for minutes)."""
    ray = _ray()
    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            check_address(address)
            ray.init(address=address, log_to_driver=False)
    return ray


class RayBackend:
    """Jobs as Ray tasks (module docstring).

    Args:
        address: the cluster to join (``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:10001"``),
            or None to start Ray on this machine with ``workers`` CPUs at the first run.
            Ray is started (or joined) on first use, not here; a Ray this process already
            started is used as it is.
    """

    name = "ray"

    def __init__(self, address: str | None = None):
        _ray()  # a clear error now if Ray is missing
        self.address = address

    def run_unordered(self, fn: Callable, jobs: Iterable, workers: int, initializer: Callable | None = None,
                      initargs: tuple = ()) -> Iterator[Any]:
        """Yield ``fn(job)`` for every job, in the order they finish, with up to
        ``IN_FLIGHT_PER_WORKER * workers`` tasks submitted at a time (on a cluster, as many
        of them run at once as it has free CPUs). Raises :class:`WorkerLost` when a task's
        worker died more than ``MAX_RETRIES`` times."""
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        ray = connect(self.address, workers)
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_run_job)
        token = uuid.uuid4().hex
        setup = [ray.put((fn, initializer, initargs))]
        jobs = iter(jobs)
        pending = [task.remote(token, setup, job) for job in islice(jobs, IN_FLIGHT_PER_WORKER * workers)]
        while pending:  # Ctrl-C, an error or the consumer closing: no cancel (module docstring)
            finished, pending = ray.wait(pending, num_returns=1)
            pending += [task.remote(token, setup, job) for job in islice(jobs, len(finished))]  # refill first
            for ref in finished:
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as err:  # fn raised: its own exception
                    raise err.as_instanceof_cause() from None
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.ObjectLostError) as err:
                    raise WorkerLost(f"a Ray task failed {MAX_RETRIES + 1} times: {err}") from err
                yield result
