"""The record of one co-simulation run: samples, status, and where and why it failed."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.cosim.system import Experiment


@dataclass
class SimulationResult:
    """Samples as a numpy structured array (FMPy's convention: a `time` column and one column
    per recorded `component.variable`), the run's status, and on failure the time, component
    and FMU message."""

    samples: np.ndarray
    status: str = "ok"  # "ok", "failed", or "stopped" (by a monitor, e.g. a pruned tuning run)
    failure_time: float | None = None
    failure_component: str | None = None
    message: str = ""
    wall_time_s: float = 0.0
    experiment: Experiment = field(default_factory=Experiment)
    guids: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_array(cls, data: np.ndarray, names: list[str], failure: dict | None, **kwargs) -> SimulationResult:
        dtype = np.dtype([(name, np.float64) for name in names])
        samples = np.ascontiguousarray(data).view(dtype).reshape(len(data))
        if failure is None:
            return cls(samples=samples, **kwargs)
        return cls(
            samples=samples,
            status=failure.get("status", "failed"),
            failure_time=failure["time"],
            failure_component=failure["component"],
            message=failure["message"],
            **kwargs,
        )

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.samples[name]

    @property
    def names(self) -> tuple[str, ...]:
        return self.samples.dtype.names or ()

    def describe(self) -> str:
        """One line: ok, or failed with time, component and message."""
        if self.ok:
            return f"ok: {len(self.samples)} samples to t = {self.samples['time'][-1]:g}"
        if self.status == "stopped":
            return f"stopped at t = {self.failure_time:g}: {self.message}"
        return f"failed at t = {self.failure_time:g} in {self.failure_component}: {self.message}"

    def to_csv(self, path: Path | str) -> Path:
        """Write the samples as CSV with a header row of column names (atomically)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w") as out:
            out.write(",".join(self.names) + "\n")
            np.savetxt(out, self.samples.view(np.float64).reshape(len(self.samples), -1), delimiter=",", fmt="%.10g")
        tmp.replace(path)
        return path
