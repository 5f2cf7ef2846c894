"""``stlcbf_gym.backends``: the backend seam without Ray (the Ray side: tests/test_ray_backend.py)."""
import argparse
import os
import signal

import pytest

from stlcbf_gym.backends import LocalBackend, WorkerLost, add_backend_arguments, backend_from_args, \
    make_backend


def _kill_self(job):
    os.kill(os.getpid(), signal.SIGKILL)


def test_the_local_backend_gives_every_result_once():
    assert sorted(make_backend("local").run_unordered(abs, range(-20, 0), 2)) == list(range(1, 21))


def test_a_dead_local_worker_is_reported_as_worker_lost():
    with pytest.raises(WorkerLost, match="worker process died"):
        list(LocalBackend().run_unordered(_kill_self, range(4), 2))


@pytest.mark.parametrize("name, address, message", [
    ("mpi", None, r"backend must be one of \('local', 'ray'\), got 'mpi'"),
    ("local", "127.0.0.1:6379", "address '127.0.0.1:6379' is for the ray backend"),
])
def test_bad_backends_are_named(name, address, message):
    with pytest.raises(ValueError, match=message):
        make_backend(name, address)


def test_the_flags_refuse_an_address_without_ray(capsys):
    parser = argparse.ArgumentParser(prog="x")
    add_backend_arguments(parser)
    assert backend_from_args(parser, parser.parse_args([])).name == "local"
    with pytest.raises(SystemExit):
        backend_from_args(parser, parser.parse_args(["--address", "auto"]))
    assert "--address auto needs --backend ray" in capsys.readouterr().err
