"""``stlcbf_gym.parallel.run_unordered``: every job's result once, jobs drawn lazily."""
import pytest

from stlcbf_gym.parallel import IN_FLIGHT_PER_WORKER, run_unordered


@pytest.mark.parametrize("workers", [1, 2])
def test_every_job_gives_its_result_once(workers):
    assert sorted(run_unordered(abs, range(-50, 0), workers)) == list(range(1, 51))


@pytest.mark.parametrize("workers", [1, 2])
def test_jobs_are_drawn_as_workers_free_up_not_all_at_once(workers):
    """A long lazy job list (evaluate allows 10^7 episodes) is never materialised."""
    drawn = []

    def jobs():
        for k in range(100_000):
            drawn.append(k)
            yield -k

    results = run_unordered(abs, jobs(), workers)
    first = next(results)
    assert first in drawn
    # queued at most IN_FLIGHT_PER_WORKER per worker, refilled once per finished job
    assert len(drawn) <= 2 * IN_FLIGHT_PER_WORKER * workers
    results.close()  # the consumer stops early: the pool is shut down
