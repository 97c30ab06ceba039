"""SSP 1.0 archives of a system: exported for other FMI tools, read back as a system description.

An exported .ssp holds
- SystemStructure.ssd: one system with a component per instance (its connectors: the
  connected inputs, every output and every parameter, typed and with units), the connections,
  a DefaultExperiment with the Open Simulation Platform's fixed-step annotation (libcosim reads
  its step from it) and ours (output interval, coupling algorithm);
- resources/<FMU>.fmu: the FMUs themselves;
- resources/<instance>.ssv: one parameter set per instance with every parameter's value (the
  system's values over the FMU's start values), bound to it by a ParameterBinding. Every set
  carries the same name (PARAMETER_SET), since importers that apply parameter sets by name
  (ECOS-style) then apply one set to the whole system.

Reading accepts what our export writes and the common subset other tools write: one flat
system of FMU components, connections between them, parameter sets inline or in .ssv files
(with an optional prefix), and refuses the rest (nested systems, signal dictionaries,
transformations, parameter mappings) with a message naming it. The .ssd and .ssv files are
checked against the SSP 1.0 schemas that fmpy ships. An archive's FMUs are extracted once into
a folder named after the archive's content hash under the system's temporary directory.
"""
from __future__ import annotations

import hashlib
import math
import tempfile
import zipfile
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree

from fmus.archive import escaping_entry, write_zip
from orchestrator.system import ALGORITHMS, ConfigError, Connection, Experiment, SystemDescription

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OURS = "urn:cstr-cosim:ssp"
OSP_TYPE, OUR_TYPE = "com.opensimulationplatform", "org.cstr-cosim.experiment"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"
for _prefix, _uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV), ("osp", OSP), ("cstr", OURS)):
    ElementTree.register_namespace(_prefix, _uri)  # libcosim matches these prefixes literally


def _tag(namespace: str, name: str) -> str:
    return f"{{{namespace}}}{name}"


# --- export ---------------------------------------------------------------------------------

def export_ssp(system: SystemDescription, out: Path | str, parameters: dict[str, object] | None = None,
               name: str = "CSTRClosedLoop") -> Path:
    """Write `system` (with "component.parameter" overrides) as an SSP 1.0 archive at `out`.

    The system is first built by the master, so an archive is only written for a system that
    runs here: every name, type, connection and parameter value is checked against the FMUs.
    """
    from orchestrator.master import CoSimulation

    out = Path(out)
    if out.suffix != ".ssp":
        raise ConfigError(f"{out}: an SSP archive's name must end in .ssp")
    system = system.with_parameters(parameters or {})
    with CoSimulation(system) as cosim:  # refuses a system that cannot run, naming what is wrong
        models = {instance: component.md for instance, component in cosim.components.items()}
        fed = set(cosim.fed)  # (component, input) pairs a connection feeds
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
    root = ElementTree.Element(_tag(SSD, "SystemStructureDescription"), version="1.0", name=name,
                               generationTool="cstr-cosim")
    ssd_system = ElementTree.SubElement(root, _tag(SSD, "System"), name=name)
    elements = ElementTree.SubElement(ssd_system, _tag(SSD, "Elements"))
    for instance, md in models.items():
        component = ElementTree.SubElement(elements, _tag(SSD, "Component"), name=instance, type=FMU_TYPE,
                                           source=source_of[instance], implementation="CoSimulation")
        connectors = ElementTree.SubElement(component, _tag(SSD, "Connectors"))
        given, values = system.parameters.get(instance, {}), {}
        for v in md.modelVariables:
            connected = v.causality == "input" and (instance, v.name) in fed
            if v.causality == "parameter" or (v.causality == "input" and not connected):
                values[v.name] = (v.type, given.get(v.name, v.start))  # an open input: its start value
            if v.causality == "output" or v.causality == "parameter" or connected:
                connector = ElementTree.SubElement(connectors, _tag(SSD, "Connector"), name=v.name, kind=v.causality)
                ElementTree.SubElement(connector, _tag(SSC, v.type), **({"unit": v.unit} if v.unit else {}))
        ssv = f"resources/{instance}.ssv"
        entries[ssv] = _parameter_set(PARAMETER_SET, values)
        bindings = ElementTree.SubElement(component, _tag(SSD, "ParameterBindings"))
        ElementTree.SubElement(bindings, _tag(SSD, "ParameterBinding"), type="application/x-ssp-parameter-set",
                               source=ssv)
    connections = ElementTree.SubElement(ssd_system, _tag(SSD, "Connections"))
    for c in system.connections:
        ElementTree.SubElement(connections, _tag(SSD, "Connection"), startElement=c.src, startConnector=c.output,
                               endElement=c.dst, endConnector=c.input)
    _units(root, models)
    experiment = system.experiment
    default = ElementTree.SubElement(root, _tag(SSD, "DefaultExperiment"), startTime=repr(float(experiment.start)),
                                     stopTime=repr(float(experiment.stop)))
    annotations = ElementTree.SubElement(default, _tag(SSD, "Annotations"))
    osp = ElementTree.SubElement(annotations, _tag(SSC, "Annotation"), type=OSP_TYPE)
    algorithm = ElementTree.SubElement(osp, _tag(OSP, "Algorithm"))
    ElementTree.SubElement(algorithm, _tag(OSP, "FixedStepAlgorithm"), baseStepSize=repr(float(experiment.step)))
    ours = ElementTree.SubElement(annotations, _tag(SSC, "Annotation"), type=OUR_TYPE)
    ElementTree.SubElement(ours, _tag(OURS, "Experiment"), step=repr(float(experiment.step)),
                           outputInterval=repr(float(experiment.output_interval)), algorithm=experiment.algorithm)
    entries[SSD_NAME] = _xml(root)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_zip(out, entries)


