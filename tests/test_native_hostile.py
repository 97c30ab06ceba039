"""No call sequence crashes a native FMU, of either FMI version: tests/c_host/fmi2_hostile.c and
fmi3_hostile.c, built with AddressSanitizer and UBSan like the FMUs' shipped sources, call every
function with a NULL instance, NULL arrays, a wrong or NULL GUID (instantiationToken), unknown
value references, an output and (once initialized) a fixed parameter to set, steps <= 0 and steps
from the wrong time, NULL or short FMU state buffers, a truncated state and another FMU's; each
must come back as an error, with a message naming what is wrong through the logger (no message
where the instance is NULL), and the instance must step on afterwards as if nothing had happened;
a state round trip runs clean. Skips without gcc or libasan outside CI.
"""

import subprocess
from pathlib import Path

import pytest
from fmpy import read_model_description
from test_native import (
    SANITIZED_ENVIRONMENT,
    SANITIZERS,
    _assert_clean,
    _clean_environment,
    _compile_host,
    extract_native,
    sanitize_copies,
    sanitizing_gcc,
)

from fmus import native_build
from fmus.build import FMU_NAMES

C_HOST = Path(__file__).parent / "c_host"
OK, ERROR = "0", "3"
ZERO_GUID = "{00000000-0000-0000-0000-000000000000}"
NULL_INSTANCE_CALLS = (
    *("SetDebugLogging", "SetupExperiment", "EnterInitializationMode", "ExitInitializationMode", "Terminate"),
    *("GetReal", "GetInteger", "GetBoolean", "GetString", "SetReal", "SetInteger", "SetBoolean", "SetString"),
    *("DoStep", "CancelStep", "Reset", "GetFMUstate", "SetFMUstate", "FreeFMUstate", "SerializedFMUstateSize"),
    *("SerializeFMUstate", "DeSerializeFMUstate", "GetDirectionalDerivative", "SetRealInputDerivatives"),
    "GetRealOutputDerivatives",
)
NULL_ARRAYS = (
    "fmi2GetReal NULL vr",
    "fmi2GetReal NULL value",
    "fmi2GetInteger NULL vr",
    "fmi2GetBoolean NULL value",
    "fmi2GetString NULL vr",
    "fmi2GetString NULL value",
    "fmi2SetReal NULL vr",
    "fmi2SetReal NULL value",
    "fmi2SetInteger NULL value",
    "fmi2SetBoolean NULL vr",
    "fmi2SetString NULL value",
)
NULL_INSTANCE_CALLS3 = (
    *("SetDebugLogging", "EnterInitializationMode", "ExitInitializationMode", "EnterEventMode", "EnterStepMode"),
    *("GetFloat64", "GetInt32", "GetBoolean", "GetString", "GetFloat32", "GetBinary", "SetFloat64", "SetInt32"),
    *("SetBoolean", "SetString", "SetInt64", "GetClock", "DoStep", "Terminate", "Reset", "GetFMUState"),
    *("SetFMUState", "FreeFMUState", "SerializedFMUStateSize", "SerializeFMUState", "DeserializeFMUState"),
    *("GetDirectionalDerivative", "GetOutputDerivatives", "UpdateDiscreteStates"),
)
NULL_ARRAYS3 = (
    "fmi3GetFloat64 NULL vr",
    "fmi3GetFloat64 NULL value",
    "fmi3GetInt32 NULL vr",
    "fmi3GetBoolean NULL value",
    "fmi3GetString NULL vr",
    "fmi3GetString NULL value",
    "fmi3SetFloat64 NULL vr",
    "fmi3SetFloat64 NULL value",
    "fmi3SetInt32 NULL value",
    "fmi3SetBoolean NULL vr",
    "fmi3SetString NULL value",
)


Expected = dict[str, tuple[str, str | None]]  # case -> (status, a part of the message logged, or None for none)


