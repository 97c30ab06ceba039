"""The local worker pool of tunes and campaigns: spawned processes, each loading its FMUs once."""

from __future__ import annotations

import importlib
import math
import multiprocessing
import multiprocessing.pool
import os
import shutil
import tempfile
import threading
from collections.abc import Callable

from orchestrator.cosim.errors import ConfigError
from orchestrator.interrupt import ignore_interrupts

WORKERS_PER_CORE = 4  # the most local worker processes per core a tune or campaign starts


def max_workers() -> int:
    """The most local workers: WORKERS_PER_CORE per core this process may run on (each worker is an
    interpreter with its own FMUs; far more than the cores only waits, and 100000 never starts)."""
    return WORKERS_PER_CORE * len(os.sched_getaffinity(0))


def check_workers(workers: object, where: str) -> int:
    """The one rule for a tune's and a campaign's local workers: a whole number from 1 to
    max_workers(), else ConfigError naming `where` (the key or flag) and the limit."""
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= max_workers():
        raise ConfigError(
            f"{workers!r} must be a whole number from 1 to {max_workers()} ({WORKERS_PER_CORE} per core; this "
            f"machine lets the process use {len(os.sched_getaffinity(0))})",
            where,
        )
    return workers


class WorkerPool(multiprocessing.pool.Pool):
    """A pool whose workers unpack their FMUs into one temporary folder of the pool's, removed
    when the pool is terminated or joined: a worker ends by being terminated, which skips any
    clean-up of its own (each left about 3 MB of unpacked FMUs in the temp folder)."""

    def __init__(self, workers: int, initializer: Callable[..., object], initargs: tuple) -> None:
        self.folder = tempfile.mkdtemp(prefix="cstr_pool_")
        try:
            super().__init__(
                workers, _start, (self.folder, initializer, initargs), context=multiprocessing.get_context("spawn")
            )
        except BaseException:
            shutil.rmtree(self.folder, ignore_errors=True)
            raise

    def terminate(self) -> None:
        super().terminate()  # waits for the workers to end
        shutil.rmtree(self.folder, ignore_errors=True)

    def join(self) -> None:
        super().join()
        shutil.rmtree(self.folder, ignore_errors=True)


def worker_pool(workers: int, initializer: Callable[..., object], *initargs: object) -> WorkerPool:
    """A pool of `workers` spawned processes (a fresh interpreter each, so no FMU state is
    forked; pythonfmu runs under each process's GIL), each calling initializer(*initargs) once,
    with Ctrl-C ignored: the parent stops the work between runs (orchestrator.interrupt)."""
    return WorkerPool(workers, initializer, initargs)


def _start(folder: str, initializer: Callable[..., object], initargs: tuple) -> None:
    ignore_interrupts()
    tempfile.tempdir = folder  # the FMUs this worker unpacks go to the pool's folder
    initializer(*initargs)


def chunk_size(tasks: int, workers: int) -> int:
    """How many of a population's runs a worker takes at a time: two chunks per worker. One run
    at a time (the pool's hand-off per task) cost the paper's native tune a fifth of its time;
    two chunks each still balance runs that pruning makes of different lengths."""
    return max(1, math.ceil(tasks / (2 * workers)))


def import_in_background(modules: tuple[str, ...], name: str) -> threading.Thread:
    """Import `modules` in a daemon thread named `name`, started: seconds of imports (scipy's,
    pyarrow's) taken while the workers start or score, not after them. Join it before exiting."""
    thread = threading.Thread(target=lambda: [importlib.import_module(m) for m in modules], name=name, daemon=True)
    thread.start()
    return thread
