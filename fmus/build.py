"""Build the suite's FMUs with pythonfmu and complete what pythonfmu leaves out.

pythonfmu 0.7.0 writes no units, no InitialUnknowns and no output dependencies, stamps a random
GUID and the build time, and caches a slave module by name in `sys.modules`. The build therefore

- copies the component sources into the FMU as a package named after their content hash, with
  an entry script of its own per FMU, so two builds of different sources never shadow each
  other inside one host process;
- rewrites modelDescription.xml: the GUID derived from the source hash, units, a complete
  ModelStructure (Outputs with their input dependencies, InitialUnknowns);
- puts a C shim in front of pythonfmu's linux64 library (fmus/shim_build.py), so that the FMUs
  refuse bad values in fmi2ExitInitializationMode with fmi2Error and their Error messages reach
  the host without debug logging;
- writes the zip deterministically: the same sources give a byte-identical FMU.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING
from xml.dom.minidom import parseString
from xml.etree import ElementTree

from fmus import compat
from fmus.archive import write_zip

if TYPE_CHECKING:  # the slave classes import pythonfmu, which checking a built FMU never needs
    from fmus.components.slaves import CstrComponent

COMPONENTS_DIR = Path(__file__).parent / "components"
# The component modules slaves.py imports (module -> the name it imports it as); each FMU carries
# them as project files under versioned names.
SHARED_MODULES = {"equations": "eq", "problem": "problem", "variables": "variables"}
# The five of the paper's loops and the ExtendedHighGainObserver: slaves.SLAVES, named here so that
# checking built FMUs imports no pythonfmu (tests/test_compat.py checks they agree).
FMU_NAMES = ("CSTRPlant", "HighGainObserver", "FLController", "Signals", "PIDController", "ExtendedHighGainObserver")


def slave_classes() -> dict:
    """fmus.components.slaves.SLAVES: the pythonfmu slave classes by model name (imported on
    demand: a run of native FMUs never imports pythonfmu)."""
    from fmus.components import slaves

    return slaves.SLAVES


DEFAULT_OUT = Path("build/fmus")
# Units used by the slaves: name -> exponents of SI base units (plus rad).
_UNITS = {"1": {}, "s": {"s": "1"}, "1/s": {"s": "-1"}, "rad/s": {"rad": "1", "s": "-1"}}


def source_digest() -> str:
    """SHA-256 of the component sources (file names and contents) and of the shim: names the model version."""
    from fmus.shim_build import shim_digest

    digest = hashlib.sha256()
    for path in sorted(COMPONENTS_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(shim_digest().encode())  # the linux64 binary's shim is part of the model
    return digest.hexdigest()


def fmu_guid(name: str, digest: str | None = None) -> str:
    """The GUID of FMU `name`: a UUID derived from the source hash and the model name."""
    digest = digest or source_digest()
    return str(uuid.UUID(hashlib.sha256(f"{digest}:{name}".encode()).hexdigest()[:32]))


def build_all(out_dir: Path | str = DEFAULT_OUT, names: tuple[str, ...] = FMU_NAMES) -> dict[str, Path]:
    """Build the named FMUs into `out_dir`; return {model name: FMU path}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = source_digest()
    return {name: build_fmu(name, out_dir, digest) for name in names}


def build_fmu(name: str, out_dir: Path, digest: str | None = None) -> Path:
    """Build one FMU `name` (a key of slaves.SLAVES) into out_dir/name.fmu."""
    from pythonfmu import FmuBuilder

    if name not in FMU_NAMES:
        raise ValueError(f"unknown FMU {name!r}; known: {', '.join(FMU_NAMES)}")
    digest = digest or source_digest()
    tag = digest[:12]
    with tempfile.TemporaryDirectory(prefix="cstr_fmu_") as tmp:
        staging = Path(tmp) / "src"
        staging.mkdir()
        shared = []  # the modules slaves.py imports, under versioned names (see _entry_script)
        for module in SHARED_MODULES:
            shared.append(staging / f"cstr_{module}_{tag}.py")
            text = (COMPONENTS_DIR / f"{module}.py").read_text()
            shared[-1].write_text(compat.entry_script_imports(text, SHARED_MODULES, tag, every=False))
        script = staging / f"{name.lower()}_{tag}.py"
        script.write_text(_entry_script(name, tag))
        raw = Path(tmp) / f"{name}.fmu"
        saved_path, saved_modules = list(sys.path), set(sys.modules)
        try:
            FmuBuilder.build_FMU(script, dest=raw, project_files=shared)
        finally:
            sys.path[:] = saved_path
            for module in set(sys.modules) - saved_modules:
                if module.endswith(tag):
                    del sys.modules[module]
        target = out_dir / f"{name}.fmu"
        _rewrite(raw, target, slave_classes()[name], fmu_guid(name, digest))
    return target


