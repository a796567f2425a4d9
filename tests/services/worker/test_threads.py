"""A stage's thread budget: one thread runs the calls in order, here; more use a pool."""

import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from services.worker.threads import InlineExecutor, executor


def test_one_thread_runs_every_call_in_order_on_the_calling_thread():
    seen = []

    def work(i):
        seen.append((i, threading.get_ident()))
        return i * i

    with executor(1, "stage") as pool:
        assert isinstance(pool, InlineExecutor)
        assert list(pool.map(work, range(5))) == [0, 1, 4, 9, 16]
    assert [i for i, _ in seen] == [0, 1, 2, 3, 4]
    assert {t for _, t in seen} == {threading.get_ident()}


def test_an_error_reaches_the_caller_through_its_future():
    def fail():
        raise ValueError("bad slice")

    future = InlineExecutor().submit(fail)
    with pytest.raises(ValueError, match="bad slice"):
        future.result()


def test_more_threads_make_a_named_pool():
    with executor(3, "slicer") as pool:
        assert isinstance(pool, ThreadPoolExecutor)
        names = set(pool.map(lambda _: threading.current_thread().name, range(6)))
    assert all(n.startswith("slicer") for n in names)
