"""The native FMUs as FMI 3.0 co-simulation FMUs (fmus/native/fmi3_cosim.c over the 2.0 layer):
they validate with fmpy, carry x86_64-linux and x86_64-windows binaries and sources/ with a
buildDescription.xml, declare the 2.0 FMUs' variables in 3.0's terms, run alone in
fmpy.simulate_fmu, give the 2.0 FMUs' samples bit for bit through fmpy's FMU3Slave, save, restore
and serialize their state, and refuse a hostile host's calls with fmi3Error and a message that
names the 3.0 call; in our master the paper's loop of 3.0 FMUs, and one mixing 3.0 and 2.0 FMUs,
gives the 2.0 loop's samples bit for bit, and export-fmu's container of them (or of a mix) the 2.0
loop's container's; tests/c_host/fmi3_host.c runs them on Linux as fmi2_host.c runs the 2.0 ones
(tests/test_native.py runs it under Wine, sharing its prefix)."""

import ctypes
import dataclasses
import json
import math
import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from test_c_host import CASES, host_command
from test_native import _clean_environment, _compile_host, extract_native, need

from fmus import native_build
from fmus.build import FMU_NAMES
from fmus.compat import raw_functions
from orchestrator.cli import main
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.system import Experiment, SystemDescription
from orchestrator.systems import builtin_system

H = 0.001
T1, STEPS = 50, 100  # steps before the state is saved, and after
SETTERS = {"Real": "setReal", "Float64": "setFloat64", "Integer": "setInteger", "Int32": "setInt32"}
SETTERS |= {"Boolean": "setBoolean", "String": "setString"}


@pytest.fixture(scope="module")
def native3_dir(tmp_path_factory):
    """The six native FMUs as FMI 3.0 FMUs, built once for this module by `orchestrator build
    --native --fmi 3` (linux and windows)."""
    out = tmp_path_factory.mktemp("native3")
    assert main(["build", "--native", "--fmi", "3", "--out", str(out)]) == 0
    assert all(native_build.is_native(out / f"{name}.fmu", name, 3) for name in FMU_NAMES)
    return out


def test_build_fmi_3_without_native_is_refused_in_one_line(capsys):
    assert main(["build", "--fmi", "3", "--out", "nowhere"]) == 2
    assert (
        capsys.readouterr().err
        == "orchestrator build: error: --fmi 3 needs --native (the pythonfmu FMUs are FMI 2.0)\n"
    )
    assert not Path("nowhere").exists()