def _units(root: ElementTree.Element, models: dict) -> None:
    """The FMUs' unit definitions, once each, as SSP units (SI exponents, factor, offset)."""
    from orchestrator.master import distinct_units

    units = distinct_units(models.values())
    if not units:
        return
    table = ElementTree.Element(_tag(SSD, "Units"))
    for definition in units:
        base = definition.baseUnit
        unit = ElementTree.SubElement(table, _tag(SSC, "Unit"), name=definition.name)
        attributes = {}
        if base is not None:
            for key in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                if getattr(base, key):
                    attributes[key] = str(getattr(base, key))
            if base.factor != 1.0:
                attributes["factor"] = repr(float(base.factor))
            if base.offset != 0.0:
                attributes["offset"] = repr(float(base.offset))
        ElementTree.SubElement(unit, _tag(SSC, "BaseUnit"), **attributes)
    root.insert(1, table)  # after System, before DefaultExperiment, as the schema orders them


PARAMETER_SET = "parameters"  # the name of every exported parameter set: one set for the system


def _parameter_set(name: str, values: dict[str, tuple[str, object]]) -> bytes:
    root = ElementTree.Element(_tag(SSV, "ParameterSet"), version="1.0", name=name)
    parameters = ElementTree.SubElement(root, _tag(SSV, "Parameters"))
    for variable, (kind, value) in values.items():
        parameter = ElementTree.SubElement(parameters, _tag(SSV, "Parameter"), name=variable)
        ElementTree.SubElement(parameter, _tag(SSV, kind), value=_text(kind, value))
    return _xml(root)


def _text(kind: str, value: object) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind == "Boolean":
        return "true" if value in (True, "true", "1", 1) else "false"
    return str(value if value is not None else "")


def _xml(root: ElementTree.Element) -> bytes:
    ElementTree.indent(root)
    return ElementTree.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


# --- import ---------------------------------------------------------------------------------

