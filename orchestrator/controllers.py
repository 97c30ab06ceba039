"""The controllers a campaign compares: an HGO-FL design (its four gains) or the PID baseline."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from fmus.components.equations import TABLE2
from orchestrator.cosim.errors import ConfigError

PID_BASELINE = {"Kp": 8.0, "Ki": 20.0, "Kd": 0.0}


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the comparison: an HGO-FL design (kind fl) or the PID baseline."""

    name: str
    kind: str = "fl"
    gains: dict = field(default_factory=dict)
    tune: str | None = None  # the tune.json the gains came from
    scaling: str | None = None

    @classmethod
    def from_dict(cls, data: dict, base: Path, index: int) -> ControllerSpec:
        where = f"campaign.controllers[{index}]"
        unknown = set(data) - {"name", "kind", "gains", "tune", "scaling"}
        if unknown:
            raise ConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        kind = data.get("kind", "fl")
        if kind not in ("fl", "pid"):
            raise ConfigError(f"{where}.kind = {kind!r} must be fl or pid")
        gains = dict(data.get("gains", {}))
        tune = data.get("tune")
        if tune is not None:
            path = Path(tune) if Path(tune).is_absolute() else base / tune
            try:
                tuned = json.loads(path.read_text())
            except FileNotFoundError:
                raise ConfigError(f"{where}.tune: {path} not found") from None
            except json.JSONDecodeError as error:
                raise ConfigError(f"{where}.tune: {path} is not JSON: {error}") from None
            gains = {**tuned["best"], **gains}
            kind = tuned.get("settings", {}).get("controller", kind)
            tune = str(path)
        expected = ("epsilon", "L1", "L2", "k_e") if kind == "fl" else ("Kp", "Ki", "Kd")
        defaults = TABLE2 if kind == "fl" else PID_BASELINE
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
            scaling=data.get("scaling", "paper") if kind == "fl" else None,
        )

    def parameters(self) -> dict[str, object]:
        """The FMU parameter values of this controller ("component.parameter")."""
        if self.kind == "fl":
            return {
                "observer.epsilon": self.gains["epsilon"],
                "observer.L1": self.gains["L1"],
                "observer.L2": self.gains["L2"],
                "controller.k_e": self.gains["k_e"],
                "observer.scaling": self.scaling,
            }
        return {f"controller.{k}": v for k, v in self.gains.items()}


DEFAULT_CONTROLLERS = (
    ControllerSpec("HGO-FL (Table 2)", "fl", dict(TABLE2), scaling="paper"),
    ControllerSpec("PID", "pid", dict(PID_BASELINE)),
)
