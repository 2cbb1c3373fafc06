"""The jobs' worker pool (``experiments.common``): one pool for several calls keeps the order of
each call's results, and the first failure cancels the jobs not yet started and is raised."""

import pytest
from pool_jobs import fail, mark

from arnp_pyro.experiments.common import run_parallel, start_parallel, worker_pool


def test_one_pool_serves_several_calls_each_in_order(tmp_path):
    with worker_pool(2) as pool:
        first = start_parallel(mark, [(str(tmp_path), i, 0.2 * (3 - i)) for i in range(3)], pool)
        second = run_parallel(mark, [(str(tmp_path), 10 + i) for i in range(3)], 2, "x", False,
                              pool)  # fmt: skip
        assert first() == [0, 1, 2]  # the slowest first, the results in the jobs' order
    assert second == [10, 11, 12]
    assert sorted(int(p.name) for p in tmp_path.iterdir()) == [0, 1, 2, 10, 11, 12]


def test_the_first_failure_cancels_the_jobs_not_started_and_is_raised(tmp_path):
    # two workers: the failure and one slow job run; a few more are queued; the rest never start
    jobs = [(fail, (0.2,)), (mark, (str(tmp_path), 0, 1.5))]
    jobs += [(mark, (str(tmp_path), i)) for i in range(1, 20)]
    with worker_pool(2) as pool:
        from arnp_pyro.experiments.common import call

        wait = start_parallel(call, [(f, *a) for f, a in jobs], pool)
        with pytest.raises(RuntimeError, match="job failed"):
            wait()
    ran = {int(p.name) for p in tmp_path.iterdir()}
    assert 0 in ran  # the running job finished
    assert len(ran) < 10  # most of the queued ones were cancelled


def test_one_worker_runs_in_this_process_when_waited_for(tmp_path):
    with worker_pool(1) as pool:
        assert pool is None
        wait = start_parallel(mark, [(str(tmp_path), 1)], pool)
        assert not any(tmp_path.iterdir())  # nothing ran yet
        assert wait() == [1]
