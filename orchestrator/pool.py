"""The local worker pool of tunes and campaigns: spawned processes, each loading its FMUs once."""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import os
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
        given = f"{where} {workers!r}" if where.startswith("--") else f"{where} = {workers!r}"  # a flag, or a key
        raise ConfigError(
            f"{given} must be a whole number from 1 to {max_workers()} ({WORKERS_PER_CORE} per core; this "
            f"machine lets the process use {len(os.sched_getaffinity(0))})"
        )
    return workers


def worker_pool(workers: int, initializer: Callable[..., object], *initargs: object) -> multiprocessing.pool.Pool:
    """A pool of `workers` spawned processes (a fresh interpreter each, so no FMU state is
    forked; pythonfmu runs under each process's GIL), each calling initializer(*initargs) once,
    with Ctrl-C ignored: the parent stops the work between runs (orchestrator.interrupt)."""
    context = multiprocessing.get_context("spawn")
    return context.Pool(workers, initializer=_start, initargs=(initializer, initargs))


def _start(initializer: Callable[..., object], initargs: tuple) -> None:
    ignore_interrupts()
    initializer(*initargs)
