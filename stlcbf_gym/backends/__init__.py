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
import socket
from typing import Any, Callable, Iterable, Iterator, Protocol

BACKENDS = ("local", "ray")
#: seconds :func:`check_address` waits for a cluster's address to answer (per host tried)
ADDRESS_TIMEOUT_S = 5.0
RAY_CLIENT_PORT = 10001  # ray://HOST without a port
ADDRESS_FORMS = "auto, HOST:PORT (the head's GCS port, 6379 by default) or ray://HOST:10001 (Ray Client)"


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


def address_endpoint(address: str, name: str = "address") -> tuple[str, int] | None:
    """The ``(host, port)`` a Ray ``address`` names, or None for ``auto`` (Ray finds the
    cluster itself) and ``local`` (Ray starts one). Raises ValueError naming ``name`` and the
    forms allowed for anything else."""
    if address in ("auto", "local"):
        return None
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    if not sep and text != address:  # ray://HOST: Ray Client's default port
        host, port = text, str(RAY_CLIENT_PORT)
    host = host.removeprefix("[").removesuffix("]")  # [::1]:6379
    if not host or not (port.isascii() and port.isdigit()) or not 0 < int(port) < 65536 or "/" in host:
        raise ValueError(f"{name} {address} must be {ADDRESS_FORMS}")
    return host, int(port)


def check_address(address: str, name: str = "address", timeout: float = ADDRESS_TIMEOUT_S) -> None:
    """Raise ValueError naming ``name`` unless something accepts a TCP connection at the Ray
    ``address`` within ``timeout`` s (``auto`` and ``local`` are not checked: Ray finds or
    starts that cluster itself).

    ``ray.init(address=...)`` has no connection timeout of its own: at an address where
    nothing listens it retries for minutes, printing only "Failed to connect to GCS". This
    check makes that a clear error at once (a refused port) or after ``timeout`` s (a host
    that does not answer). A local host (``127.0.0.1``, ``localhost``) is tried as given
    and as Ray itself connects to it (this node's IP address). A port that answers but is
    not a Ray cluster's is left to Ray."""
    endpoint = address_endpoint(address, name)
    if endpoint is None:
        return
    host, port = endpoint
    hosts = [host]
    try:  # Ray replaces a local host by this node's IP address before it connects
        from ray._private.services import resolve_ip_for_localhost

        hosts += [h for h in [resolve_ip_for_localhost(host)] if h != host]
    except Exception:  # Ray missing, or its private helper changed: the host as given
        pass
    failures = []
    for h in hosts:
        try:
            with socket.create_connection((h, port), timeout=timeout):
                return
        except TimeoutError:
            failures.append(f"{h}:{port} did not answer within {timeout:g} s")
        except OSError as err:
            failures.append(f"{h}:{port}: {err.strerror or err}")
    raise ValueError(f"{name} {address}: no Ray cluster answers there ({'; '.join(failures)}); start one "
                     f"(ray start --head) or give its address: {ADDRESS_FORMS}")


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend local|ray`` and ``--address ADDR``, the same in every command line."""
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where the episodes run: local = a process pool on this machine (default); "
                             "ray = Ray tasks (pip install 'stlcbf_gym[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: the cluster to join (auto, HOST:PORT or ray://HOST:10001; "
                             f"refused if nothing answers there within {ADDRESS_TIMEOUT_S:g} s); "
                             "default: start Ray on this machine for the run")


def backend_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Backend:
    """The backend that :func:`add_backend_arguments`' flags ask for; ``parser.error`` on bad
    input, an ``--address`` where nothing answers among it (:func:`check_address`)."""
    if args.address is not None and args.backend != "ray":
        parser.error(f"--address {args.address} needs --backend ray")
    try:
        backend = make_backend(args.backend, args.address)
    except ValueError as err:
        parser.error(str(err))
    if args.address is not None:
        try:
            check_address(args.address, "--address")
        except ValueError as err:
            parser.error(str(err))
    return backend
