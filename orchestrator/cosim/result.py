"""The record of one co-simulation run: samples, status, and where and why it failed."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from fmus.files import atomic_path
from orchestrator.cosim.system import Experiment


class RunStatus(StrEnum):
    """How a run ended. A str, so that it reads and writes as its value ("ok", ...) in JSON,
    CSV and SQLite."""

    OK = "ok"  # to the stop time
    FAILED = "failed"  # an FMU refused a call or a value became non-finite
    DIVERGED = "diverged"  # a monitor saw the state leave its bounds (a failure, not a crash)
    STOPPED = "stopped"  # a monitor ended it early on purpose (e.g. a pruned tuning run)


@dataclass(frozen=True)
class Stop:
    """What a run's monitor returns to end it early: the reason, and whether the run counts as
    stopped (on purpose, e.g. pruned) or diverged."""

    reason: str
    status: RunStatus = RunStatus.STOPPED

    def failure(self, t: float) -> Failure:
        """The record of the run this Stop ended at time t (no component failed)."""
        return Failure(self.status, float(t), None, self.reason)


@dataclass(frozen=True)
class Failure:
    """Why a run ended before its stop time: status, time, the failing component (None when a
    monitor stopped it) and the FMU's message."""

    status: RunStatus
    time: float
    component: str | None
    message: str


@dataclass
class SimulationResult:
    """Samples as a numpy structured array (FMPy's convention: a `time` column and one column
    per recorded `component.variable`), the run's status, and on failure the time, component
    and FMU message."""

    samples: np.ndarray
    status: RunStatus = RunStatus.OK
    failure_time: float | None = None
    failure_component: str | None = None
    message: str = ""
    wall_time_s: float = 0.0  # the whole run: reset or restore, initialization, stepping, recording
    stepping_time_s: float = 0.0  # the steps alone (the first step's start to the last's end, the monitor's looks out)
    experiment: Experiment = field(default_factory=Experiment)
    guids: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_array(
        cls, data: np.ndarray, columns: list[str] | np.dtype, failure: Failure | None, **kwargs
    ) -> SimulationResult:
        """A result of a table of float64 columns, named by `columns` (names, or the dtype of
        float64 fields a recorder has made once)."""
        dtype = columns if isinstance(columns, np.dtype) else np.dtype([(name, np.float64) for name in columns])
        samples = np.frombuffer(np.ascontiguousarray(data), dtype)  # a view (frombuffer: 2 us less than .view)
        if failure is None:
            return cls(samples=samples, **kwargs)
        return cls(
            samples=samples,
            status=failure.status,
            failure_time=failure.time,
            failure_component=failure.component,
            message=failure.message,
            **kwargs,
        )

    @property
    def ok(self) -> bool:
        return self.status is RunStatus.OK

    def __getitem__(self, name: str) -> np.ndarray:
        return self.samples[name]

    @property
    def names(self) -> tuple[str, ...]:
        return self.samples.dtype.names or ()

    def describe(self) -> str:
        """One line: ok, or failed with time, component and message."""
        if self.ok:
            return f"ok: {len(self.samples)} samples to t = {self.samples['time'][-1]:g}"
        if self.status in (RunStatus.STOPPED, RunStatus.DIVERGED):
            return f"{self.status} at t = {self.failure_time:g}: {self.message}"
        return f"failed at t = {self.failure_time:g} in {self.failure_component}: {self.message}"

    def to_csv(self, path: Path | str) -> Path:
        """Write the samples as CSV with a header row of column names (atomically)."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "w") as out:
            out.write(",".join(self.names) + "\n")
            np.savetxt(out, self.samples.view(np.float64).reshape(len(self.samples), -1), delimiter=",", fmt="%.10g")
        return path
