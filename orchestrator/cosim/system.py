"""System descriptions: which FMUs, which parameter values, which connections, which experiment.

A system is read from TOML (tomllib) and checked as far as it can be without loading an FMU;
the master checks names, causalities and algebraic loops against the FMUs when it builds.

    [components]                 # instance name -> FMU (a model name in fmu_dir, or a path)
    plant = "CSTRPlant"
    [parameters.plant]           # start values to apply at every run
    Da = 0.072
    connections = ["controller.u -> plant.u"]    # at the top level, before any table
    [experiment]                 # start, stop, step, output_interval, algorithm
    step = 0.001
    [signals]                    # the loop's roles (fmus.components.problem.Roles), optional
    reference = "signals.yr"
    output = "plant.y"
    input = "controller.u"
    estimates = {"plant.x1" = "observer.xhat1"}
    transient = 2.0
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from fmus.components.problem import TRANSIENT, Roles
from orchestrator.cosim.errors import ConfigError

ALGORITHMS = ("gauss-seidel", "jacobi")
_TOP_KEYS = {"components", "connections", "parameters", "experiment", "record", "fmu_dir", "signals"}
_ROLE_KEYS = ("reference", "output", "input")
_EXPERIMENT_KEYS = {"start", "stop", "step", "output_interval", "algorithm"}


@dataclass(frozen=True)
class Connection:
    """A connection src.output -> dst.input."""

    src: str
    output: str
    dst: str
    input: str

    def __str__(self) -> str:
        return f"{self.src}.{self.output} -> {self.dst}.{self.input}"


@dataclass(frozen=True)
class Experiment:
    """Fixed-step co-simulation settings."""

    start: float = 0.0
    stop: float = 20.0
    step: float = 0.001
    output_interval: float = 0.01
    algorithm: str = "gauss-seidel"

    def __post_init__(self) -> None:
        for name in ("start", "stop", "step", "output_interval"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{value!r} must be a finite number", f"experiment.{name}")
        if self.step <= 0:
            raise ConfigError(f"{self.step!r} must be > 0", "experiment.step")
        if self.stop <= self.start:
            raise ConfigError(f"{self.stop!r} must be greater than start = {self.start!r}", "experiment.stop")
        if self.algorithm not in ALGORITHMS:
            raise ConfigError(f"{self.algorithm!r} must be one of {', '.join(ALGORITHMS)}", "experiment.algorithm")
        steps = (self.stop - self.start) / self.step
        if round(steps) < 1:  # the relative check below passes a horizon of zero steps
            raise ConfigError(
                f"{self.step!r} is longer than the horizon {self.stop - self.start!r} "
                f"(start {self.start!r}, stop {self.stop!r}): a run takes at least one whole step",
                "experiment.step",
            )
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise ConfigError(
                f"the horizon {self.stop - self.start!r} is not a whole number of steps of {self.step!r}", "experiment"
            )
        every = self.output_interval / self.step
        if self.output_interval < self.step or abs(every - round(every)) > 1e-6 * every:
            raise ConfigError(
                f"{self.output_interval!r} must be a whole multiple of step = {self.step!r}",
                "experiment.output_interval",
            )

    @property
    def n_steps(self) -> int:
        return round((self.stop - self.start) / self.step)

    @property
    def record_every(self) -> int:
        return round(self.output_interval / self.step)


def check_experiment(table: str, keys: dict[str, str] | None = None, **values: object) -> Experiment:
    """The Experiment of these values from a settings table, or its ConfigError naming the
    table's keys (`tune.step = 0 ...`, with keys={"step": "fine_step"} `tune.fine_step = 0 ...`)
    instead of experiment.*: the one horizon-and-step check for simulate, tune and campaign."""
    try:
        return Experiment(**values)  # type: ignore[arg-type]
    except ConfigError as error:
        name = (error.setting or "").removeprefix("experiment").removeprefix(".")
        raise ConfigError(error.refusal, f"{table}.{(keys or {}).get(name, name)}" if name else table) from None


@dataclass
class SystemDescription:
    """Components (instance -> FMU path), parameter values, connections, recorded variables."""

    components: dict[str, Path]
    connections: list[Connection]
    parameters: dict[str, dict[str, object]] = field(default_factory=dict)
    experiment: Experiment = field(default_factory=Experiment)
    record: list[str] | None = None  # "component.variable"; None records every output
    source: str = "<built-in>"
    roles: Roles | None = None  # what the recorded variables mean ([signals]); None: no metrics

    def with_parameters(self, values: dict[str, object]) -> SystemDescription:
        """A copy with "component.parameter" values merged over the stored ones."""
        return replace(self, parameters=self.merged_parameters(values))

    def merged_parameters(self, values: dict[str, object]) -> dict[str, dict[str, object]]:
        """The stored parameters with "component.parameter" values merged over them, by component
        (with_parameters' parameters, without copying the rest of the description)."""
        merged = {name: dict(params) for name, params in self.parameters.items()}
        for key, value in values.items():
            component, name = split_name(key, "parameter")
            merged.setdefault(component, {})[name] = value
        return merged


def split_name(text: str, what: str) -> tuple[str, str]:
    """'component.variable' -> (component, variable), or ConfigError naming the text."""
    component, dot, variable = text.strip().partition(".")
    if not dot or not component or not variable:
        raise ConfigError(f"{what} {text!r} must be written component.variable")
    return component, variable


def parse_connection(text: str) -> Connection:
    """Parse 'src.output -> dst.input'."""
    if not isinstance(text, str) or text.count("->") != 1:
        raise ConfigError(f"connection {text!r} must be written 'src.output -> dst.input'")
    left, right = text.split("->")
    src, output = split_name(left, "connection source")
    dst, input_ = split_name(right, "connection target")
    return Connection(src, output, dst, input_)


def read_toml(path: Path | str) -> dict:
    """Parse a TOML file, or ConfigError naming the file and what is wrong with it."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None


def read_settings_table(path: Path | str, name: str, keys: set[str], tables: tuple[str, ...] = ()) -> dict:
    """The [name] table of a settings file that holds only that table, its keys checked, and
    those of its keys in `tables` tables themselves."""
    data = read_toml(path)
    if set(data) - {name}:
        raise ConfigError(
            f"{path}: unknown table or key {sorted(set(data) - {name})[0]!r} (this file holds one [{name}] table)"
        )
    table = data.get(name, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {name} = {table!r} must be a table ([{name}])")
    if set(table) - keys:
        raise ConfigError(
            f"{path}: unknown key {name}.{sorted(set(table) - keys)[0]} (known: {', '.join(sorted(keys))})"
        )
    for key in sorted(set(tables) & set(table)):
        if not isinstance(table[key], dict):
            raise ConfigError(f"{path}: {name}.{key} = {table[key]!r} must be a table ([{name}.{key}])")
    return dict(table)


def check_seed(value: object, where: str) -> None:
    """Refuse a random seed numpy cannot take (it takes whole numbers >= 0), naming `where`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{value!r} must be a whole number >= 0", where)


def system_from_dict(
    data: dict, base: Path, fmu_dir: Path | str | None = None, source: str = "<dict>"
) -> SystemDescription:
    """Build a SystemDescription from parsed TOML, checking keys and shapes."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"unknown key {sorted(unknown)[0]!r} (known: {', '.join(sorted(_TOP_KEYS))})")
    if not isinstance(data.get("fmu_dir", ""), str):
        raise ConfigError(f"fmu_dir = {data['fmu_dir']!r} must be a folder name (a string)")
    if fmu_dir is None:
        fmu_dir = base / data["fmu_dir"] if "fmu_dir" in data else default_fmu_dir()
    fmu_dir = Path(fmu_dir)
    components = data.get("components")
    if not isinstance(components, dict) or not components:
        raise ConfigError("[components] must map instance names to FMUs")
    paths = {}
    for name, fmu in components.items():
        if not isinstance(fmu, str):
            raise ConfigError(f"components.{name} must be an FMU name or path, not {fmu!r}")
        paths[name] = _resolve_fmu(fmu, base, fmu_dir)
    connections = data.get("connections", [])
    if not isinstance(connections, list):
        raise ConfigError("connections must be a list of 'src.output -> dst.input' strings")
    parameters = data.get("parameters", {})
    if not isinstance(parameters, dict) or not all(isinstance(v, dict) for v in parameters.values()):
        raise ConfigError("[parameters] must hold one table per component")
    experiment = data.get("experiment", {})
    if not isinstance(experiment, dict):
        raise ConfigError(f"experiment = {experiment!r} must be a table ([experiment])")
    unknown = set(experiment) - _EXPERIMENT_KEYS
    if unknown:
        raise ConfigError(f"unknown key experiment.{sorted(unknown)[0]} (known: {', '.join(sorted(_EXPERIMENT_KEYS))})")
    record = data.get("record")
    if record is not None and not (isinstance(record, list) and all(isinstance(r, str) for r in record)):
        raise ConfigError("record must be a list of 'component.variable' strings")
    return SystemDescription(
        components=paths,
        connections=[parse_connection(text) for text in connections],
        parameters={name: dict(values) for name, values in parameters.items()},
        experiment=Experiment(**experiment),
        record=record,
        source=source,
        roles=roles_from_table(data["signals"]) if "signals" in data else None,
    )


def roles_from_table(table: object) -> Roles:
    """The [signals] table as Roles, its shape checked (the FMUs check the names: CoSimulation)."""
    if not isinstance(table, dict):
        raise ConfigError(f"signals = {table!r} must be a table ([signals])")
    known = {*_ROLE_KEYS, "estimates", "transient", "divergence"}
    if set(table) - known:
        raise ConfigError(f"unknown key signals.{sorted(set(table) - known)[0]} (known: {', '.join(sorted(known))})")
    for key in _ROLE_KEYS:
        if key not in table:
            raise ConfigError(f"signals.{key} is missing (the loop's {key}, as component.variable)")
        if not isinstance(table[key], str):
            raise ConfigError(f"signals.{key} = {table[key]!r} must be a component.variable string")
        split_name(table[key], f"signals.{key}")
    estimates = table.get("estimates", {})
    if not isinstance(estimates, dict) or not all(isinstance(v, str) for v in estimates.values()):
        raise ConfigError(f"signals.estimates = {estimates!r} must be a table of state = estimate names")
    for state, estimate in estimates.items():
        split_name(state, "signals.estimates state")
        split_name(estimate, f"signals.estimates.{state!r}")
    transient = table.get("transient", TRANSIENT)
    if isinstance(transient, bool) or not isinstance(transient, (int, float)) or not 0 <= transient < math.inf:
        raise ConfigError(f"signals.transient = {transient!r} must be a finite number >= 0 (seconds)")
    divergence = table.get("divergence", math.inf)
    if isinstance(divergence, bool) or not isinstance(divergence, (int, float)) or not divergence > 0:
        raise ConfigError(f"signals.divergence = {divergence!r} must be a number > 0 (a bound on |output|)")
    reference, output, control = (table[key].strip() for key in _ROLE_KEYS)
    return Roles(reference, output, control, tuple(estimates.items()), float(transient), float(divergence))


def _resolve_fmu(fmu: str, base: Path, fmu_dir: Path) -> Path:
    if fmu.endswith(".fmu") or "/" in fmu:
        path = Path(fmu)
        return path if path.is_absolute() else base / path
    return fmu_dir / f"{fmu}.fmu"


def default_fmu_dir() -> Path:
    """Where `orchestrator build` puts the FMUs by default: ./build/fmus."""
    return Path("build") / "fmus"
