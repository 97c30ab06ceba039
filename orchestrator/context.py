"""The run context: what every run of a command needs wherever it runs, given in the open.

The CLI makes one from its flags and hands it down: to the tune's and the campaign's local
worker processes as an initializer argument, to Dask workers inside their plugin. Nothing travels
through the environment or a module-level setting.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.system import SystemDescription, default_fmu_dir


@dataclass(frozen=True)
class RunContext:
    """The FMU folder (an absolute path: workers may run in another folder), the stepper of every
    CoSimulation (None: the default, compiled where built) and the study file whose loop runs
    (None: the built-in studies)."""

    fmu_dir: str
    stepper: str | None = None
    study: str | None = None

    @classmethod
    def of(cls, fmu_dir: Path | str | None = None, stepper: str | None = None, study: str | None = None) -> RunContext:
        """The context of these settings, the FMU folder resolved (default build/fmus)."""
        return cls(str(Path(fmu_dir or default_fmu_dir()).resolve()), stepper, study)

    def cosimulation(self, system: SystemDescription) -> CoSimulation:
        """A CoSimulation of `system` with this context's stepper."""
        return CoSimulation(system, stepper=self.stepper)
