"""Worker processes for batches of runs: one per core, Ctrl-C stops them at once.

The workers ignore SIGINT; the command's own process gets it, terminates them and
reports the interruption (no worker prints a traceback of its own).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager


def default_workers() -> int:
    """One worker per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _start(initializer, initargs) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)


def context():
    return multiprocessing.get_context("fork") if hasattr(os, "fork") else multiprocessing.get_context()


@contextmanager
def process_pool(workers: int, initializer=None, initargs=()):
    """A :class:`ProcessPoolExecutor` of ``workers`` processes (see the module docstring)."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context(), initializer=_start,
                               initargs=(initializer, initargs))
    try:
        yield pool
    except KeyboardInterrupt:  # stop the workers now, not after their runs
        for child in multiprocessing.active_children():
            child.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
