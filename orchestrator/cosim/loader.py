"""Reading a system from a file: TOML system descriptions and SSP archives alike."""

from __future__ import annotations

from pathlib import Path

from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.ssp import load_ssp
from orchestrator.cosim.system import SystemDescription, read_toml, system_from_dict


def load_system(path: Path | str, fmu_dir: Path | str | None = None) -> SystemDescription:
    """Read a system description: TOML, whose FMU names resolve in fmu_dir (or the file's fmu_dir
    key), or an SSP archive (.ssp), which carries its FMUs."""
    path = Path(path)
    if path.suffix.lower() == ".ssp":
        return load_ssp(path)
    data = read_toml(path)
    try:
        return system_from_dict(data, base=path.parent, fmu_dir=fmu_dir, source=str(path))
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
