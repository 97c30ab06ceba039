"""Campaign runs inside a worker: the worker's loaded FMUs, a batch of runs, one row per run.

Both engines (the local process pool in `orchestrator.campaign`, the Dask cluster in
`orchestrator.cluster`) run batches on a Worker made from the campaign's RunContext, so a run
gives the same row on either. A task (CampaignTask) goes in, a FinishedRun (the stored row,
StoredRun, and its trace) comes out.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping
from dataclasses import dataclass

import numpy as np

from analysis.metrics import tracking_metrics
from analysis.traces import RunTrace
from fmus.components.problem import CONTROLLER_KINDS, NOMINAL, Roles
from orchestrator.context import RunContext
from orchestrator.controllers import ControllerSpec
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.result import SimulationResult
from orchestrator.cosim.system import Experiment
from orchestrator.store import GAIN_COLUMNS, RUN_METRICS, StoredRun
from orchestrator.systems import builtin_system

FLUSH_S = 0.25  # about the longest a finished run waits to be stored (one commit and one trace part per flush)
TRACE_INTERVAL = 0.05


@dataclass(frozen=True)
class CampaignTask:
    """One run of a campaign: a controller on one draw of the uncertain parameters."""

    campaign: str  # the campaign's id
    controller: ControllerSpec
    run: int  # the draw's index
    draws: dict[str, float]  # component.parameter -> drawn value
    experiment: Experiment


@dataclass(frozen=True)
class FinishedRun:
    """What a worker sends back for a task: the row to store and its trace (None: nothing recorded)."""

    row: StoredRun
    trace: RunTrace | None


class Worker:
    """One worker's CoSimulation per controller kind, loaded once: of the built-in studies (the
    `kinds` the campaign's controllers have; None: every kind), or of the context's study file
    (its one loop, under its controller kind). One thread runs a Worker's batches at a time: its
    FMU instances are its own."""

    def __init__(self, context: RunContext, kinds: Collection[str] | None = None):
        if context.study is None:
            systems = {
                kind: builtin_system(kind, fmu_dir=context.fmu_dir)
                for kind in CONTROLLER_KINDS
                if kinds is None or kind in kinds
            }
        else:
            from orchestrator.study import load_study, study_kind

            read = load_study(context.study, context.fmu_dir)
            systems = {study_kind(read): read.system}
        self.sims: dict[str, CoSimulation] = {}
        try:
            for kind, system in systems.items():
                self.sims[kind] = context.cosimulation(system)
        except BaseException:
            self.close()
            raise

    def run_batch(self, tasks: list[CampaignTask]) -> list[FinishedRun]:
        """Run a batch of (controller, run) tasks; return one row per run (and its trace)."""
        return [run_one(self.sims, task) for task in tasks]

    def close(self) -> None:
        """Close the CoSimulations, removing their unpacked FMUs."""
        for cosim in self.sims.values():
            cosim.close()
        self.sims = {}


_worker: Worker | None = None  # a local pool process's Worker (one thread per process)


def start_worker(context: RunContext, kinds: Collection[str] | None = None) -> None:
    """The local pool's initializer: this process's Worker, loaded before its first batch."""
    global _worker
    _worker = Worker(context, kinds)


def run_pool_batch(tasks: list[CampaignTask]) -> list[FinishedRun]:
    """A batch on this pool process's Worker."""
    assert _worker is not None, "the pool's initializer loads the worker"
    return _worker.run_batch(tasks)


def run_one(sims: dict[str, CoSimulation], task: CampaignTask) -> FinishedRun:
    """Run one task on the worker's CoSimulation of its controller's kind: its row and its trace
    (every TRACE_INTERVAL of the recorded table; a failed run's trace ends where it failed)."""
    controller = task.controller
    cosim = sims[controller.kind]
    parameters = {**controller.parameters(), **task.draws}
    try:
        result = cosim.run(parameters, task.experiment)
    except ConfigError as error:  # a drawn value the FMUs do not accept (a case outside a range)
        return FinishedRun(failed_row(task, f"refused before the first step: {error}"), None)
    metrics: dict[str, float | None] = {**tracking_metrics(result.samples, cosim.roles).as_dict()} if result.ok else {}
    metrics.update(
        wall_time_s=result.wall_time_s,
        stepping_time_s=result.stepping_time_s,
        real_time_factor=real_time_factor(result),
    )
    row = _row(task, "ok" if result.ok else "failed", "" if result.ok else result.describe(), metrics)
    every = max(1, round(TRACE_INTERVAL / task.experiment.output_interval))
    trace = result.samples[::every]
    if not len(trace):
        return FinishedRun(row, None)
    columns = trace_columns(cosim.roles)
    values = np.column_stack([trace[c] for c in columns])
    return FinishedRun(row, RunTrace(row.controller, row.run, columns, values))


def real_time_factor(result: SimulationResult) -> float | None:
    """Simulated seconds per second of stepping (None when nothing was stepped)."""
    if result.stepping_time_s <= 0 or not len(result.samples):
        return None
    return float(result.samples["time"][-1] - result.experiment.start) / result.stepping_time_s


def trace_columns(roles: Roles) -> tuple[str, ...]:
    """The columns of a campaign trace: time and the variables the roles name."""
    return ("time", *roles.columns)


def failed_row(task: CampaignTask, reason: str) -> StoredRun:
    """The row of a run that could not be executed at all (no metrics, no cost)."""
    return _row(task, "failed", reason, {"wall_time_s": 0.0, "stepping_time_s": 0.0})


def _row(task: CampaignTask, status: str, reason: str, metrics: Mapping[str, float | None]) -> StoredRun:
    """The stored row of a task: its plant and draws, how it ended, its metrics (None where
    missing) and the design it ran."""
    controller = task.controller
    design = {**controller.gains, **controller.settings}
    return StoredRun(
        campaign=task.campaign,
        controller=controller.name,
        run=task.run,
        plant={name: task.draws.get(f"plant.{name}", value) for name, value in NOMINAL.items()},
        draws=json.dumps(task.draws, sort_keys=True),
        status=status,
        reason=reason,
        metrics={m: metrics.get(m) for m in RUN_METRICS},
        design={g: design.get(g) for g in GAIN_COLUMNS},
    )
