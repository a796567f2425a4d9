"""A stage's thread budget: a thread pool, or the same calls in sequence on this thread.

Celery workers run with ``Settings.worker_threads`` (1) so that worker processes, not threads,
share out the cores; the command line uses two threads where the C code releases the GIL.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future, ThreadPoolExecutor


class InlineExecutor(Executor):
    """``submit`` and ``map`` run at once, in order, on the calling thread."""

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        done: Future = Future()
        try:
            done.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - handed to the caller through the future
            done.set_exception(e)
        return done

    def map(self, fn: Callable, *iterables: Iterable, timeout=None, chunksize=1) -> Iterator:  # noqa: ANN001, ARG002
        return iter([fn(*args) for args in zip(*iterables, strict=False)])


def executor(threads: int, name: str) -> Executor:
    """A pool of ``threads`` threads, or an ``InlineExecutor`` for one."""
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix=name) if threads > 1 else InlineExecutor()
