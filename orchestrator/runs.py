"""Campaign runs inside a worker: the worker's loaded FMUs, a batch of runs, one row per run.

Both engines (the local process pool in `orchestrator.campaign`, the Dask cluster in
`orchestrator.cluster`) run batches on a Worker made from the campaign's RunContext, so a run
gives the same row on either.
"""

from __future__ import annotations

import json

import numpy as np

from analysis.metrics import tracking_metrics
from fmus.components.problem import CONTROLLER_KINDS, NOMINAL, Roles
from orchestrator.context import RunContext
from orchestrator.controllers import ControllerSpec
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.system import Experiment
from orchestrator.store import GAIN_COLUMNS
from orchestrator.systems import builtin_system

TRACE_INTERVAL = 0.05


class Worker:
    """One worker's CoSimulation per controller kind, loaded once: of the built-in studies, or of
    the context's study file (its one loop, under its controller kind). One thread runs a
    Worker's batches at a time: its FMU instances are its own."""

    def __init__(self, context: RunContext):
        if context.study is None:
            systems = {kind: builtin_system(kind, fmu_dir=context.fmu_dir) for kind in CONTROLLER_KINDS}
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

    def run_batch(self, tasks: list[dict]) -> list[dict]:
        """Run a batch of (controller, run) tasks; return one row per run (and its trace)."""
        return [run_one(self.sims, task) for task in tasks]

    def close(self) -> None:
        """Close the CoSimulations, removing their unpacked FMUs."""
        for cosim in self.sims.values():
            cosim.close()
        self.sims = {}


_worker: Worker | None = None  # a local pool process's Worker (one thread per process)


def start_worker(context: RunContext) -> None:
    """The local pool's initializer: this process's Worker, loaded before its first batch."""
    global _worker
    _worker = Worker(context)


def run_pool_batch(tasks: list[dict]) -> list[dict]:
    """A batch on this pool process's Worker."""
    assert _worker is not None, "the pool's initializer loads the worker"
    return _worker.run_batch(tasks)


def run_one(sims: dict, task: dict) -> dict:
    controller = ControllerSpec(**task["controller"])
    cosim = sims[controller.kind]
    experiment = Experiment(**task["experiment"])
    parameters = {**controller.parameters(), **task["draws"]}
    try:
        result = cosim.run(parameters, experiment)
    except ConfigError as error:  # a drawn value the FMUs do not accept (a case outside a range)
        return {**failed_row(task, f"refused before the first step: {error}"), "trace": []}
    row = failed_row(task, result.describe())
    row.update(
        status="ok" if result.ok else "failed",
        reason="" if result.ok else result.describe(),
        wall_time_s=result.wall_time_s,
        stepping_time_s=result.stepping_time_s,
        real_time_factor=real_time_factor(result),
    )
    if result.ok:
        row.update(tracking_metrics(result.samples, cosim.roles).as_dict())
    every = max(1, round(TRACE_INTERVAL / experiment.output_interval))
    trace = result.samples[::every]
    columns = trace_columns(cosim.roles)
    row["trace"] = np.column_stack([trace[c] for c in columns]).tolist() if len(trace) else []
    row["trace_columns"] = columns
    return row


def real_time_factor(result) -> float | None:
    """Simulated seconds per second of stepping (None when nothing was stepped)."""
    if result.stepping_time_s <= 0 or not len(result.samples):
        return None
    return float(result.samples["time"][-1] - result.experiment.start) / result.stepping_time_s


def trace_columns(roles: Roles) -> tuple[str, ...]:
    """The columns of a campaign trace: time and the variables the roles name."""
    return ("time", *roles.columns)


def failed_row(task: dict, reason: str) -> dict:
    """The row of a run that could not be executed at all."""
    controller = ControllerSpec(**task["controller"])
    design = {**controller.gains, **controller.settings}
    return {
        "campaign": task["campaign"],
        "controller": controller.name,
        "run": task["run"],
        **{name: task["draws"].get(f"plant.{name}", value) for name, value in NOMINAL.items()},
        "draws": json.dumps(task["draws"], sort_keys=True),
        "status": "failed",
        "reason": reason,
        "wall_time_s": 0.0,
        "stepping_time_s": 0.0,
        "real_time_factor": None,
        **{g: design.get(g) for g in GAIN_COLUMNS},
    }
