"""One test per version workaround in fmus/compat.py: each shows the upstream behaviour the
workaround exists for, so it fails once fmpy or pythonfmu no longer needs it (then remove the
workaround and its test). And a run of native FMUs never imports pythonfmu."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fmus import compat
from orchestrator.cosim.instances import Component


def _mapped(library: object) -> bool:
    """Whether a shared library of this name is mapped into this process."""
    return str(library) in Path("/proc/self/maps").read_text()


def test_the_pins_are_the_versions_the_workarounds_were_written_for():
    from importlib.metadata import version

    assert (version("fmpy"), version("pythonfmu")) == (compat.FMPY_VERSION, compat.PYTHONFMU_VERSION)


def test_pythonfmu_drops_a_reference_to_the_scripts_globals_at_every_instantiation(fmu_dir, tmp_path):
    """The bug GLOBALS_REFERENCES makes up for: each instantiation of a pythonfmu FMU releases one
    reference to its slave script's globals that nothing took (findClass's Py_DECREF of a
    borrowed dict): the references no referrer accounts for drop by one."""
    import gc

    def unexplained(namespace: dict) -> int:
        gc.collect()
        return sys.getrefcount(namespace) - 1 - len(gc.get_referrers(namespace))

    import zipfile

    with zipfile.ZipFile(fmu_dir / "Signals.fmu") as fmu:  # the script module pythonfmu imports
        module = fmu.read("resources/slavemodule.txt").decode().strip()
    components = [Component("c0", fmu_dir / "Signals.fmu", tmp_path / "0")]
    script = sys.modules[module]
    try:
        before = unexplained(vars(script))
        components.append(Component("c1", fmu_dir / "Signals.fmu", tmp_path / "1"))
        after = unexplained(vars(script))  # not inside the assert: its rewriting holds the dict
        assert after == before - 1
    finally:
        for component in components:
            component.free()


def test_pythonfmu_imports_the_slave_script_as_a_top_level_module(fmu_dir):
    """Why entry_script_imports rewrites relative imports: pythonfmu names the script's module
    after the file alone (slavemodule.txt), with no package around it."""
    import zipfile

    with zipfile.ZipFile(fmu_dir / "Signals.fmu") as fmu:
        module = fmu.read("resources/slavemodule.txt").decode().strip()
        assert "." not in module and f"resources/{module}.py" in fmu.namelist()
        assert not any(n.endswith("__init__.py") and n.count("/") == 1 for n in fmu.namelist())


def test_pythonfmus_library_still_releases_its_state_twice_at_exit():
    """Why the CLI and the test runner end with os._exit: the library keeps the interpreter state in
    a namespace-scope shared_ptr<PyState> and resets it again in a destructor (onLibraryUnload)."""
    import pythonfmu

    library = Path(pythonfmu.__file__).parent / "resources/binaries/linux64/libpythonfmu-export.so"
    data = library.read_bytes()
    assert b"onLibraryUnloadEv" in data and b"shared_ptrIN9pythonfmu7PyStateEE" in data


def test_fmpys_free_instance_unloads_the_library(native_dir, tmp_path):
    """Why free_instance calls fmi2FreeInstance itself: fmpy's freeInstance also dlcloses the
    library (which for a pythonfmu FMU, whose library embeds Python state, aborted a process)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = native_dir / "Signals.fmu"
    md = read_model_description(str(path))
    folder = extract(str(path), str(tmp_path / "x"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier="Signals", instanceName="s")
    fmu.instantiate()
    assert _mapped(folder)
    fmu.freeInstance()
    assert not _mapped(folder)


def test_fmpy_keeps_its_raw_functions_private(native_dir, tmp_path):
    """raw_functions reads fmpy's private table; fmpy has no public one."""
    component = Component("signals", native_dir / "Signals.fmu", tmp_path)
    try:
        functions = compat.raw_functions(component.fmu)
        assert {"fmi2SetReal", "fmi2GetReal", "fmi2DoStep"} <= set(functions)
        assert not any(hasattr(component.fmu, name) for name in ("functions", "raw_functions"))
    finally:
        component.free()


def test_fmpy_reads_every_fmi_signature_again_for_each_instance_and_ours_once(native_dir, tmp_path, monkeypatch):
    """Why compat.FMU2Slave: fmpy's _loadFunctions calls inspect.signature for each FMI method of
    every instance (40 % of a fresh load of the native FMUs); ours lets fmpy read them for the
    class's first instance and gives later ones the same functions, argument types and results."""
    import inspect

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    path = native_dir / "Signals.fmu"
    md = read_model_description(str(path))
    folder = extract(str(path), str(tmp_path / "x"))
    read = []
    signature = inspect.signature
    monkeypatch.setattr(inspect, "signature", lambda f, **options: read.append(f) or signature(f, **options))
    loaded = {}
    for kind in (FMU2Slave, compat.FMU2Slave, compat.FMU2Slave):
        read.clear()
        fmu = kind(guid=md.guid, unzipDirectory=folder, modelIdentifier="Signals", instanceName="s")
        loaded[kind] = (len(read), {n: (f.argnames, f.argtypes, f.restype) for n, f in fmu._functions.items()})
    fmpy_reads, fmpy_functions = loaded[FMU2Slave]
    assert fmpy_reads >= 30 and loaded[compat.FMU2Slave] == (0, fmpy_functions)  # the later instance: none


def test_fmpy_writes_a_container_connection_as_real_which_its_container_refuses(native_dir, tmp_path):
    """container_variable_type exists because fmpy writes "Real" where its container reads "Float64"."""
    from fmpy import read_model_description
    from fmpy.container_fmu import Configuration, write_configuration
    from fmpy.container_fmu.config import Component as Nested
    from fmpy.container_fmu.config import Connection
    from fmpy.model_description import CoSimulation, ModelDescription

    nested = {}
    for name in ("Signals", "CSTRPlant"):
        md = read_model_description(str(native_dir / f"{name}.fmu"))
        nested[name] = Nested(name=name, filename=native_dir / f"{name}.fmu", modelDescription=md)
    d = {n: next(v for v in c.modelDescription.modelVariables if v.name == "d") for n, c in nested.items()}
    container = ModelDescription(fmiVersion="2.0", coSimulation=CoSimulation("c", fixedInternalStepSize=0.1))
    connection = Connection(nested["Signals"], [d["Signals"]], nested["CSTRPlant"], [d["CSTRPlant"]])
    configuration = Configuration(False, container, list(nested.values()), [connection], {})
    write_configuration(configuration, tmp_path / "container.json")
    written = json.loads((tmp_path / "container.json").read_text())["connections"][0]["variableType"]
    assert written == "Real" and compat.container_variable_type(written) == "Float64"


def test_the_build_names_the_slave_classes_without_importing_them():
    from fmus.build import FMU_NAMES, slave_classes

    assert tuple(slave_classes()) == FMU_NAMES


def test_a_run_of_native_fmus_never_imports_pythonfmu(native_dir, tmp_path):
    """The engine, the built-in studies and the build's checks of FMUs (the CLI's check of a
    folder of native FMUs, which writes their config.h again to know their GUIDs) import no
    pythonfmu (the master once imported a helper of the pythonfmu slaves, the check the slaves)."""
    script = (
        "import sys\n"
        "from dataclasses import replace\n"
        "from fmus import build, native_build\n"
        "from orchestrator.cosim import CoSimulation\n"
        "from orchestrator.systems import builtin_system\n"
        f"system = builtin_system('fl', fmu_dir={str(native_dir)!r})\n"
        "with CoSimulation(system) as cosim:\n"
        "    ok = cosim.run(experiment=replace(system.experiment, stop=0.1)).ok\n"
        f"build.stale_fmus({str(native_dir)!r})\n"
        f"assert native_build.is_native({str(native_dir / 'Signals.fmu')!r}, 'Signals')\n"
        "from pathlib import Path\n"
        "from orchestrator.cli import prepare_fmus\n"
        f"prepare_fmus(Path({str(native_dir)!r}))\n"
        "print(ok, sorted(m for m in sys.modules if m.split('.')[0] == 'pythonfmu'))\n"
    )
    run = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.stdout.strip().splitlines()[-1] == "True []", run.stdout + run.stderr
