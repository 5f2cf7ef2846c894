"""``stlcbf_gym.backends``: the backend seam without Ray (the Ray side: tests/test_ray_backend.py)."""
import argparse
import os
import signal

import numpy as np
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


class _Replaying:
    """A backend that hands back canned batches of ``(seed, metrics, times, record, error)``."""

    name = "fake"

    def __init__(self, batches):
        self.batches = batches

    def run_unordered(self, fn, jobs, workers, initializer=None, initargs=()):
        yield from self.batches


def _episode(seed, satisfied=True, median_us=10.0):
    metrics = {"seed": seed, "satisfied": satisfied, "mean_jerk": float("nan"),
               "filter_time_us": {"median": median_us, "p99": 2 * median_us}}
    return seed, metrics, np.full(3, median_us * 1e-6), None, None


def _collect(batches, episodes=3):
    from stlcbf_gym.cli.evaluate import run_episodes

    args = argparse.Namespace(workers=1, config="x.yaml", controller="zero", shield=True, mode="adaptive",
                              model=None, vecnormalize=None, num_envs=1, shield_device="numpy", no_progress=True,
                              runner=_Replaying(batches))
    return run_episodes(args, list(range(episodes)))


def test_a_seed_handed_back_twice_counts_once_if_the_same_episode():
    """Seed 1 comes back twice (as from a rerun Ray task), alike but for its timings:
    three episodes, no error."""
    run = _collect([[_episode(0)], [_episode(1)], [_episode(1, median_us=99.0)], [_episode(2)]])
    assert [m["seed"] for m in run.metrics] == [0, 1, 2]
    assert run.metrics[1]["filter_time_us"]["median"] == 10.0  # the first one kept
    assert run.pool_error is None and not run.partial and not run.failed


def test_a_seed_handed_back_twice_with_another_result_stops_the_run_naming_it(capsys):
    """Seed 1 comes back satisfied, then not: the run stops there, seed 1 is left out (the
    summary is partial) and the error names it; seed 0 is kept, seed 2 never collected."""
    run = _collect([[_episode(0)], [_episode(1)], [_episode(1, satisfied=False)], [_episode(2)]])
    assert [m["seed"] for m in run.metrics] == [0]
    assert run.partial and "seed 1: two different results" in run.pool_error
    assert "seed 1: two different results" in capsys.readouterr().err
