"""The whole closed loop as one FMI 2.0 co-simulation FMU (fmpy's container FMU).

A tool that cannot wire four FMUs (or should not have to) gets one: `export_closed_loop_fmu`
packs a system's FMUs, its connections and its parameter values into a container FMU that
fmpy 0.3.32 ships (a Rust implementation of the FMI 2.0 co-simulation API, binaries in
fmpy/container_fmu/binaries; it reads resources/container.json and instantiates the nested
FMUs from resources/<instance>/). The nested FMUs may be FMI 2.0 or FMI 3.0, mixed: the container
loads each through its own version's API (container.json's fmiMajorVersion) and copies Real and
Float64 values alike; the container itself is FMI 2.0, its variables typed in 2.0's words.

What one container doStep does (fmpy's container-fmu, lib.rs `doFixedStep`): it steps every
nested FMU from t to t + h with the inputs it holds (one after another; `parallelDoStep` would
use threads, which pythonfmu FMUs embedding one Python interpreter gain nothing from), then
copies every connection, in the order listed in container.json, with one fmi2GetReal on the
source and one fmi2SetReal on the destination. A communication step of n * h is n such fixed
steps. fmi2ExitInitializationMode copies the connections once, *before* the nested FMUs leave
initialization mode, and never again before the first step.

So the coupling is Jacobi for the dynamic components (plant, observer, signals step in parallel
on the values of the communication point t_k), and the direct-feedthrough controller is
resolved at every communication point: its input connections are listed before its output
connections, so at t_k it sees this point's observer estimates and reference, and the plant and
observer step [t_k, t_k + h] with u_k = u(xhat_k, yr_k, dyr_k), y_k and d_k. That is neither the
master's Gauss-Seidel (order signals, controller, plant, observer: the controller sees the
reference of t_{k+1}, the plant the disturbance of t_{k+1}, the observer y_{k+1}) nor its Jacobi
(every input read from the outputs of t_k, u's own included, so u is one step older: u of
xhat_{k-1}). All three are zero-order holds that agree to first order in h; the tests measure
the difference and show it halves with h. At the start the initialization copy reads the
outputs in Initialization Mode, which FMI 2.0 allows and our FMUs answer (they compute their
outputs when read there), so the first step already uses u_0 = u(xhat_0, yr_0, dyr_0).

Names, chosen for a user of another tool: the outputs are the loop's roles (a study's [signals]:
output, input, reference, the estimates and their true states, then the disturbances the
reference's component feeds the plant), each named as its variable (`y`, `u`, `yr`, `xhat1`,
`xhat2`, `x1`, `x2`, `d` in the paper's loop; `component.variable` when two share a name); every
parameter of every component is a container parameter named `component.parameter`
(variableNamingConvention="structured", so tools show plant / observer / controller / signals
groups). The prefix is needed: `Da`, `b` and `gamma`
exist in the plant (the true process) and in the observer and the controller (their nominal
model); a bare `Da` would hide which one a value changes. The names are also the master's
parameter keys (`--set observer.epsilon=0.3`, tune.json gains), so a tuned design carries over
unchanged. The start values are the system's values merged with `parameters`.
"""

from __future__ import annotations

import graphlib
import hashlib
import json
import shutil
import tempfile
import uuid
from pathlib import Path

from fmus import compat
from fmus.archive import ArchiveError, read_entries, write_zip
from orchestrator.cosim.errors import ConfigError, RunError
from orchestrator.cosim.instances import kind
from orchestrator.cosim.master import distinct_units
from orchestrator.cosim.system import Connection, SystemDescription, split_name

# The words of the true states of our plant FMU (model.variable) in the container's descriptions.
_STATE_WORDS = {"CSTRPlant.x1": "plant concentration", "CSTRPlant.x2": "plant temperature"}
# fmpy's container binaries: fmpy folder (FMI 3's platform name) -> FMI 2 platform folder, file.
_BINARIES = {
    "x86_64-linux": ("linux64", "container_fmu.so"),
    "x86_64-windows": ("win64", "container_fmu.dll"),
    "x86_64-darwin": ("darwin64", "container_fmu.dylib"),
}
MODEL_IDENTIFIER = "container_fmu"


