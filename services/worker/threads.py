"""A stage's thread budget: a thread pool, or the same calls in sequence on this thread.

Celery workers run with ``Settings.worker_threads`` (1) so that worker processes, not threads,
share out the cores; the command line uses two threads where the C code releases the GIL.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor


class InlineExecutor(Executor):
    """``submit`` runs at once on the calling thread (so ``Executor.map`` runs in order)."""

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        done: Future = Future()
        try:
            done.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - handed to the caller through the future
            done.set_exception(e)
        return done


def executor(threads: int, name: str) -> Executor:
    """A pool of ``threads`` threads, or an ``InlineExecutor`` for one."""
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix=name) if threads > 1 else InlineExecutor()
