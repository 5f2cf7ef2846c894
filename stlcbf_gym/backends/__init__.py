"""Where episodes run: the local process pool (default) or a Ray cluster, behind one call.

A backend runs picklable jobs and yields their results as they finish::

    backend = make_backend("ray", address="auto")      # or make_backend("local")
    for result in backend.run_unordered(fn, jobs, workers, initializer, initargs):
        ...

``fn(job)`` runs in a worker; ``initializer(*initargs)`` runs once in each worker before
its first job (build the env and the solver there: OSQP objects do not pickle). The
results do not depend on the backend: the same ``fn`` runs on the same jobs, and the
callers put the results in seed order. Ctrl-C (``KeyboardInterrupt`` in the caller)
stops the run and reaches the caller, which keeps what finished; the local pool cancels
the jobs still queued or running, Ray's run ends with the command line's Ray job
(:mod:`stlcbf_gym.backends.ray` says why). A worker that dies (``kill -9``, a lost node) has its jobs rerun on Ray;
the local pool reports it as :class:`WorkerLost` instead.

Nothing here imports Ray: :mod:`stlcbf_gym.backends.ray` is imported only when the Ray
backend is asked for (``pip install 'stlcbf_gym[ray]'``).
"""
from __future__ import annotations

import argparse
from typing import Any, Callable, Iterable, Iterator, Protocol

BACKENDS = ("local", "ray")


class WorkerLost(RuntimeError):
    """A worker died and its jobs could not be run (the local pool cannot rerun them;
    on Ray, a job whose retries were all spent)."""


class Backend(Protocol):
    """The contract both backends keep (see the module docstring).

    Attributes:
        name: ``"local"`` or ``"ray"`` (recorded in summaries).
    """

    name: str

    def run_unordered(self, fn: Callable, jobs: Iterable, workers: int, initializer: Callable | None = None,
                      initargs: tuple = ()) -> Iterator[Any]:
        """Yield ``fn(job)`` once per job, in the order they finish; at most about
        ``workers`` jobs run at a time and ``jobs`` is drawn lazily."""


class LocalBackend:
    """This machine's process pool (:func:`stlcbf_gym.parallel.run_unordered`)."""

    name = "local"

    def run_unordered(self, fn: Callable, jobs: Iterable, workers: int, initializer: Callable | None = None,
                      initargs: tuple = ()) -> Iterator[Any]:
        from concurrent.futures.process import BrokenProcessPool

        from ..parallel import run_unordered

        try:
            yield from run_unordered(fn, jobs, workers, initializer, initargs)
        except BrokenProcessPool as err:  # the OOM killer, a signal: the pool cannot go on
            raise WorkerLost(f"a worker process died ({err})") from err


def make_backend(name: str = "local", address: str | None = None) -> Backend:
    """The backend ``name`` (one of ``BACKENDS``).

    ``address`` (Ray only) is the cluster to join (``"auto"``, ``"HOST:PORT"`` or
    ``"ray://HOST:10001"``); None starts a Ray instance on this machine for the run.
    Raises ValueError naming the field for an unknown backend, an address given to the
    local one, or Ray not installed.
    """
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "local":
        if address is not None:
            raise ValueError(f"address {address!r} is for the ray backend; the local backend runs on this machine")
        return LocalBackend()
    from .ray import RayBackend

    return RayBackend(address)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend local|ray`` and ``--address ADDR``, the same in every command line."""
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where the episodes run: local = a process pool on this machine (default); "
                             "ray = Ray tasks (pip install 'stlcbf_gym[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: the cluster to join (auto, HOST:PORT or ray://HOST:10001); "
                             "default: start Ray on this machine for the run")


def backend_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Backend:
    """The backend that :func:`add_backend_arguments`' flags ask for; ``parser.error`` on bad input."""
    if args.address is not None and args.backend != "ray":
        parser.error(f"--address {args.address} needs --backend ray")
    try:
        return make_backend(args.backend, args.address)
    except ValueError as err:
        parser.error(str(err))