def export_closed_loop_fmu(
    system: SystemDescription,
    out: Path | str,
    parameters: dict[str, object] | None = None,
    outputs: dict[str, str] | None = None,
    model_name: str = "ClosedLoop",
) -> Path:
    """Write the system (default: the whole FL or PID loop) as one co-simulation FMU at `out`.

    `parameters` ("component.parameter" -> value, e.g. a tuned {"observer.epsilon": 0.3}) are
    merged over the system's parameter values; the result becomes the start values of the
    container's parameters, which carry the same "component.parameter" names. `outputs` maps
    container output names to "component.variable" (default: the roles', `loop_outputs`). The default experiment
    is the system's; the container's fixed step is the system's step, and a communication step
    must be a whole multiple of it. The FMU is checked with fmpy's validation before it is kept.

    Bad input raises ConfigError naming it: a missing or broken FMU, an unknown component,
    parameter or output, a parameter that is not one (the same checks as the master's, which
    loads the system once to make them). Returns `out`.
    """
    from fmpy.validation import validate_fmu

    from orchestrator.cosim.algorithm import check_structure
    from orchestrator.cosim.master import check_runs

    out = Path(out)
    if out.suffix != ".fmu":
        raise ConfigError(f"{out}: the file name of an FMU must end in .fmu")
    merged = system.with_parameters(parameters or {})
    # The system's structure from the FMUs' descriptions, no instance made: FMUs, connections,
    # causalities, unconnected inputs, algebraic loops, each output's direct feedthrough.
    structure = check_structure(merged)
    check_runs(merged)  # parameter names and values, and the FMUs' own checks at initialization
    descriptions = {name: component.md for name, component in structure.components.items()}
    feedthrough = {name: component.feedthrough for name, component in structure.components.items()}
    fed = set(structure.fed)
    # The master's checked and coerced values, in the order of merged.parameters.
    resolved = structure.check_parameters(merged.parameters)
    keys = [(component, name) for component, params in merged.parameters.items() for name in params]
    values = {key: setting[3] for key, setting in zip(keys, resolved, strict=True)}
    roles = loop_outputs(merged, {name: md.modelName for name, md in descriptions.items()})
    if outputs is None:  # the loop's roles this system has
        outputs = {name: source for name, (source, _) in roles.items() if _real_output(descriptions, source)}
        if not outputs:
            raise ConfigError(
                f"the system has none of the loop's outputs ({', '.join(s for s, _ in roles.values())}); "
                f"name the container's outputs"
            )
    for name, source in outputs.items():
        component, variable = split_name(source, f"container output {name}")
        if component not in descriptions:
            raise ConfigError(
                f"container output {name} = {source}: no component named {component!r} "
                f"(components: {', '.join(descriptions)})"
            )
        if not _real_output(descriptions, source):
            raise ConfigError(f"container output {name} = {source}: {component} has no Real output {variable!r}")

    connections = order_connections(merged.connections, feedthrough)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cstr_container_") as tmp:
        described = dict(roles.values())  # a role's words, for an output named or not
        entries = _container_entries(
            merged, descriptions, values, fed, outputs, described, connections, model_name, Path(tmp)
        )
    target = write_zip(out, entries)
    problems = validate_fmu(str(target))  # fmpy's: schema, names, ModelStructure, start values, units
    if problems:
        target.unlink()
        raise RunError(f"the exported FMU fails fmpy's validation: {problems[0]}")
    return target


def loop_outputs(system: SystemDescription, models: dict[str, str]) -> dict[str, tuple[str, str]]:
    """The container outputs of a loop, from its roles (models: each component's FMU model name):
    name -> ("component.variable", what it is); a system without roles is refused. In order:
    the output, the input, the reference, the estimates, their true states, then the outputs of
    the reference's component that feed the output's (the disturbances); each named as its
    variable, or as "component.variable" when an earlier one has that name."""
    roles = system.roles
    if roles is None:
        raise ConfigError(f"{system.source}: the loop has no roles ([signals]) to name the FMU's outputs by")
    plant, signals = roles.output.partition(".")[0], roles.reference.partition(".")[0]
    entries = [
        (roles.output, "measured plant output"),
        (roles.input, "control input"),
        (roles.reference, "reference"),
        *((estimate, f"observer estimate of {state.partition('.')[2]}") for state, estimate in roles.estimates),
        *((state, "") for state, _ in roles.estimates),
        *((f"{c.src}.{c.output}", "disturbance") for c in system.connections if (c.src, c.dst) == (signals, plant)),
    ]
    outputs: dict[str, tuple[str, str]] = {}
    for source, what in entries:
        if any(source == taken for taken, _ in outputs.values()):
            continue
        component, _, variable = source.partition(".")
        if not what:  # a true state
            what = f"{_STATE_WORDS.get(f'{models.get(component)}.{variable}', source)}, the true state"
        outputs[source if variable in outputs else variable] = (source, f"{what} ({source})")
    return outputs


