"""impc_gym.utils.parallel without Ray: results in task order on every process backend, failures handed to
the caller, the Ray batch sizes, argument checks."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from impc_gym.utils import parallel


def square_or_fail(task: int) -> int:
    if task < 0:
        raise ValueError(f"negative task {task}")
    return task * task


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_in_task_order_and_failures_go_to_the_caller(workers):
    tasks = [3, -1, 0, 5, -7, 2]
    seen = []
    results = parallel.map_tasks(square_or_fail, tasks, parallel.Backend("process", workers),
                                 on_result=lambda i, r: seen.append(i),
                                 on_failure=lambda i, e: f"failed: {e}")
    assert results == [9, "failed: negative task -1", 0, 25, "failed: negative task -7", 4]
    assert sorted(seen) == list(range(len(tasks)))  # each result reported once
    with pytest.raises(ValueError, match="negative task -1"):
        parallel.map_tasks(square_or_fail, tasks, parallel.Backend("process", 1))


@given(seconds=st.one_of(st.none(), st.floats(0.0, 1e4)), left=st.integers(1, 10**6), cpus=st.integers(1, 4096))
def test_a_ray_batch_is_about_a_second_of_work_and_an_even_share_at_most(seconds, left, cpus):
    size = parallel.next_batch_size(seconds, left, cpus)
    assert 1 <= size <= min(parallel.MAX_BATCH, math.ceil(left / cpus))
    if seconds is None or seconds >= parallel.BATCH_SECONDS:
        assert size == 1
    elif size > 1 and size < min(parallel.MAX_BATCH, math.ceil(left / cpus)):
        assert size * seconds <= parallel.BATCH_SECONDS < (size + 1) * seconds


def test_backend_arguments_are_checked():
    with pytest.raises(ValueError, match="--backend"):
        parallel.Backend("dask")
    with pytest.raises(ValueError, match="--address"):
        parallel.Backend("process", 2, "auto")
    with pytest.raises(ValueError, match="--workers"):
        parallel.Backend("ray", 0)