def _entry_script(name: str, tag: str) -> str:
    """The FMU's slave script: slaves.py itself, importing the equations and the problem
    definition under versioned names, with the FMU's class redefined last so that it is the one
    pythonfmu picks, and the extra references to its globals pythonfmu 0.7.0 needs (both
    workarounds in fmus/compat.py). The module lives in sys.modules for the process anyway."""
    source = compat.entry_script_imports((COMPONENTS_DIR / "slaves.py").read_text(), SHARED_MODULES, tag)
    return (
        f"# pythonfmu script of {name}, written by the cstr-cosim build from fmus/components/slaves.py.\n"
        f'{source}\n\nclass {name}({name}):\n    """{name}, the model of this FMU."""\n\n\n'
        f"{compat.GLOBALS_REFERENCES}"
    )


def _rewrite(raw: Path, target: Path, slave_class: type[CstrComponent], guid: str) -> None:
    """Copy the pythonfmu zip to target with a completed model description and the shim in
    front of pythonfmu's linux64 library (fmus.shim_build), deterministically."""
    from fmus.shim_build import with_shim  # not at the top: fmus.native_build imports this module

    with zipfile.ZipFile(raw) as source:
        entries = {info.filename: source.read(info) for info in source.infolist() if not info.is_dir()}
    entries["modelDescription.xml"] = complete_model_description(entries["modelDescription.xml"], slave_class, guid)
    write_zip(target, with_shim(entries, slave_class.__name__))


def required_child(element: ElementTree.Element, name: str) -> ElementTree.Element:
    """A child pythonfmu always writes; a ValueError if a pythonfmu version stopped writing it."""
    child = element.find(name)
    if child is None:
        raise ValueError(f"pythonfmu wrote a modelDescription.xml without {name}")
    return child


def complete_model_description(xml: bytes, slave_class: type[CstrComponent], guid: str) -> bytes:
    """Add GUID, units and the ModelStructure that pythonfmu omits to a modelDescription.xml."""
    root = ElementTree.fromstring(xml)
    for element in root.iter():  # drop pythonfmu's indentation; it is pretty-printed again below
        element.text = element.text if element.text and element.text.strip() else None
        element.tail = None
    root.set("guid", guid)
    root.attrib.pop("generationDateAndTime", None)
    declared = {var.name: var for var in slave_class.VARIABLES}
    variables = required_child(root, "ModelVariables").findall("ScalarVariable")
    index = {sv.get("name"): position + 1 for position, sv in enumerate(variables)}
    used_units = set()
    for sv in variables:
        var = declared[sv.get("name")]
        real = sv.find("Real")
        if real is not None and real.get("start") is not None:
            real.set("start", repr(float(real.get("start", ""))))  # shortest exact form: 0.07, not 0.07000000000000001
        if var.unit and real is not None:
            real.set("unit", var.unit)
            used_units.add(var.unit)
        typed = real if real is not None else sv.find("Integer")
        for bound in ("min", "max"):  # FMI's inclusive range, so that every tool checks it
            if getattr(var, bound) is not None and typed is not None:
                typed.set(bound, repr(float(getattr(var, bound))) if real is not None else str(getattr(var, bound)))

    units = ElementTree.Element("UnitDefinitions")
    for unit in sorted(used_units):
        element = ElementTree.SubElement(units, "Unit", name=unit)
        ElementTree.SubElement(element, "BaseUnit", _UNITS[unit])
    children = list(root)
    position = children.index(required_child(root, "CoSimulation")) + 1
    root.insert(position, units)

    root.remove(required_child(root, "ModelStructure"))
    structure = ElementTree.SubElement(root, "ModelStructure")
    outputs = ElementTree.SubElement(structure, "Outputs")
    initial = ElementTree.SubElement(structure, "InitialUnknowns")
    for sv in variables:
        if sv.get("causality") != "output":
            continue
        name = sv.get("name")
        inputs = slave_class.FEEDTHROUGH[name]
        ElementTree.SubElement(
            outputs,
            "Unknown",
            index=str(index[name]),
            dependencies=" ".join(str(index[i]) for i in inputs),
            dependenciesKind=" ".join("dependent" for _ in inputs),
        )
        # No dependencies attribute: an initial output may depend on every known (parameters too).
        ElementTree.SubElement(initial, "Unknown", index=str(index[name]))
    return parseString(ElementTree.tostring(root, encoding="UTF-8")).toprettyxml(indent="  ", encoding="UTF-8")


def stale_fmus(out_dir: Path | str, names: tuple[str, ...] = FMU_NAMES) -> list[str]:
    """The named FMUs in out_dir that are missing, unreadable or built from other sources."""
    from fmpy import read_model_description

    digest = source_digest()
    stale = []
    for name in names:
        try:
            current = read_model_description(str(Path(out_dir) / f"{name}.fmu"), validate=False).guid == fmu_guid(
                name, digest
            )
        except Exception:  # missing or unreadable
            current = False
        if not current:
            stale.append(name)
    return stale


def ensure_built(out_dir: Path | str = DEFAULT_OUT, names: tuple[str, ...] = FMU_NAMES) -> dict[str, Path]:
    """Build the FMUs in out_dir that are missing or whose GUID is not the current sources'."""
    out_dir = Path(out_dir)
    digest = source_digest()
    for name in stale_fmus(out_dir, names):
        out_dir.mkdir(parents=True, exist_ok=True)
        build_fmu(name, out_dir, digest)
    return {name: out_dir / f"{name}.fmu" for name in names}