def order_connections(connections: list[Connection], feedthrough: dict[str, dict[str, list[str]]]) -> list[Connection]:
    """The connections in the order the container copies them: a connection out of a
    direct-feedthrough output after every connection into the inputs it depends on, so the
    copy reads an output already updated from this communication point's inputs; otherwise
    the declared order. (The master refuses algebraic loops, so the order exists.)"""
    into: dict[tuple[str, str], list[int]] = {}
    for index, c in enumerate(connections):
        into.setdefault((c.dst, c.input), []).append(index)
    graph: graphlib.TopologicalSorter[int] = graphlib.TopologicalSorter()
    for index, c in enumerate(connections):
        graph.add(index)
        for i in feedthrough.get(c.src, {}).get(c.output, []):
            for before in into.get((c.src, i), []):
                graph.add(index, before)
    graph.prepare()
    order = []
    while graph.is_active():
        ready = sorted(graph.get_ready())
        order.extend(ready)
        graph.done(*ready)
    return [connections[i] for i in order]


# --- writing -------------------------------------------------------------------------------


def _real_output(descriptions: dict, source: str) -> bool:
    component, _, variable = source.partition(".")
    md = descriptions.get(component)
    return md is not None and any(
        v.name == variable and v.causality == "output" and kind(v) == "Real" for v in md.modelVariables
    )


def _container_entries(
    system: SystemDescription,
    descriptions: dict,
    values: dict,
    fed: set,
    outputs: dict[str, str],
    described: dict[str, str],
    connections: list[Connection],
    model_name: str,
    tmp: Path,
) -> dict[str, bytes]:
    """The files of the container FMU: modelDescription.xml, resources/container.json, the
    nested FMUs extracted under resources/<instance>/, the container binaries."""
    from fmpy.container_fmu import Configuration
    from fmpy.container_fmu.config import Component
    from fmpy.container_fmu.config import Connection as ContainerConnection

    # Each nested FMU under the name of its instance (fmpy names the folder after the file).
    components = {}
    for name, path in system.components.items():
        copy = tmp / "nested" / f"{name}.fmu"
        copy.parent.mkdir(exist_ok=True)
        shutil.copyfile(path, copy)
        components[name] = Component(name=name, filename=copy, modelDescription=descriptions[name])
    inner = {name: {v.name: v for v in md.modelVariables} for name, md in descriptions.items()}
    variables, mappings, inputs = _container_variables(components, inner, values, fed, outputs, described)
    description = _container_description(system, descriptions, variables, len(outputs), inputs, connections, model_name)
    configuration = Configuration(
        parallelDoStep=False,
        modelDescription=description,
        components=list(components.values()),
        connections=[
            ContainerConnection(components[c.src], [inner[c.src][c.output]], components[c.dst], [inner[c.dst][c.input]])
            for c in connections
        ],
        variableMappings=mappings,
    )
    return {**_configuration_entries(description, configuration, tmp), **_nested_entries(system, components)}


def _container_variables(components: dict, inner: dict, values: dict, fed: set, outputs: dict, described: dict):
    """The container's variables (its outputs first, then the nested parameters and unfed
    inputs, numbered from 1), their mappings onto the nested variables, and its inputs."""
    from fmpy.model_description import ModelVariable

    # No declared independent variable (FMI 2.0: then it is "time" implicitly); the container
    # answers value reference 0 with its time, variable i is container.json's variables[i - 1].
    variables, mappings, inputs = [], {}, []
    for name, source in outputs.items():
        component, variable = split_name(source, "output")
        v = inner[component][variable]
        container_variable = ModelVariable(
            name=name,
            type="Real",
            causality="output",
            variability="continuous",
            initial="calculated",
            unit=v.unit,
            canHandleMultipleSetPerTimeInstant=False,
            description=described.get(source, source),
        )
        variables.append(container_variable)
        mappings[container_variable] = [(components[component], v)]
    for component, by_name in inner.items():
        for v in by_name.values():
            # Parameters, and inputs no connection feeds (they become the container's inputs).
            if v.causality != "parameter" and not (v.causality == "input" and (component, v.name) not in fed):
                continue
            container_variable = ModelVariable(
                name=f"{component}.{v.name}",
                type=kind(v),  # the container is FMI 2.0, whatever the nested FMU's version
                causality=v.causality,
                variability=v.variability,
                unit=v.unit,
                initial="exact" if v.causality == "parameter" else None,
                start=_literal(values.get((component, v.name), _start(v))),
                description=v.description,
                canHandleMultipleSetPerTimeInstant=False,
            )
            variables.append(container_variable)
            mappings[container_variable] = [(components[component], v)]
            if v.causality == "input":
                inputs.append(container_variable)
    seen_names = set()
    for variable in variables:
        if variable.name in seen_names:
            raise ConfigError(f"container variable {variable.name!r} would be declared twice (rename the output)")
        seen_names.add(variable.name)
    for index, variable in enumerate(variables, start=1):
        variable.valueReference = index
    return variables, mappings, inputs