def expected(model: str, guid: str, output: str, fixed: str | None, other_guid: str) -> Expected:
    """What fmi2_hostile.c must see."""
    cases: dict[str, tuple[str, str | None]] = {f"NULL fmi2{call}": (ERROR, None) for call in NULL_INSTANCE_CALLS}
    prefix = f"{model} '{model}': "
    cases |= {
        "wrong GUID": (
            "NULL",
            f"{prefix}fmi2Instantiate: GUID '{ZERO_GUID}' is not this FMU's {guid}",
        ),
        "NULL GUID": ("NULL", f"{prefix}fmi2Instantiate: GUID NULL is not this FMU's {guid}"),
        "model exchange": ("NULL", f"{prefix}this FMU supports co-simulation only"),
        "NULL callbacks": ("NULL", None),
        "right GUID": ("instance", None),
        "fmi2SetupExperiment": (OK, None),
        "fmi2EnterInitializationMode": (OK, None),
        "fmi2ExitInitializationMode": (OK, None),
        "fmi2GetReal nvr 0 NULL arrays": (OK, None),
        "fmi2SetReal unknown vr": (ERROR, f"{prefix}fmi2SetReal: no variable has valueReference 100000"),
        "fmi2GetReal unknown vr": (ERROR, f"{prefix}fmi2GetReal: no variable has valueReference 100000"),
        "fmi2SetReal output": (ERROR, f"fmi2SetReal: variable {output} (valueReference "),
        "fmi2DoStep h = 0": (ERROR, f"{prefix}fmi2DoStep: communicationStepSize = 0.0 must be > 0 and finite"),
        "fmi2DoStep h = -1": (ERROR, "communicationStepSize = -1.0 must be > 0"),
        "fmi2DoStep h = nan": (ERROR, "communicationStepSize = nan must be > 0"),
        "fmi2DoStep h = inf": (ERROR, "communicationStepSize = inf must be > 0 and finite"),
        "fmi2DoStep at the wrong time": (
            ERROR,
            f"{prefix}fmi2DoStep: currentCommunicationPoint = 0.5 is not the FMU's time 0.0",
        ),
        "fmi2DoStep before the FMU's time": (ERROR, "currentCommunicationPoint = -0.001 is not the FMU's time 0.0"),
        "fmi2DoStep at t = 0": (OK, None),
        "fmi2DoStep at t = 0.001": (OK, None),
        "fmi2DoStep at t = 0 again": (ERROR, "currentCommunicationPoint = 0.0 is not the FMU's time 0.002"),
        "fmi2GetReal output": (OK, None),
        "fmi2GetFMUstate NULL": (ERROR, f"{prefix}fmi2GetFMUstate: FMUstate is NULL"),
        "fmi2SetFMUstate NULL": (ERROR, f"{prefix}fmi2SetFMUstate: FMUstate is NULL"),
        "fmi2FreeFMUstate NULL": (ERROR, f"{prefix}fmi2FreeFMUstate: FMUstate is NULL"),
        "fmi2SerializedFMUstateSize NULL": (ERROR, f"{prefix}fmi2SerializedFMUstateSize: FMUstate is NULL"),
        "fmi2GetFMUstate": (OK, None),
        "fmi2GetFMUstate again": (OK, None),
        "fmi2SerializedFMUstateSize": (OK, None),
        "fmi2SerializeFMUstate small buffer": (ERROR, "fmi2SerializeFMUstate: a buffer of 16 bytes for a state of "),
        "fmi2SerializeFMUstate": (OK, None),
        "fmi2DeSerializeFMUstate truncated": (ERROR, "fmi2DeSerializeFMUstate: "),
        "fmi2DeSerializeFMUstate NULL bytes": (ERROR, "fmi2DeSerializeFMUstate: "),
        "fmi2DeSerializeFMUstate of another FMU": (
            ERROR,
            f"{prefix}fmi2DeSerializeFMUstate: a state of another FMU (GUID '{other_guid}', not {guid})",
        ),
        "fmi2DeSerializeFMUstate": (OK, None),
        "fmi2SetFMUstate": (OK, None),
        "fmi2DoStep at t = 0.002 after fmi2SetFMUstate": (OK, None),
        "fmi2SetFMUstate back": (OK, None),
        "fmi2DoStep at t = 0.002 again": (OK, None),
        "fmi2FreeFMUstate": (OK, None),
        "fmi2FreeFMUstate of the deserialized": (OK, None),
        "fmi2Reset": (OK, None),
        "fmi2DoStep after fmi2Reset": (ERROR, f"{prefix}fmi2DoStep is not allowed in Instantiated"),
    }
    cases |= {case: (ERROR, " is NULL for nvr = 1") for case in NULL_ARRAYS}
    if fixed is not None:
        cases["set fixed parameter in Step Complete"] = (ERROR, f"parameter {fixed} (valueReference ")
    return cases


