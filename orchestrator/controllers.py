"""The controllers a campaign compares: a design of one of the controller kinds (its gains and
settings; fmus.components.problem.CONTROLLER_KINDS), by default the named designs."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from fmus.components.problem import CONTROLLER_KINDS, ControllerKind, controller_kind
from orchestrator.cosim.errors import ConfigError


def read_tune(path: Path, where: str) -> dict:
    """A tune.json read and checked for the shape its design is taken from: an object whose
    "best" is a table of gains and whose "settings", when there, name a known controller kind."""
    try:
        tuned = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: {path} not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{where}: cannot read {path}: {error}") from None
    except json.JSONDecodeError as error:
        raise ConfigError(f"{where}: {path} is not JSON: {error}") from None
    if not isinstance(tuned, dict):
        raise ConfigError(f"{where}: {path} holds a JSON {type(tuned).__name__}, not a tune's result (an object)")
    if not isinstance(tuned.get("best"), dict):
        raise ConfigError(f"{where}: {path}: best = {tuned.get('best')!r} must be an object of the tuned gains")
    settings = tuned.get("settings", {})
    kind = settings.get("controller", "fl") if isinstance(settings, dict) else None
    if not isinstance(kind, str) or kind not in CONTROLLER_KINDS:
        raise ConfigError(
            f"{where}: {path}: settings.controller = {kind!r} must be one of {', '.join(CONTROLLER_KINDS)}"
            if isinstance(settings, dict)
            else f"{where}: {path}: settings = {settings!r} must be an object"
        )
    return tuned


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the comparison: a design of a controller kind (fl, pid, ...)."""

    name: str
    kind: str = "fl"
    gains: dict = field(default_factory=dict)
    tune: str | None = None  # the tune.json the gains came from
    scaling: str | None = None

    @classmethod
    def from_dict(cls, data: dict, base: Path, index: int) -> ControllerSpec:
        where = f"campaign.controllers[{index}]"
        if not isinstance(data, dict):
            raise ConfigError(f"{where} = {data!r} must be a table (name, kind, gains, tune, scaling)")
        unknown = set(data) - {"name", "kind", "gains", "tune", "scaling"}
        if unknown:
            raise ConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        kind = data.get("kind", "fl")
        try:
            controller_kind(kind, f"{where}.kind")
        except ValueError as error:
            raise ConfigError(str(error)) from None
        gains = data.get("gains", {})
        if not isinstance(gains, dict):
            raise ConfigError(f"{where}.gains = {gains!r} must be a table of gain = value")
        tune = data.get("tune")
        if tune is not None:
            path = Path(tune) if Path(tune).is_absolute() else base / tune
            tuned = read_tune(path, f"{where}.tune")
            gains = {**tuned["best"], **gains}
            kind = tuned.get("settings", {}).get("controller", kind)
            tune = str(path)
        definition = controller_kind(kind, f"{where}.kind")  # a tune.json of another kind
        expected, defaults = tuple(definition.gains), definition.design
        for name, value in gains.items():
            if name not in expected:
                raise ConfigError(f"{where}.gains.{name}: not a gain of a {kind} controller ({', '.join(expected)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{where}.gains.{name} = {value!r} must be a finite number")
        gains = {name: float(gains.get(name, defaults[name])) for name in expected}
        name = data.get("name") or f"{kind}-{index}"
        return cls(
            name=str(name),
            kind=kind,
            gains=gains,
            tune=tune,
            scaling=data.get("scaling", definition.settings["scaling"][1])
            if "scaling" in definition.settings
            else None,
        )

    @property
    def definition(self) -> ControllerKind:
        return CONTROLLER_KINDS[self.kind]

    @property
    def settings(self) -> dict[str, object]:
        """The design's FMU settings beside its gains (the observer's gain scaling)."""
        return {"scaling": self.scaling} if "scaling" in self.definition.settings else {}

    def parameters(self) -> dict[str, object]:
        """The FMU parameter values of this controller ("component.parameter")."""
        return self.definition.parameters(self.gains, self.settings)


DEFAULT_CONTROLLERS = tuple(
    ControllerSpec(
        kind.design_name, kind.name, dict(kind.design), scaling=kind.settings.get("scaling", (None, None))[1]
    )
    for kind in CONTROLLER_KINDS.values()
)