def _container_description(
    system: SystemDescription,
    descriptions: dict,
    variables: list,
    n_outputs: int,
    inputs: list,
    connections: list[Connection],
    model_name: str,
):
    """The container's model description, its GUID derived from what the FMU holds."""
    from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, Unknown

    experiment = system.experiment
    output_variables = variables[:n_outputs]
    description = ModelDescription(
        fmiVersion="2.0",
        modelName=model_name,
        description=f"Closed loop {', '.join(system.components)} as one FMU (fmpy container FMU); "
        f"connections: {'; '.join(str(c) for c in connections)}",
        generationTool="cstr-cosim orchestrator.container (fmpy container FMU)",
        variableNamingConvention="structured",
        defaultExperiment=DefaultExperiment(
            startTime=repr(float(experiment.start)),
            stopTime=repr(float(experiment.stop)),
            stepSize=repr(float(experiment.step)),
        ),
        coSimulation=CoSimulation(modelIdentifier=MODEL_IDENTIFIER, fixedInternalStepSize=float(experiment.step)),
        unitDefinitions=distinct_units(descriptions.values()),
        modelVariables=variables,
        # Without container inputs no output depends on one; with some, any may (not derived).
        outputs=[Unknown(variable=v, dependencies=None if inputs else []) for v in output_variables],
        initialUnknowns=[Unknown(variable=v) for v in output_variables],
    )
    # The token ties container.json to the modelDescription: derived from what the FMU holds.
    digest = hashlib.sha256(
        json.dumps(
            {
                "guids": {n: md.guid for n, md in descriptions.items()},
                "variables": [(v.name, v.type, v.start) for v in variables],
                "connections": [str(c) for c in connections],
                "step": experiment.step,
                "experiment": [experiment.start, experiment.stop],
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()
    description.guid = "{" + str(uuid.UUID(digest[:32])) + "}"
    return description


def _configuration_entries(description, configuration, tmp: Path) -> dict[str, bytes]:
    """modelDescription.xml and resources/container.json, as fmpy writes them."""
    from fmpy.container_fmu import write_configuration
    from fmpy.model_description import write_model_description

    write_model_description(description, tmp / "modelDescription.xml")
    write_configuration(configuration, tmp / "container.json")
    config = json.loads((tmp / "container.json").read_text())
    for connection in config["connections"]:  # the types fmpy's container knows (fmus.compat)
        connection["variableType"] = compat.container_variable_type(connection["variableType"])
    return {
        "modelDescription.xml": (tmp / "modelDescription.xml").read_bytes(),
        "resources/container.json": json.dumps(config, indent=2).encode(),
    }


def _nested_entries(system: SystemDescription, components: dict) -> dict[str, bytes]:
    """The nested FMUs' files under resources/<instance>/, and the container's binaries for
    the platforms every nested FMU has."""
    from fmpy import container_fmu

    entries, nested_platforms = {}, None
    for name, component in components.items():
        try:
            files = read_entries(component.filename, label=str(system.components[name]))
        except ArchiveError as error:
            raise ConfigError(f"component {name}: {error}") from None
        entries.update({f"resources/{name}/{filename}": data for filename, data in files.items()})
        platforms = {n.split("/")[1] for n in files if n.startswith("binaries/") and n.count("/") >= 2}
        platforms = {_BINARIES[p][0] if p in _BINARIES else p for p in platforms}  # FMI 3.0's names as 2.0's
        nested_platforms = platforms if nested_platforms is None else nested_platforms & platforms
    binaries = Path(container_fmu.__file__).parent / "binaries"
    for folder, (platform, library) in _BINARIES.items():
        if platform in (nested_platforms or set()) and (binaries / folder / library).is_file():
            entries[f"binaries/{platform}/{library}"] = (binaries / folder / library).read_bytes()
    return entries


def _start(v):
    """A variable's start value as Python value."""
    if kind(v) == "Real":
        return float(v.start)
    if kind(v) == "Integer":
        return int(v.start)
    if v.type == "Boolean":
        return v.start in ("true", "1", True)
    return v.start if v.start is not None else ""


def _literal(value) -> str:
    """A start value as the modelDescription and container.json write it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)
