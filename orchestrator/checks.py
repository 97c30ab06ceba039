"""The value checks of the settings tables ([tune], [campaign]): one line naming the key, as ConfigError."""

from __future__ import annotations

import math

from orchestrator.cosim.errors import ConfigError


def whole_number(value: object, where: str, low: int) -> int:
    """`value` if it is a whole number >= low (a bool is not), else ConfigError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{value!r} must be a whole number >= {low}", where)
    return value


def non_negative(value: object, where: str) -> float:
    """`value` if it is a finite number >= 0 (a bool is not), else ConfigError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{value!r} must be a finite number >= 0", where)
    return value


def level(value: object, where: str) -> float:
    """`value` if it is a number strictly between 0 and 1 (a confidence level; a bool is not),
    else ConfigError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
        raise ConfigError(f"{value!r} must be a number between 0 and 1 (e.g. 0.95)", where)
    return float(value)
