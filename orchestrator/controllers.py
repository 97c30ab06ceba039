"""The controllers a campaign compares: a design of one of the controller kinds (its gains and
settings; fmus.components.problem.CONTROLLER_KINDS), by default the named designs."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from fmus.components.problem import CONTROLLER_KINDS, PARAMETER_KIND, ControllerKind, controller_kind, kind_named
from orchestrator.cosim.errors import ConfigError


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the comparison: a design of a controller kind (fl, pid, ...)."""

    name: str
    kind: str = "fl"
    gains: dict = field(default_factory=dict)
    tune: str | None = None  # the tune.json the gains came from
    scaling: str | None = None

    @classmethod
    def from_dict(cls, data: dict, base: Path, index: int, kind: str | None = None) -> ControllerSpec:
        """A controller from its table: a design of `kind` (a study's; else the table's `kind`,
        default fl) by gain name (`gains`), by FMU parameter (`parameters`, "component.parameter"
        = value) or from a tune.json (`tune`); the kind's named design fills the gains not given."""
        where = f"campaign.controllers[{index}]"
        if not isinstance(data, dict):
            raise ConfigError(f"{where} = {data!r} must be a table (name, kind, gains, parameters, tune, scaling)")
        unknown = set(data) - {"name", "kind", "gains", "parameters", "tune", "scaling"}
        if unknown:
            raise ConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        kind = data.get("kind", kind or "fl")
        try:
            if kind != PARAMETER_KIND:  # a study's designs of FMU parameters: any the study's FMUs have
                controller_kind(kind, f"{where}.kind")
        except ValueError as error:
            raise ConfigError(str(error)) from None
        gains = data.get("gains", {})
        if not isinstance(gains, dict):
            raise ConfigError(f"{where}.gains = {gains!r} must be a table of gain = value")
        parameters = data.get("parameters", {})
        if not isinstance(parameters, dict):
            raise ConfigError(f"{where}.parameters = {parameters!r} must be a table of component.parameter = value")
        by_parameter = {parameter: gain for gain, parameter in kind_named(kind, parameters).gains.items()}
        for parameter, value in parameters.items():
            if parameter not in by_parameter:
                raise ConfigError(
                    f'{where}.parameters."{parameter}": not a gain of the {kind} design ({", ".join(by_parameter)})'
                )
            gains = {**gains, by_parameter[parameter]: value}
        tune = data.get("tune")
        fixed: object = {}
        if tune is not None:
            path = Path(tune) if Path(tune).is_absolute() else base / tune
            tuned = read_tune_json(path, f"{where}.tune")
            gains = {**tuned["best"], **gains}
            kind = tuned["settings"]["controller"]
            fixed = tuned["settings"].get("fixed") or {}  # the tune's design settings (observer.scaling)
            tune = str(path)
        # a tune.json of another kind is refused here
        definition = kind_named(kind, gains) if kind == PARAMETER_KIND else controller_kind(kind, f"{where}.kind")
        expected, defaults = tuple(definition.gains), definition.design
        for name, value in gains.items():
            if name not in expected:
                raise ConfigError(f"{where}.gains.{name}: not a gain of a {kind} controller ({', '.join(expected)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{where}.gains.{name} = {value!r} must be a finite number")
        gains = {name: float(gains[name] if name in gains else defaults[name]) for name in expected}
        name = data.get("name") or f"{kind}-{index}"
        scaling = definition.setting("scaling", fixed if isinstance(fixed, dict) else {})  # as the tune ran it
        if scaling is not None:  # as given, else as the tune ran it, else the kind's default
            scaling = data.get("scaling", scaling)
        return cls(name=str(name), kind=kind, gains=gains, tune=tune, scaling=scaling)

    @property
    def definition(self) -> ControllerKind:
        return kind_named(self.kind, self.gains)

    @property
    def settings(self) -> dict[str, object]:
        """The design's FMU settings beside its gains (the observer's gain scaling)."""
        return {"scaling": self.scaling} if "scaling" in self.definition.settings else {}

    def parameters(self) -> dict[str, object]:
        """The FMU parameter values of this controller ("component.parameter")."""
        return self.definition.parameters(self.gains, self.settings)


def read_tune_json(path: Path | str, where: str = "--tune") -> dict:
    """The content of a tune.json, checked where the suite reads one (a campaign's or an export's
    --tune, a controller's `tune`): a JSON object whose settings.controller is a controller kind
    (fl when absent) and whose `best` gives every gain of that kind as a finite number. A design
    with a gain missing would otherwise run the kind's default for it under the tuned name;
    ConfigError names the file and the key (`best.k_e`)."""
    path = Path(path)
    try:
        tuned = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: {path} not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{where}: cannot read {path}: {error}") from None
    except json.JSONDecodeError as error:
        raise ConfigError(f"{where}: {path} is not JSON: {error}") from None
    if not isinstance(tuned, dict):
        raise ConfigError(
            f"{where}: {path} holds a JSON {type(tuned).__name__}, not a tune's result: it must hold a JSON object"
        )
    settings = tuned.get("settings", {})
    if not isinstance(settings, dict):
        raise ConfigError(f"{where}: {path}: settings must be an object")
    best = tuned.get("best")
    try:
        name = str(settings.get("controller", "fl"))
        kind = (
            kind_named(name, best if isinstance(best, dict) else ())
            if name == PARAMETER_KIND
            else controller_kind(name, f"{path}: settings.controller")
        )
    except ValueError as error:
        raise ConfigError(f"{where}: {error}") from None
    if not isinstance(best, dict) or not best:
        raise ConfigError(
            f"{where}: {path}: best = {best!r} must be an object of the design's gains ({', '.join(kind.gains)})"
        )
    for name in kind.gains:
        if name not in best:
            raise ConfigError(
                f"{where}: {path}: best.{name} is missing (a {kind.name} design has {', '.join(kind.gains)})"
            )
        value = best[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}: {path}: best.{name} = {value!r} must be a finite number")
    return {**tuned, "settings": {**settings, "controller": kind.name}}


def tune_labels(paths: list[Path]) -> list[str]:
    """A campaign name per tune.json, from its optimizer and its study: IGWO-HGO, IGWO-EHGO,
    IGWO-PID for the built-in studies' designs, IGWO-<stem> for a study file's; the second tune
    of a label is <label>-2, the third <label>-3, so that every name is unique."""
    labels: list[str] = []
    for path in paths:
        settings = read_tune_json(path, f"--tune {path}")["settings"]
        optimizer = str(settings.get("optimizer", "tuned")).upper()
        study = settings.get("study")
        what = Path(str(study)).stem if study else CONTROLLER_KINDS[settings["controller"]].label.removesuffix("-FL")
        label = f"{optimizer}-{what}"
        repeats = labels.count(label) + sum(other.startswith(f"{label}-#") for other in labels)
        labels.append(label if not repeats else f"{label}-#{repeats + 1}")
    return [label.replace("-#", "-") for label in labels]


DEFAULT_CONTROLLERS = tuple(
    ControllerSpec(kind.design_name, kind.name, dict(kind.design), scaling=kind.setting("scaling", {}))
    for kind in CONTROLLER_KINDS.values()
)