class Slave:
    """fmpy's FMU2Slave or FMU3Slave of a native FMU behind one set of calls, logging to messages."""

    def __init__(self, path: Path, tmp: Path, instance: str = "c", **instantiate):
        self.md = read_model_description(str(path))
        self.fmi3 = self.md.fmiVersion == "3.0"
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        kind = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = kind(
            guid=self.md.guid,
            unzipDirectory=extract(str(path), str(tmp)),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=instance,
        )
        if self.fmi3:
            self.fmu.instantiate(logMessage=self._log, **instantiate)
        else:
            self.fmu.instantiate()

    def _log(self, environment, status, category, message):
        self.messages.append((status, message.decode()))

    def set(self, values: dict) -> None:
        for name, value in values.items():
            v = self.variables[name]
            getattr(self.fmu, SETTERS[v.type])([v.valueReference], [value])

    def initialize(self, values: dict) -> None:
        """Set the values, then initialize at t = 0."""
        if not self.fmi3:
            self.fmu.setupExperiment(startTime=0.0)
        self.set(values)
        self.fmu.enterInitializationMode(**({"startTime": 0.0} if self.fmi3 else {}))
        self.fmu.exitInitializationMode()

    def outputs(self) -> list[float]:
        refs = [v.valueReference for v in self.md.modelVariables if v.causality == "output"]
        return self.fmu.getFloat64(refs) if self.fmi3 else self.fmu.getReal(refs)

    def drive(self, first: int, n: int) -> list[list[float]]:
        """Steps first .. first + n - 1, the Real inputs moving with the step number; the outputs
        after each step."""
        name = self.md.modelName
        inputs = [v for v in self.md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")]
        base = {v.name: float(CASES[name][0].get(v.name, v.start or 0.0)) for v in inputs}
        samples = []
        for k in range(first, first + n):
            self.set({v.name: base[v.name] + 0.01 * math.sin(0.1 * k) for v in inputs})
            self.fmu.doStep(k * H, H)
            samples.append(self.outputs())
        return samples

    def free(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_the_fmi3_fmus_validate_and_declare_the_2_0_fmus_variables(native3_dir, native_dir):
    for name in FMU_NAMES:
        path = native3_dir / f"{name}.fmu"
        assert validate_fmu(str(path)) == [], name
        entries = set(zipfile.ZipFile(path).namelist())
        assert {f"binaries/x86_64-linux/{name}.so", f"binaries/x86_64-windows/{name}.dll"} <= entries
        assert {f"sources/{f}" for f in (*native_build.source_files(name, 3), "buildDescription.xml")} <= entries
        md3 = read_model_description(str(path))
        md2 = read_model_description(str(native_dir / f"{name}.fmu"))
        assert md3.fmiVersion == "3.0" and md3.guid == native_build.native_guid(name, 3) != md2.guid
        cosim = ElementTree.fromstring(zipfile.ZipFile(path).read("modelDescription.xml")).find("CoSimulation")
        assert cosim is not None and cosim.get("canGetAndSetFMUState") == cosim.get("canSerializeFMUState") == "true"
        time = md3.modelVariables[0]
        assert (time.name, time.causality, time.valueReference) == ("time", "independent", len(md2.modelVariables))
        types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
        for v2, v3 in zip(md2.modelVariables, md3.modelVariables[1:], strict=True):
            assert v3.type == types[v2.type], v2.name
            for attribute in ("name", "valueReference", "causality", "variability", "initial", "start", "unit"):
                assert getattr(v3, attribute) == getattr(v2, attribute), (name, v2.name, attribute)
            for attribute in ("min", "max"):
                assert getattr(v3, attribute, None) == getattr(v2, attribute, None), (name, v2.name, attribute)
        for unknowns in ("outputs", "initialUnknowns"):
            declared = [(u.variable.name, [d.name for d in u.dependencies or []]) for u in getattr(md3, unknowns)]
            assert declared == [
                (u.variable.name, [d.name for d in u.dependencies or []]) for u in getattr(md2, unknowns)
            ]


def test_the_fmi3_build_is_reproducible_and_the_2_0_sources_unchanged(native3_dir, tmp_path):
    again = native_build.build_all(tmp_path, ("Signals",), platforms=("linux64",), fmi=3).fmus["Signals"]
    linux = "binaries/x86_64-linux/Signals.so"
    built = zipfile.ZipFile(native3_dir / "Signals.fmu")
    assert zipfile.ZipFile(again).read(linux) == built.read(linux)
    assert built.read("sources/fmi2_cosim.c") == (native_build.NATIVE_DIR / "fmi2_cosim.c").read_bytes()
    internal = built.read("sources/fmi2Functions.h").decode()
    assert "cstr2_##name" in internal and "dllexport" not in internal and 'visibility ("default")' not in internal


@pytest.mark.parametrize("name", FMU_NAMES)
def test_each_fmi3_fmu_runs_alone_in_fmpy_as_the_2_0_one(native3_dir, native_dir, name):
    results = [simulate_fmu(str(folder / f"{name}.fmu"), stop_time=0.3) for folder in (native3_dir, native_dir)]
    assert len(results[0]) > 100 and results[0].dtype.names == results[1].dtype.names
    assert results[0].tobytes() == results[1].tobytes()


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmu3slave_gives_the_2_0_fmus_samples_bit_for_bit(native3_dir, native_dir, tmp_path, name):
    samples = []
    for folder in (native3_dir, native_dir):
        slave = Slave(folder / f"{name}.fmu", tmp_path / folder.name)
        try:
            slave.initialize(CASES[name][0])
            samples.append([slave.outputs(), *slave.drive(0, T1 + STEPS)])
        finally:
            slave.free()
    assert samples[0] == samples[1]
    assert all(math.isfinite(x) for row in samples[0] for x in row)


@pytest.mark.parametrize("name", FMU_NAMES)
def test_an_fmi3_state_replays_the_same_samples_restored_and_deserialized(native3_dir, tmp_path, name):
    path = native3_dir / f"{name}.fmu"
    first = Slave(path, tmp_path / "first")
    second = Slave(path, tmp_path / "second", instance="second")
    try:
        first.initialize(CASES[name][0])
        first.drive(0, T1)
        state = first.fmu.getFMUState()
        data = first.fmu.serializeFMUState(state)
        expected = first.drive(T1, STEPS)
        first.fmu.setFMUState(state)
        assert first.drive(T1, STEPS) == expected
        restored = second.fmu.deserializeFMUState(data)
        second.fmu.setFMUState(restored)
        assert second.drive(T1, STEPS) == expected
        for s, c in ((state, first), (restored, second)):
            c.fmu.freeFMUState(s)
    finally:
        first.free()
        second.free()


def test_an_fmi3_fmu_refuses_a_2_0_state_and_a_truncated_one(native3_dir, native_dir, tmp_path):
    two = Slave(native_dir / "CSTRPlant.fmu", tmp_path / "two")
    three = Slave(native3_dir / "CSTRPlant.fmu", tmp_path / "three", instance="three")
    try:
        for slave in (two, three):
            slave.initialize(CASES["CSTRPlant"][0])
        data2 = two.fmu.serializeFMUstate(two.fmu.getFMUstate())
        data3 = three.fmu.serializeFMUState(three.fmu.getFMUState())
        for data, words in (
            (data2, f"fmi3DeserializeFMUState: a state of another FMU (GUID '{two.md.guid}', not {three.md.guid})"),
            (data3[:-1], f"fmi3DeserializeFMUState: {len(data3) - 1} bytes, but the state holds {len(data3)}"),
        ):
            with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
                three.fmu.deserializeFMUState(data)
            assert three.messages[-1] == (
                3,
                f"CSTRPlant 'three': {words}" + (" (truncated)" if "holds" in words else ""),
            )
        three.fmu.doStep(0.0, H)  # steps on, untouched
    finally:
        two.free()
        three.free()


def test_an_fmi3_fmu_refuses_a_hostile_hosts_calls_with_a_message_naming_the_3_0_call(native3_dir, tmp_path):
    path = native3_dir / "FLController.fmu"
    md = read_model_description(str(path))
    n = len(md.modelVariables) - 1  # the value reference of time
    with pytest.raises(Exception, match="Failed to instantiate"):
        Slave(path, tmp_path / "event", eventModeUsed=True)
    c = Slave(path, tmp_path / "c")
    f = raw_functions(c.fmu)
    try:
        u = c.variables["u"].valueReference
        for call, args in (
            ("fmi3DoStep", (0.0, H, True, None, None, None, None)),
            ("fmi3GetFloat64", (None, 1, None, 1)),
            ("fmi3SetFloat64", (None, 1, None, 1)),
            ("fmi3EnterInitializationMode", (False, 0.0, 0.0, False, 0.0)),
            ("fmi3GetFMUState", (None,)),
            ("fmi3Reset", ()),
        ):
            assert f[call](None, *args) == 3, call  # a NULL instance: an error, no crash
        refs = (ctypes.c_uint32 * 1)(u)
        values = (ctypes.c_double * 2)(1.0, 2.0)
        assert f["fmi3SetFloat64"](c.fmu.component, refs, 1, values, 2) == 3
        assert f["fmi3GetFloat64"](c.fmu.component, None, 1, values, 1) == 3
        assert c.fmu.getFloat64([n]) == [0.0]  # time: the start time before initialization
        c.initialize({})
        c.fmu.doStep(0.0, H)
        assert c.fmu.getFloat64([n, u]) == [H, c.fmu.getFloat64([u])[0]]
        refusals = [
            (lambda: c.fmu.setFloat64([u], [1.0]), f"fmi3SetFloat64: variable u (valueReference {u}) is an output"),
            (
                lambda: c.fmu.setFloat64([n], [1.0]),
                f"fmi3SetFloat64: variable time (valueReference {n}) is independent",
            ),
            (lambda: c.fmu.getFloat64([100000]), "fmi3GetFloat64: no variable has valueReference 100000"),
            (lambda: c.fmu.getInt32([u]), f"fmi3GetInt32: variable u (valueReference {u}) is not of type Int32"),
            (lambda: c.fmu.getFloat32([u]), "fmi3GetFloat32: this FMU has no Float32 variables"),
            (lambda: c.fmu.doStep(H, -1.0), "fmi3DoStep: communicationStepSize = -1.0 must be > 0 and finite"),
            (lambda: c.fmu.doStep(0.5, H), "fmi3DoStep: currentCommunicationPoint = 0.5 is not the FMU's time 0.001"),
            (lambda: c.fmu.enterInitializationMode(), "fmi3EnterInitializationMode is not allowed in Step Mode"),
            (lambda: c.fmu.enterEventMode(), "fmi3EnterEventMode is not supported"),
        ]
        for call, words in refusals:
            with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
                call()
            status, message = c.messages[-1]
            assert status == 3 and message.startswith("FLController 'c': ") and words in message, message
        nothing = ctypes.c_bool()
        assert f["fmi3DoStep"](c.fmu.component, H, H, True, None, ctypes.byref(nothing), None, None) == 3
        assert c.messages[-1][1].endswith("fmi3DoStep: eventHandlingNeeded is NULL")
        assert not any("fmi2" in message for _, message in c.messages)
        c.fmu.doStep(H, H)  # and it steps on
        assert c.fmu.getFloat64([n]) == [2 * H]
    finally:
        c.free()
    messages = []  # a wrong instantiation token: refused with a message
    fmu = FMU3Slave(
        guid="{00000000-0000-0000-0000-000000000000}",
        unzipDirectory=extract(str(path), str(tmp_path / "token")),
        modelIdentifier="FLController",
        instanceName="t",
    )
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(logMessage=lambda environment, status, category, text: messages.append((status, text)))
    assert messages == [
        (
            3,
            f"FLController 't': fmi3InstantiateCoSimulation: GUID '{{00000000-0000-0000-0000-000000000000}}' is not "
            f"this FMU's {md.guid} (another FMU, or another version)".encode(),
        )
    ]


# --- in our master ------------------------------------------------------------------------------

LOOP = Experiment(stop=1.0, step=0.001, output_interval=0.01)


def _loop(controller: str, folders: dict[str, Path], default: Path) -> SystemDescription:
    """The paper's loop with each component's FMU from folders (default: `default`)."""
    system = builtin_system(controller, fmu_dir=default)
    components = {name: folders.get(name, default) / path.name for name, path in system.components.items()}
    return dataclasses.replace(system, components=components)


@pytest.mark.parametrize("controller", ["fl", "pid"])
def test_the_paper_loop_of_fmi3_fmus_and_a_mixed_one_give_the_2_0_loops_samples_bit_for_bit(
    native3_dir, native_dir, controller
):
    with CoSimulation(_loop(controller, {}, native_dir)) as cosim:
        expected = cosim.run(experiment=LOOP)
    assert expected.ok and np.ptp(expected["plant.y"]) > 0.1
    mixed = {"plant": native3_dir, "observer": native3_dir}  # signals and controller stay 2.0
    for folders, default in (({}, native3_dir), (mixed, native_dir)):
        with CoSimulation(_loop(controller, folders, default)) as cosim:
            versions = {name: c.md.fmiVersion for name, c in cosim.components.items()}
            assert set(versions.values()) == ({"3.0"} if default == native3_dir else {"2.0", "3.0"}), versions
            assert cosim.stepper == "python"  # the compiled core is FMI 2.0 only
            result = cosim.run(experiment=LOOP)
            cosim.stepper = "compiled"  # as orchestrator bench sets it: still the Python loop here
            again = cosim.run(experiment=LOOP)
        for run in (result, again):
            assert run.ok, run.message
            assert run.samples.tobytes() == expected.samples.tobytes()
        assert result.guids["plant"] == native_build.native_guid("CSTRPlant", 3)


def test_the_master_restores_fmi3_states_and_names_3_0_calls_in_failures(native3_dir):
    noisy = {"plant.noise_std": 0.01, "plant.noise_seed": 3}
    restores = []
    with CoSimulation(_loop("fl", {}, native3_dir)) as cosim:
        expected = cosim.run(noisy, LOOP)
        for component in cosim.components.values():  # count the master's fmi3SetFMUState calls
            set_state = component.c_set_state
            component.c_set_state = lambda *args, f=set_state, n=component.name: restores.append(n) or f(*args)
        results = [cosim.run(noisy, LOOP) for _ in range(3)]  # the second and third restore
        assert restores == 2 * list(cosim.components)
        refused = cosim.run({"observer.epsilon": 0.0}, LOOP)
    for result in results:
        assert result.ok and result.samples.tobytes() == expected.samples.tobytes()
    assert not refused.ok and refused.failure_component == "observer"
    assert refused.message == (
        "initialization refused (fmi3Error): HighGainObserver 'observer': parameter epsilon = 0.0 must be > 0"
    )


# --- in the C host, on Linux and under Wine -----------------------------------------------------

C_HOST = Path(__file__).parent / "c_host"  # (tests/test_native.py runs fmi3_host.c under Wine, with its Wine prefix)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory) -> dict[int, Path]:
    """FMI version -> the C host for it (tests/c_host/fmi2_host.c, fmi3_host.c), built with gcc."""
    gcc = shutil.which("gcc")
    need(gcc is not None, "no gcc on PATH: cannot compile the C hosts")
    root = tmp_path_factory.mktemp("hosts")
    return {v: _compile_host([gcc], root / f"fmi{v}_host", source=C_HOST / f"fmi{v}_host.c") for v in (2, 3)}


def run_host(command: list[str], env: dict) -> str:
    """The C host's output; it must succeed with no error logged."""
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "Error]" not in proc.stderr, proc.stderr[-3000:]
    return proc.stdout


def test_the_c_host_runs_the_fmi3_binaries_as_the_2_0_host_runs_the_2_0_ones(hosts, native3_dir, native_dir, tmp_path):
    """With a bare environment; the same text, so the same samples to the last bit."""
    folders = {2: extract_native(native_dir, tmp_path / "2"), 3: extract_native(native3_dir, tmp_path / "3")}
    for model in FMU_NAMES:
        outputs = {
            v: run_host(host_command(hosts[v], folders[v][model], *CASES[model], n_steps=500), _clean_environment())
            for v in (2, 3)
        }
        assert outputs[3] == outputs[2] and outputs[3].count("\n") == 501, model


# --- export-ssp and export-fmu ------------------------------------------------------------------


def test_export_ssp_takes_fmi3_fmus_and_the_archive_runs_the_2_0_loops_samples(native3_dir, native_dir, tmp_path):
    """`orchestrator export-ssp --fmu-dir <native3>`: SSP 1.0 types the Float64 connectors as Real;
    the archive, read back by our master, gives the 2.0 loop's samples bit for bit."""
    from orchestrator.cosim.loader import load_system
    from orchestrator.cosim.ssp import schema_errors

    archive = tmp_path / "loop3.ssp"
    assert main(["export-ssp", "--fmu-dir", str(native3_dir), "--out", str(archive)]) == 0
    ssd = zipfile.ZipFile(archive).read("SystemStructure.ssd")
    assert schema_errors(ssd, "SystemStructureDescription.xsd") == [] and b"Float64" not in ssd
    assert zipfile.ZipFile(archive).read("resources/CSTRPlant.fmu") == (native3_dir / "CSTRPlant.fmu").read_bytes()
    results = []
    for system in (load_system(archive), _loop("fl", {}, native_dir)):
        with CoSimulation(system) as cosim:
            results.append(cosim.run(experiment=LOOP))
    assert results[0].ok and results[0].samples.tobytes() == results[1].samples.tobytes()


def test_export_fmu_nests_fmi3_fmus_and_the_container_gives_the_2_0_containers_samples(
    native3_dir, native_dir, tmp_path
):
    """`orchestrator export-fmu --fmu-dir <native3>`: the container (an FMI 2.0 FMU) nests the 3.0
    FMUs, which fmpy's container loads through their 3.0 API, and carries its binaries for the
    platforms they are built for; run in fmpy.simulate_fmu it gives the 2.0 loop's container's
    samples bit for bit, and so does a container of a loop that mixes 3.0 and 2.0 FMUs."""
    from orchestrator.interop.container import export_closed_loop_fmu

    containers = {2: tmp_path / "loop2.fmu", 3: tmp_path / "loop3.fmu", "mixed": tmp_path / "mixed.fmu"}
    for version, folder in ((2, native_dir), (3, native3_dir)):
        assert main(["export-fmu", "--fmu-dir", str(folder), "--out", str(containers[version])]) == 0
    mixed = _loop("fl", {"plant": native3_dir, "observer": native3_dir}, native_dir)
    export_closed_loop_fmu(mixed, containers["mixed"])
    for version, nested in ((3, ["3"] * 4), ("mixed", ["2", "2", "3", "3"])):
        with zipfile.ZipFile(containers[version]) as archive:
            config = json.loads(archive.read("resources/container.json"))
            binaries = {name for name in archive.namelist() if name.startswith("binaries/")}
        assert [c["fmiMajorVersion"] for c in config["components"]] == nested
        assert [c["name"] for c in config["components"]] == ["signals", "controller", "plant", "observer"]
        assert binaries == {"binaries/linux64/container_fmu.so", "binaries/win64/container_fmu.dll"}, version
    results = {v: simulate_fmu(str(path), stop_time=0.5, output_interval=0.01) for v, path in containers.items()}
    assert np.ptp(results[2]["y"]) > 0.1 and len(results[2]) == 51
    assert results[3].tobytes() == results[2].tobytes()
    assert results["mixed"].tobytes() == results[2].tobytes()
