"""The local worker pool of tunes and campaigns: spawned processes, each loading its FMUs once."""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import shutil
import tempfile
from collections.abc import Callable

from orchestrator.interrupt import ignore_interrupts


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
