"""The built-in studies' systems: one per controller kind (fmus.components.problem.CONTROLLER_KINDS
names the file), the paper's closed loop with the HGO-FL, EHGO-FL and PID designs, each with its
roles ([signals]: the only place the loop's signal names are written; orchestrator.study).

The TOML files beside this module are system descriptions like any other (see
`orchestrator.cosim.system`); `builtin_system` reads one, its FMUs from the given folder.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from fmus.components.problem import controller_kind
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.system import SystemDescription, system_from_dict


def builtin_system(controller: str = "fl", fmu_dir: Path | str | None = None) -> SystemDescription:
    """The paper's closed loop: signals, FL controller (or PID on y), plant, observer."""
    try:
        kind = controller_kind(controller)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    text = resources.files(__package__).joinpath(kind.system).read_text()
    return system_from_dict(tomllib.loads(text), base=Path.cwd(), fmu_dir=fmu_dir, source=f"<built-in {controller}>")
