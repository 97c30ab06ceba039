"""Studies: one TOML file that says everything a simulate, tune or campaign needs.

A study is a system description (`orchestrator.cosim.system`: components, connections,
parameters, experiment) with the loop's roles in [signals] (what the metrics read), a [tune]
table (what is tuned, over which scenarios, scored how) and a [campaign] table (which parameters
are drawn, which designs are compared). The paper's HGO-FL, EHGO-FL and PID problems are the
built-in studies (orchestrator/systems/*.toml); a user's study names its own FMUs:

    connections = ["signals.yr -> controller.yr", "controller.u -> plant.Tc", "plant.T -> observer.y"]
    [components]
    plant = "fmus/MyPlant.fmu"        # a path relative to the file, or a name in the FMU folder
    [signals]
    reference = "signals.yr"
    output = "plant.T"
    input = "controller.u"
    [tune.gains]                      # what is tuned: "component.parameter" = [low, high]
    "controller.k_e" = [0.5, 30.0]
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from analysis.metrics import ESTIMATION_METRICS
from fmus.components.problem import CONTROLLER_KINDS, PARAMETER_KIND, Roles, controller_kind, interval
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.system import SystemDescription, read_toml, split_name, system_from_dict

_TABLES = ("tune", "campaign")  # the study's own tables; the rest is the system


@dataclass(frozen=True)
class Study:
    """A loop, its roles and what a tune and a campaign of it do.

    name: the study's name in labels (the file's stem, the built-in kind's label); system: the
    loop, carrying its roles; tune, campaign: the [tune] and [campaign] tables as written
    (TuneSettings and CampaignSettings check them); base: the folder relative paths in them
    resolve in; builtin: the controller kind of a built-in study, None for a user's."""

    name: str
    system: SystemDescription
    tune: Mapping[str, object] = field(default_factory=dict)
    campaign: Mapping[str, object] = field(default_factory=dict)
    base: Path = field(default_factory=Path.cwd)
    builtin: str | None = None

    @property
    def source(self) -> str:
        return self.system.source

    @property
    def roles(self) -> Roles:
        """The roles; a study without [signals] is refused when read, so there are some."""
        assert self.system.roles is not None, "study_from_dict refuses a study without [signals]"
        return self.system.roles


