"""The Dask engine: campaign batches on a dask.distributed cluster.

A WorkerPlugin, given the campaign's RunContext, loads the FMU set once per worker (and again on
a restarted worker); batches go
out with client.map and come back as they finish. When a worker dies, the scheduler reschedules
its unfinished batches on the others; the store's INSERT OR IGNORE keeps every run once. When
every worker is gone, the campaign stops after a grace period instead of waiting forever; when
the scheduler itself goes, it stops at once. Either way the finished runs are stored for --resume.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from collections.abc import Iterator
from concurrent.futures import CancelledError

from distributed import Client, KilledWorker, WorkerPlugin, wait

from orchestrator.context import RunContext
from orchestrator.cosim.errors import ConfigError, RunError
from orchestrator.runs import FLUSH_S, CampaignTask, FinishedRun, Worker, failed_row


class FMUPlugin(WorkerPlugin):
    """Loads the campaign's FMUs into each worker process when it starts (a refusal reaches the
    client), and lends each thread that runs a batch a Worker of its own (a Worker is made for a
    thread that finds none idle)."""

    name = "cstr-cosim-fmus"

    def __init__(self, context: RunContext, kinds: tuple[str, ...] | None = None):
        self.context, self.kinds = context, kinds

    def setup(self, worker) -> None:
        self.idle: queue.SimpleQueue[Worker] = queue.SimpleQueue()
        self.idle.put(Worker(self.context, self.kinds))

    def teardown(self, worker) -> None:
        while not self.idle.empty():
            self.idle.get().close()

    @contextlib.contextmanager
    def worker(self) -> Iterator[Worker]:
        """An idle Worker, returned to the idle ones after use."""
        try:
            lent = self.idle.get_nowait()
        except queue.Empty:
            lent = Worker(self.context, self.kinds)
        try:
            yield lent
        finally:
            self.idle.put(lent)


def run_batch(tasks: list[CampaignTask]) -> list[FinishedRun]:
    """A batch on a Worker of this Dask worker's plugin (the task's key names run_batch)."""
    from distributed import get_worker

    plugin = get_worker().plugins[FMUPlugin.name]
    assert isinstance(plugin, FMUPlugin), "the campaign registers the plugin before its batches"
    with plugin.worker() as worker:
        return worker.run_batch(tasks)


def connect(address: str, timeout: float) -> Client:
    """A client of the scheduler at `address`, or RunError after `timeout` seconds. The
    campaign connects before it creates its folder, so a failed connect leaves nothing behind.
    The client's own log (a lost scheduler is logged with a traceback at every reconnect) is
    silenced: the campaign reports what happened in one line."""
    for name in ("distributed", *(n for n in logging.root.manager.loggerDict if n.startswith("distributed."))):
        logging.getLogger(name).setLevel(logging.CRITICAL)  # each: dask's config gives some a level of their own
    # A result given up on (run_on_dask: its worker died) leaves the client's fetch to end, when the
    # client closes, with an exception asyncio would log with a traceback.
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError) as error:
        raise RunError(f"--scheduler {address}: cannot connect within {timeout:g} s (--worker-wait): {error}") from None
    except (ValueError, TypeError) as error:  # no address at all: "nonsense", "tcp://host"
        raise ConfigError(
            f"--scheduler {address!r} is not a scheduler address like tcp://127.0.0.1:8786: {error}"
        ) from None


def run_on_dask(
    client: Client,
    address: str,
    context: RunContext,
    batches: list[list[CampaignTask]],
    worker_wait: float = 60.0,
    kinds: tuple[str, ...] | None = None,
) -> Iterator[list[FinishedRun]]:
    """Yield the rows of each batch as it finishes on the cluster of `client` (at `address`),
    an empty list after each FLUSH_S in which none did (as the local pool: the campaign stores a
    lone finished run then, not a second later), and close the client at the end.

    A finished batch is released at once, so a worker that dies later costs no recomputation;
    a batch whose runs kill worker after worker (Dask's KilledWorker) comes back as failed rows.
    A cluster left without any worker for `worker_wait` seconds ends the campaign with a
    RunError (the batches yielded so far are stored; `--resume` completes the rest), where
    Dask alone would wait for a worker forever. The workers load the FMUs of the controller
    `kinds` (None: every kind).
    """
    try:
        client.register_plugin(FMUPlugin(context, kinds))
        futures = client.map(run_batch, batches, pure=False)
        batch_of = {future.key: batch for future, batch in zip(futures, batches, strict=True)}
        pending, without_workers = set(futures), None
        del futures
        while pending:
            try:
                done, pending = wait(pending, timeout=FLUSH_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except ValueError as error:  # dask's wait finds no client once the scheduler is gone
                raise OSError(str(error)) from None
            if not done:
                yield []  # nothing finished for a while: the campaign may store what did
                if client.nthreads():
                    without_workers = None
                    continue
                without_workers = without_workers or time.monotonic()
                if time.monotonic() - without_workers >= worker_wait:
                    runs = sum(len(batch_of[f.key]) for f in pending)
                    raise RunError(
                        f"--scheduler {address}: no worker for {worker_wait:g} s with {runs} runs "
                        f"still to do; the runs done so far are stored: start workers and run the "
                        f"campaign again with --resume"
                    )
                continue
            finished = []
            for future in done:
                try:
                    finished.append(future.result(timeout=1.0))
                except KilledWorker as error:
                    reason = f"the worker running this batch died repeatedly: {error}"
                    finished.append([FinishedRun(failed_row(task, reason), None) for task in batch_of[future.key]])
                except TimeoutError:  # computed, but its worker died before the result came: rescheduled,
                    pending.add(future)  # and waited for again (where a cluster without workers ends it)
                    continue
                future.release()
            yield from finished
    except (CancelledError, OSError) as error:  # the scheduler lost: futures cancelled, comms closed
        reason = (str(error).splitlines() or [type(error).__name__])[0].rstrip(":")
        raise RunError(
            f"--scheduler {address}: the connection to the scheduler was lost ({reason}); the runs done so far "
            f"are stored: start the cluster again and run the campaign again with --resume"
        ) from None
    finally:
        client.close()
