"""SSP 1.0 export of a system, for other FMI tools (libcosim, fmpy.simulate_ssp, ...).

An exported .ssp holds
- SystemStructure.ssd: one system with a component per instance (its connectors: the
  connected inputs, every output and every parameter, typed and with units), the connections,
  a DefaultExperiment with the Open Simulation Platform's fixed-step annotation (libcosim reads
  its step from it) and ours (output interval, coupling algorithm);
- resources/<FMU>.fmu: the FMUs themselves (FMI 2.0 or 3.0; SSP 1.0 types a 3.0 FMU's Float64
  and Int32 connectors and parameters as Real and Integer);
- resources/<instance>.ssv: one parameter set per instance with every parameter's value (the
  system's values over the FMU's start values), bound to it by a ParameterBinding. Every set
  carries the same name (PARAMETER_SET), since importers that apply parameter sets by name
  (ECOS-style) then apply one set to the whole system.

`orchestrator.cosim.ssp` reads such archives back.
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree

from fmus.archive import write_zip
from orchestrator.cosim.algorithm import check_structure
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import check_runs, distinct_units, kind
from orchestrator.cosim.ssp import FMU_TYPE, OSP, OSP_TYPE, OUR_TYPE, OURS, SSC, SSD, SSD_NAME, SSV, tag
from orchestrator.cosim.system import Experiment, SystemDescription


def export_ssp(
    system: SystemDescription,
    out: Path | str,
    parameters: dict[str, object] | None = None,
    name: str = "CSTRClosedLoop",
) -> Path:
    """Write `system` (with "component.parameter" overrides) as an SSP 1.0 archive at `out`.

    The system is first built by the master, so an archive is only written for a system that
    runs here: every name, type, connection and parameter value is checked against the FMUs.
    """
    out = Path(out)
    if out.suffix != ".ssp":
        raise ConfigError(f"{out}: an SSP archive's name must end in .ssp")
    system = system.with_parameters(parameters or {})
    check_runs(system)  # refuses a system that cannot run, naming what is wrong
    structure = check_structure(system)
    models = {instance: component.md for instance, component in structure.components.items()}
    fed = set(structure.fed)  # (component, input) pairs a connection feeds
    entries, source_of = _fmu_entries(system)
    root = ElementTree.Element(
        tag(SSD, "SystemStructureDescription"), version="1.0", name=name, generationTool="cstr-cosim"
    )
    ssd_system = ElementTree.SubElement(root, tag(SSD, "System"), name=name)
    elements = ElementTree.SubElement(ssd_system, tag(SSD, "Elements"))
    for instance, md in models.items():
        component = ElementTree.SubElement(
            elements,
            tag(SSD, "Component"),
            name=instance,
            type=FMU_TYPE,
            source=source_of[instance],
            implementation="CoSimulation",
        )
        connectors = ElementTree.SubElement(component, tag(SSD, "Connectors"))
        given, values = system.parameters.get(instance, {}), {}
        for v in md.modelVariables:
            connected = v.causality == "input" and (instance, v.name) in fed
            if v.causality == "parameter" or (v.causality == "input" and not connected):
                values[v.name] = (kind(v), given.get(v.name, v.start))  # an open input: its start value
            if v.causality == "output" or v.causality == "parameter" or connected:
                connector = ElementTree.SubElement(connectors, tag(SSD, "Connector"), name=v.name, kind=v.causality)
                ElementTree.SubElement(connector, tag(SSC, kind(v)), **({"unit": v.unit} if v.unit else {}))
        ssv = f"resources/{instance}.ssv"
        entries[ssv] = _parameter_set(PARAMETER_SET, values)
        bindings = ElementTree.SubElement(component, tag(SSD, "ParameterBindings"))
        ElementTree.SubElement(
            bindings, tag(SSD, "ParameterBinding"), type="application/x-ssp-parameter-set", source=ssv
        )
    connections = ElementTree.SubElement(ssd_system, tag(SSD, "Connections"))
    for c in system.connections:
        ElementTree.SubElement(
            connections,
            tag(SSD, "Connection"),
            startElement=c.src,
            startConnector=c.output,
            endElement=c.dst,
            endConnector=c.input,
        )
    _units(root, models)
    _default_experiment(root, system.experiment)
    entries[SSD_NAME] = _xml(root)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_zip(out, entries)


def _fmu_entries(system: SystemDescription) -> tuple[dict[str, bytes], dict[str, str]]:
    """The archive's FMUs (each file once, however many instances use it) and each instance's."""
    entries, sources, source_of = {}, {}, {}
    for instance, path in system.components.items():
        key = Path(path).resolve()
        if key not in sources:
            target = f"resources/{Path(path).name}"
            if target in entries:
                target = f"resources/{instance}_{Path(path).name}"
            entries[target] = Path(path).read_bytes()
            sources[key] = target
        source_of[instance] = sources[key]
    return entries, source_of


def _default_experiment(root: ElementTree.Element, experiment: Experiment) -> None:
    """The DefaultExperiment, with the OSP fixed-step annotation (libcosim's step) and ours."""
    default = ElementTree.SubElement(
        root,
        tag(SSD, "DefaultExperiment"),
        startTime=repr(float(experiment.start)),
        stopTime=repr(float(experiment.stop)),
    )
    annotations = ElementTree.SubElement(default, tag(SSD, "Annotations"))
    osp = ElementTree.SubElement(annotations, tag(SSC, "Annotation"), type=OSP_TYPE)
    algorithm = ElementTree.SubElement(osp, tag(OSP, "Algorithm"))
    ElementTree.SubElement(algorithm, tag(OSP, "FixedStepAlgorithm"), baseStepSize=repr(float(experiment.step)))
    ours = ElementTree.SubElement(annotations, tag(SSC, "Annotation"), type=OUR_TYPE)
    ElementTree.SubElement(
        ours,
        tag(OURS, "Experiment"),
        step=repr(float(experiment.step)),
        outputInterval=repr(float(experiment.output_interval)),
        algorithm=experiment.algorithm,
    )


def _units(root: ElementTree.Element, models: dict) -> None:
    """The FMUs' unit definitions, once each, as SSP units (SI exponents, factor, offset)."""
    units = distinct_units(models.values())
    if not units:
        return
    table = ElementTree.Element(tag(SSD, "Units"))
    for definition in units:
        base = definition.baseUnit
        unit = ElementTree.SubElement(table, tag(SSC, "Unit"), name=definition.name)
        attributes: dict[str, str] = {}
        if base is not None:
            for key in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                if getattr(base, key):
                    attributes[key] = str(getattr(base, key))
            if base.factor != 1.0:
                attributes["factor"] = repr(float(base.factor))
            if base.offset != 0.0:
                attributes["offset"] = repr(float(base.offset))
        ElementTree.SubElement(unit, tag(SSC, "BaseUnit"), attributes)
    root.insert(1, table)  # after System, before DefaultExperiment, as the schema orders them


PARAMETER_SET = "parameters"  # the name of every exported parameter set: one set for the system


def _parameter_set(name: str, values: dict[str, tuple[str, object]]) -> bytes:
    root = ElementTree.Element(tag(SSV, "ParameterSet"), version="1.0", name=name)
    parameters = ElementTree.SubElement(root, tag(SSV, "Parameters"))
    for variable, (type_name, value) in values.items():
        parameter = ElementTree.SubElement(parameters, tag(SSV, "Parameter"), name=variable)
        ElementTree.SubElement(parameter, tag(SSV, type_name), value=_text(type_name, value))
    return _xml(root)


def _text(kind: str, value: object) -> str:
    if kind == "Real":
        return repr(float(value))  # type: ignore[arg-type]  # a Real variable's value is a number
    if kind == "Boolean":
        return "true" if value in (True, "true", "1", 1) else "false"
    return str(value if value is not None else "")


def _xml(root: ElementTree.Element) -> bytes:
    ElementTree.indent(root)
    return ElementTree.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"
