"""Cases files: plant parameter points as a [campaign] cases list. `campaign --worst` writes one
(worst_cases.toml); `campaign --cases FILE` runs it and a [tune] scenarios entry may name it."""

from __future__ import annotations

from pathlib import Path

from orchestrator.campaign import CampaignSettings
from orchestrator.cosim.errors import ConfigError


def read_cases(path: Path, where: str = "--cases") -> tuple[dict, ...]:
    """The cases of a cases file (its [campaign] cases list), checked as a campaign checks them;
    ConfigError naming `where` (the flag or key that named the file) and the file."""
    from orchestrator.cosim.system import read_settings_table

    try:
        cases = read_settings_table(path, "campaign", {"cases", "sampler"}).get("cases")
        if not isinstance(cases, list) or not cases:
            raise ConfigError(f"{path}: campaign.cases must be a non-empty list of tables of values")
        CampaignSettings(sampler="cases", cases=tuple(cases), runs=len(cases))
    except ConfigError as error:
        text = str(error)
        raise ConfigError(f"{where}: {text if text.startswith(str(path)) else f'{path}: {text}'}") from None
    return tuple(cases)