def schema_errors(xml: bytes, schema: str) -> list[str]:
    """Errors of an SSP document against one of the SSP 1.0 schemas fmpy ships (e.g.
    'SystemStructureDescription.xsd'), as 'line N: message'; empty when it is valid."""
    from fmpy.ssp import ssd as fmpy_ssd
    from lxml import etree

    validator = etree.XMLSchema(file=str(Path(fmpy_ssd.__file__).parent / "schema" / schema))
    try:
        document = etree.fromstring(xml)
    except etree.XMLSyntaxError as error:
        return [f"not well-formed XML: {error}"]
    if validator.validate(document):
        return []
    return [f"line {entry.line}: {entry.message}" for entry in validator.error_log]


def load_ssp(path: Path | str) -> SystemDescription:
    """Read an SSP archive as a system description; ConfigError names the file and the problem."""
    path = Path(path)
    try:
        return _load(path)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def _load(path: Path) -> SystemDescription:
    if not path.is_file():
        raise ConfigError("no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            escaping = escaping_entry(names)
            if escaping is not None:
                raise ConfigError(f"holds the path {escaping!r}, which escapes the archive; refused")
            if SSD_NAME not in names:
                raise ConfigError(f"no {SSD_NAME} in the archive")
            files = {name: archive.read(name) for name in names if not name.endswith("/")}
    except zipfile.BadZipFile:
        raise ConfigError("not a zip archive, so not an SSP") from None
    root = _parse(files[SSD_NAME], SSD_NAME, "SystemStructureDescription.xsd")
    system = root.find(_tag(SSD, "System"))
    for unsupported in ("System", "SignalDictionaryReference"):
        found = system.find(f"{_tag(SSD, 'Elements')}/{_tag(SSD, unsupported)}")
        if found is not None:
            raise ConfigError(f"element {found.get('name')!r} is a {unsupported}; only a flat system of FMU "
                              f"components is supported")
    if system.find(_tag(SSD, "SignalDictionaries")) is not None:
        raise ConfigError("signal dictionaries are not supported")
    folder = _extraction_folder(path)
    components, parameters = {}, {}
    for element in system.iterfind(f"{_tag(SSD, 'Elements')}/{_tag(SSD, 'Component')}"):
        instance = element.get("name")
        if element.get("type", FMU_TYPE) != FMU_TYPE:
            raise ConfigError(f"component {instance}: type {element.get('type')!r} is not an FMU")
        components[instance] = _extract(files, element.get("source"), instance, folder)
        for name, value in _bindings(element, files, f"component {instance}"):
            parameters.setdefault(instance, {})[name] = value
    for name, value in _bindings(system, files, "the system"):
        instance, dot, variable = name.partition(".")
        if not dot or instance not in components:
            raise ConfigError(f"the system's parameter {name!r} names no component (components: "
                              f"{', '.join(components)})")
        parameters.setdefault(instance, {})[variable] = value
    if not components:
        raise ConfigError("the system has no components")
    return SystemDescription(components=components, connections=_connections(system), parameters=parameters,
                             experiment=_experiment(root), source=str(path))


def _parse(xml: bytes, name: str, schema: str) -> ElementTree.Element:
    errors = schema_errors(xml, schema)
    if errors:
        raise ConfigError(f"{name} is not valid SSP 1.0: {errors[0]}")
    return ElementTree.fromstring(xml)


def _extraction_folder(path: Path) -> Path:
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"cstr_cosim_ssp_{digest}"


def _extract(files: dict[str, bytes], source: str, instance: str, folder: Path) -> Path:
    """The component's FMU, written once under folder (by its path inside the archive)."""
    if "://" in source or source.startswith("/"):
        raise ConfigError(f"component {instance}: source {source!r} must be a relative path inside the archive")
    member = str(PurePosixPath(source))
    if member not in files:
        raise ConfigError(f"component {instance}: source {source!r} is not in the archive")
    target = folder / member
    if not target.is_file() or target.read_bytes() != files[member]:
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(f"{target.name}.{instance}.part")
        part.write_bytes(files[member])
        part.replace(target)
    return target


def _bindings(element: ElementTree.Element, files: dict[str, bytes], where: str):
    """(name, value) pairs of an element's ParameterBindings, the binding's prefix removed."""
    for binding in element.iterfind(f"{_tag(SSD, 'ParameterBindings')}/{_tag(SSD, 'ParameterBinding')}"):
        if binding.find(_tag(SSD, "ParameterMapping")) is not None:
            raise ConfigError(f"{where}: parameter mappings are not supported")
        prefix, source = binding.get("prefix", ""), binding.get("source")
        if source is not None:
            member = str(PurePosixPath(source.split("#")[0]))
            if member not in files:
                raise ConfigError(f"{where}: parameter set {source!r} is not in the archive")
            sets = [_parse(files[member], member, "SystemStructureParameterValues.xsd")]
        else:
            sets = list(binding.iterfind(f"{_tag(SSD, 'ParameterValues')}/{_tag(SSV, 'ParameterSet')}"))
        for parameter_set in sets:
            for parameter in parameter_set.iterfind(f"{_tag(SSV, 'Parameters')}/{_tag(SSV, 'Parameter')}"):
                name = parameter.get("name")
                if not name.startswith(prefix):
                    raise ConfigError(f"{where}: parameter {name!r} lacks its binding's prefix {prefix!r}")
                yield name[len(prefix):], _value(parameter, f"{where}: parameter {name!r}")


def _value(parameter: ElementTree.Element, where: str) -> object:
    typed = next(iter(parameter), None)  # the one typed child: ssv:Real, ssv:Integer, ...
    kind = typed.tag.rpartition("}")[2] if typed is not None else None
    text = typed.get("value") if typed is not None else None
    try:
        if kind == "Real":
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if kind in ("Integer", "Enumeration"):
            return int(text)
        if kind == "Boolean":
            return {"true": True, "1": True, "false": False, "0": False}[text]
        if kind == "String":
            return text
    except (TypeError, ValueError, KeyError):
        raise ConfigError(f"{where}: value {text!r} is not a valid {kind}") from None
    raise ConfigError(f"{where}: type {kind!r} is not supported (Real, Integer, Boolean, String)")


def _connections(system: ElementTree.Element) -> list[Connection]:
    connections = []
    for element in system.iterfind(f"{_tag(SSD, 'Connections')}/{_tag(SSD, 'Connection')}"):
        text = (f"{element.get('startElement')}.{element.get('startConnector')} -> "
                f"{element.get('endElement')}.{element.get('endConnector')}")
        if element.get("startElement") is None or element.get("endElement") is None:
            raise ConfigError(f"connection {text}: connections to the system's own connectors are not supported")
        if len(element):
            raise ConfigError(f"connection {text}: transformations on connections are not supported")
        connections.append(Connection(element.get("startElement"), element.get("startConnector"),
                                      element.get("endElement"), element.get("endConnector")))
    return connections


def _experiment(root: ElementTree.Element) -> Experiment:
    """DefaultExperiment's times, the step from our annotation or the OSP one, else defaults."""
    default = root.find(_tag(SSD, "DefaultExperiment"))
    if default is None:
        return Experiment()
    settings = {"start": float(default.get("startTime", 0.0)), "stop": float(default.get("stopTime", 20.0))}
    osp_step = default.find(f".//{_tag(OSP, 'FixedStepAlgorithm')}")
    ours = default.find(f".//{_tag(OURS, 'Experiment')}")
    if osp_step is not None:
        settings["step"] = float(osp_step.get("baseStepSize"))
    if ours is not None:
        settings["step"] = float(ours.get("step", settings.get("step", 0.001)))
        settings["output_interval"] = float(ours.get("outputInterval", settings["step"]))
        if ours.get("algorithm") not in ALGORITHMS:
            raise ConfigError(f"experiment annotation: algorithm {ours.get('algorithm')!r} must be one of "
                              f"{', '.join(ALGORITHMS)}")
        settings["algorithm"] = ours.get("algorithm")
    elif "step" in settings:
        settings["output_interval"] = settings["step"] * max(1, round(0.01 / settings["step"]))
    return Experiment(**settings)