def expected3(model: str, guid: str, output: str, fixed: str | None, other_guid: str) -> Expected:
    """What fmi3_hostile.c must see: the 2.0 refusals in 3.0's words, and 3.0's own."""
    cases: Expected = {f"NULL fmi3{call}": (ERROR, None) for call in NULL_INSTANCE_CALLS3}
    prefix = f"{model} '{model}': "
    token = f"{prefix}fmi3InstantiateCoSimulation: GUID"
    cases |= {
        "wrong instantiationToken": ("NULL", f"{token} '{ZERO_GUID}' is not this FMU's {guid}"),
        "NULL instantiationToken": ("NULL", f"{token} NULL is not this FMU's {guid}"),
        "event mode used": ("NULL", f"{prefix}fmi3InstantiateCoSimulation: event mode is not supported"),
        "intermediate variables": ("NULL", "fmi3InstantiateCoSimulation: these FMUs provide no intermediate variables"),
        "model exchange": ("NULL", "this FMU supports co-simulation only"),
        "scheduled execution": ("NULL", "this FMU supports co-simulation only"),
        "NULL logMessage": ("instance", None),
        "NULL logMessage fmi3SetFloat64 output": (ERROR, None),
        "NULL logMessage fmi3DoStep h = 0": (ERROR, None),
        "right instantiationToken": ("instance", None),
        "fmi3EnterInitializationMode": (OK, None),
        "fmi3ExitInitializationMode": (OK, None),
        "fmi3GetFloat64 nvr 0 NULL arrays": (OK, None),
        "fmi3GetFloat64 nValues 2": (ERROR, f"{prefix}fmi3GetFloat64: nValues = 2 is not nValueReferences = 1"),
        "fmi3SetFloat64 nValues 0": (ERROR, f"{prefix}fmi3SetFloat64: nValues = 0 is not nValueReferences = 1"),
        "fmi3GetFloat32": (ERROR, f"{prefix}fmi3GetFloat32: this FMU has no Float32 variables"),
        "fmi3SetInt64": (ERROR, f"{prefix}fmi3SetInt64: this FMU has no Int64 variables"),
        "fmi3SetFloat64 unknown vr": (ERROR, f"{prefix}fmi3SetFloat64: no variable has valueReference 100000"),
        "fmi3GetFloat64 unknown vr": (ERROR, f"{prefix}fmi3GetFloat64: no variable has valueReference 100000"),
        "fmi3SetFloat64 output": (ERROR, f"fmi3SetFloat64: variable {output} (valueReference "),
        "fmi3EnterEventMode": (ERROR, f"{prefix}fmi3EnterEventMode is not supported"),
        "fmi3DoStep h = 0": (ERROR, f"{prefix}fmi3DoStep: communicationStepSize = 0.0 must be > 0 and finite"),
        "fmi3DoStep h = -1": (ERROR, "communicationStepSize = -1.0 must be > 0"),
        "fmi3DoStep h = nan": (ERROR, "communicationStepSize = nan must be > 0"),
        "fmi3DoStep h = inf": (ERROR, "communicationStepSize = inf must be > 0 and finite"),
        "fmi3DoStep at the wrong time": (
            ERROR,
            f"{prefix}fmi3DoStep: currentCommunicationPoint = 0.5 is not the FMU's time 0.0",
        ),
        "fmi3DoStep before the FMU's time": (ERROR, "currentCommunicationPoint = -0.001 is not the FMU's time 0.0"),
        "fmi3DoStep NULL lastSuccessfulTime": (ERROR, f"{prefix}fmi3DoStep: lastSuccessfulTime is NULL"),
        "fmi3DoStep at t = 0": (OK, None),
        "fmi3DoStep at t = 0.001": (OK, None),
        "fmi3DoStep at t = 0 again": (ERROR, "currentCommunicationPoint = 0.0 is not the FMU's time 0.002"),
        "fmi3GetFloat64 output": (OK, None),
        "fmi3GetFMUState NULL": (ERROR, f"{prefix}fmi3GetFMUState: FMUState is NULL"),
        "fmi3SetFMUState NULL": (ERROR, f"{prefix}fmi3SetFMUState: FMUState is NULL"),
        "fmi3FreeFMUState NULL": (ERROR, f"{prefix}fmi3FreeFMUState: FMUState is NULL"),
        "fmi3SerializedFMUStateSize NULL": (ERROR, f"{prefix}fmi3SerializedFMUStateSize: FMUState is NULL"),
        "fmi3GetFMUState": (OK, None),
        "fmi3GetFMUState again": (OK, None),
        "fmi3SerializedFMUStateSize": (OK, None),
        "fmi3SerializeFMUState small buffer": (ERROR, "fmi3SerializeFMUState: a buffer of 16 bytes for a state of "),
        "fmi3SerializeFMUState": (OK, None),
        "fmi3DeserializeFMUState truncated": (ERROR, "fmi3DeserializeFMUState: "),
        "fmi3DeserializeFMUState NULL bytes": (ERROR, "fmi3DeserializeFMUState: "),
        "fmi3DeserializeFMUState of another FMU": (
            ERROR,
            f"{prefix}fmi3DeserializeFMUState: a state of another FMU (GUID '{other_guid}', not {guid})",
        ),
        "fmi3DeserializeFMUState": (OK, None),
        "fmi3SetFMUState": (OK, None),
        "fmi3DoStep at t = 0.002 after fmi3SetFMUState": (OK, None),
        "fmi3SetFMUState back": (OK, None),
        "fmi3DoStep at t = 0.002 again": (OK, None),
        "fmi3FreeFMUState": (OK, None),
        "fmi3FreeFMUState of the deserialized": (OK, None),
        "fmi3Reset": (OK, None),
        "fmi3DoStep after fmi3Reset": (ERROR, f"{prefix}fmi3DoStep is not allowed in Instantiated"),
    }
    cases |= {case: (ERROR, " is NULL for nvr = 1") for case in NULL_ARRAYS3}
    if fixed is not None:
        cases["set fixed parameter in Step Mode"] = (ERROR, f"parameter {fixed} (valueReference ")
    return cases