def study_from_dict(
    data: dict, base: Path, fmu_dir: Path | str | None, source: str, name: str, builtin: str | None = None
) -> Study:
    """A Study from parsed TOML: its [tune] and [campaign] tables, the rest a system with roles."""
    tables = {}
    for key in _TABLES:
        table = data.get(key, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{key} = {table!r} must be a table ([{key}])")
        tables[key] = table
    system = system_from_dict({k: v for k, v in data.items() if k not in _TABLES}, base, fmu_dir, source)
    if system.roles is None:
        raise ConfigError(
            "no [signals] table: a study names the loop's reference, output and input "
            '(e.g. reference = "signals.yr", output = "plant.T", input = "controller.u")'
        )
    return Study(name, system, tables["tune"], tables["campaign"], base, builtin)


def load_study(path: Path | str, fmu_dir: Path | str | None = None) -> Study:
    """Read a study file; ConfigError names the file and what is wrong."""
    path = Path(path)
    try:
        return study_from_dict(read_toml(path), path.parent, fmu_dir, str(path), path.stem)
    except ConfigError as error:
        text = str(error)
        raise ConfigError(text if text.startswith(f"{path}:") else f"{path}: {text}") from None


def builtin_study(controller: str = "fl", fmu_dir: Path | str | None = None) -> Study:
    """The paper's loop with the controller kind `controller` (fl, ehgo, pid) as a study."""
    from orchestrator.systems import builtin_system

    system = builtin_system(controller, fmu_dir)  # refuses an unknown kind
    kind = controller_kind(controller)
    return Study(kind.label, system, builtin=kind.name)


def kind_of_gains(gains: Mapping[str, object]) -> tuple[str, dict[str, tuple[float, float]]]:
    """The controller kind whose tuned FMU parameters `gains` ("component.parameter" -> [low,
    high]) are, and the bounds by the kind's gain names; for a set that is no kind's, PARAMETER_KIND
    and the bounds by "component.parameter" (a plain search over them). ConfigError for a range
    that is not a [low, high] pair, naming its key."""
    bounds = {p: interval(pair, f'tune.gains."{p}"', ConfigError) for p, pair in gains.items()}
    for kind in CONTROLLER_KINDS.values():
        if set(gains) == set(kind.gains.values()):
            name = {parameter: gain for gain, parameter in kind.gains.items()}
            return kind.name, {name[p]: bounds[p] for p in gains}
    return PARAMETER_KIND, bounds


def study_kind(study: Study) -> str:
    """The controller kind of a study's designs: a built-in study's, the kind its [tune.gains]
    are, or its [tune] controller (default fl)."""
    if study.builtin is not None:
        return study.builtin
    gains = study.tune.get("gains")
    if isinstance(gains, dict) and gains:
        return kind_of_gains(gains)[0]
    try:
        return controller_kind(str(study.tune.get("controller", "fl")), "tune.controller").name
    except ValueError as error:
        raise ConfigError(f"{study.source}: {error}") from None


def check_roles_for(study: Study, table: str, weights: object = None, requirements: object = None) -> None:
    """Refuse a weight or requirement on a metric that needs a role the study lacks: the
    estimation term and metrics need [signals] estimates (without a weight or requirement
    asking for them they are left out: NaN in a run's metrics, absent from a summary)."""
    if study.roles.estimates:
        return
    lacking = "needs the [signals] estimates (state = estimate), and this study names none"
    if isinstance(weights, dict) and weights.get("estimation"):
        raise ConfigError(f"{study.source}: {table}.weights.estimation = {weights['estimation']!r}: the term {lacking}")
    limits = requirements if isinstance(requirements, dict) else {}
    for metric, limit in limits.items():
        if metric in ESTIMATION_METRICS:
            raise ConfigError(f"{study.source}: {table}.requirements.{metric} = {limit!r}: it {lacking}")


def check_parameters(system: SystemDescription, names: Iterable[str], where: str) -> None:
    """Refuse a name in `names` ("component.parameter") that is not a parameter of that
    component's FMU, naming `where` (the table) and the key, before any FMU is loaded."""
    from fmpy import read_model_description

    for name in names:
        component, variable = split_name(name, f'{where}."{name}"')
        if component not in system.components:
            raise ConfigError(f'{where}."{name}": no component named {component!r} ({", ".join(system.components)})')
        path = system.components[component]
        variables = read_model_description(str(path)).modelVariables
        causality = next((v.causality for v in variables if v.name == variable), None)
        if causality is None:
            raise ConfigError(f'{where}."{name}": {component} ({path.name}) has no variable {variable!r}')
        if causality != "parameter":
            article = "an" if causality in ("input", "output") else "a"
            raise ConfigError(f'{where}."{name}": {name} is {article} {causality}, not a parameter')


def model_names(system: SystemDescription) -> dict[str, str]:
    """Each component's FMU model name (modelDescription.xml's modelName), by instance."""
    from fmpy import read_model_description

    return {name: read_model_description(str(path)).modelName for name, path in system.components.items()}


def certificate_scope(system: SystemDescription, controller: str) -> str | None:
    """None when the loop is the built-in study's of `controller` (the loop the certificate
    models: the same FMU models), else the words saying what a certificate covers."""
    from orchestrator.systems import builtin_system

    ours = sorted(path.stem for path in builtin_system(controller).components.values())
    theirs = model_names(system)
    if sorted(theirs.values()) == ours:
        return None
    kind = controller_kind(controller)
    others = ", ".join(f"{name} ({model})" for name, model in theirs.items() if model not in ours)
    return (
        f"certifies the design model only: the paper's CSTR over its (Da, b, gamma) box with the {kind.label} law, "
        f"not this study's loop, whose {others or 'components'} it does not model; the study's own runs "
        f"(tune, campaign) are what validate the design on it"
    )