EXPECTED = {2: expected, 3: expected3}
INPUT_CASES = {2: "fmi2SetReal input", 3: "fmi3SetFloat64 input"}
TYPE_LETTERS = {"Real": "r", "Float64": "r", "Integer": "i", "Int32": "i", "Boolean": "b", "String": "s"}


@pytest.fixture(scope="module")
def native3_sources(tmp_path_factory) -> Path:
    """The six native FMUs as FMI 3.0 FMUs without binaries: sanitize_copies compiles their sources."""
    out = tmp_path_factory.mktemp("native3_sources")
    for name in FMU_NAMES:
        native_build.build_fmu(name, out, {}, fmi=3)
    return out


@pytest.fixture(scope="module")
def sanitizing(tmp_path_factory) -> tuple[str, Path]:
    """gcc able to link with ASan and UBSan, and a folder for what it builds."""
    root = tmp_path_factory.mktemp("hostile")
    return sanitizing_gcc(root), root


@pytest.fixture(scope="module")
def hostile2(native_dir, sanitizing):
    """The FMI 2.0 hostile host and the native 2.0 FMUs, all compiled with ASan and UBSan."""
    return _sanitized(2, native_dir, *sanitizing)


@pytest.fixture(scope="module")
def hostile3(native3_sources, sanitizing):
    """The FMI 3.0 hostile host and the native 3.0 FMUs, all compiled with ASan and UBSan."""
    return _sanitized(3, native3_sources, *sanitizing)


def _sanitized(fmi: int, fmus: Path, gcc: str, root: Path) -> tuple[Path, dict[str, Path]]:
    host = _compile_host([gcc], root / f"fmi{fmi}_hostile", extra=SANITIZERS, source=C_HOST / f"fmi{fmi}_hostile.c")
    extracted = extract_native(fmus, root / f"extracted{fmi}")
    return host, sanitize_copies(gcc, extracted, root / f"sanitized{fmi}", fmi)


def _run_hostile(fmi: int, host: Path, folders: dict[str, Path], model: str) -> None:
    """Run the hostile host on `model` (with another FMU's state to refuse) and check every case."""
    md = read_model_description(str(folders[model] / "modelDescription.xml"), validate=False)
    other = "Signals" if model != "Signals" else "CSTRPlant"
    other_guid = read_model_description(str(folders[other] / "modelDescription.xml"), validate=False).guid
    real = [v for v in md.modelVariables if v.type in ("Real", "Float64") and v.causality != "independent"]
    output = next(v for v in real if v.causality == "output")
    input_ = next((v for v in real if v.causality == "input"), None)
    fixed = next((v for v in md.modelVariables if v.causality == "parameter" and v.variability == "fixed"), None)
    command = [
        str(host),
        str(folders[model]),
        model,
        md.guid,
        str(output.valueReference),
        str(input_.valueReference) if input_ else "-",
        str(fixed.valueReference) if fixed else "-",
        TYPE_LETTERS[fixed.type] if fixed else "-",
        str(folders[other]),
        other,
        other_guid,
    ]
    env = {**_clean_environment(), **SANITIZED_ENVIRONMENT}
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    _assert_clean(proc)
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = {}
    for line in proc.stdout.splitlines():
        case, status, message = line.split("\t")
        seen[case] = (status, message)
    want = EXPECTED[fmi](model, md.guid, output.name, fixed.name if fixed else None, other_guid)
    if input_ is not None:
        want[INPUT_CASES[fmi]] = (OK, None)
    assert set(seen) == set(want), set(seen) ^ set(want)
    for case, (status, fragment) in want.items():
        got_status, message = seen[case]
        assert got_status == status, f"{model}: {case}: status {got_status}, expected {status} ({message})"
        if fragment is None:
            assert message == "-", f"{model}: {case}: logged {message!r}"
        else:
            assert fragment in message, f"{model}: {case}: {message!r} lacks {fragment!r}"
    if fmi == 3:
        assert "fmi2" not in proc.stdout, "a 3.0 message names a 2.0 call"


@pytest.mark.parametrize("model", FMU_NAMES)
def test_every_hostile_call_is_refused_with_a_status_and_a_message(hostile2, model):
    _run_hostile(2, *hostile2, model)


@pytest.mark.parametrize("model", FMU_NAMES)
def test_every_hostile_fmi3_call_is_refused_with_a_status_and_a_message(hostile3, model):
    _run_hostile(3, *hostile3, model)
