"""No call sequence crashes a native FMU: tests/c_host/fmi2_hostile.c, built with AddressSanitizer
and UBSan like the FMUs' shipped sources, calls every function with a NULL instance, NULL arrays, a
wrong or NULL GUID, unknown value references, an output and (once initialized) a fixed parameter
to set, steps <= 0 and steps from the wrong time, NULL or short FMU state buffers; each must come
back as fmi2Error, with a message naming what is wrong through the logger (no message where the
instance is NULL), and the instance must step on afterwards as if nothing had happened; a state
round trip runs clean. Skips without gcc or libasan outside CI.
"""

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

from fmus.build import FMU_NAMES

HOSTILE_SOURCE = Path(__file__).parent / "c_host" / "fmi2_hostile.c"
OK, ERROR = "0", "3"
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


def expected(model: str, guid: str, output: str, fixed: str | None) -> dict[str, tuple[str, str | None]]:
    """case -> (status, a part of the message logged, or None for no message)."""
    cases: dict[str, tuple[str, str | None]] = {f"NULL fmi2{call}": (ERROR, None) for call in NULL_INSTANCE_CALLS}
    prefix = f"{model} '{model}': "
    cases |= {
        "wrong GUID": (
            "NULL",
            f"{prefix}fmi2Instantiate: GUID '{{00000000-0000-0000-0000-000000000000}}' is not this FMU's {guid}",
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


@pytest.fixture(scope="module")
def hostile(native_dir, tmp_path_factory):
    """The hostile host and the native FMUs, all compiled with ASan and UBSan."""
    root = tmp_path_factory.mktemp("hostile")
    gcc = sanitizing_gcc(root)
    host = _compile_host([gcc], root / "fmi2_hostile", extra=SANITIZERS, source=HOSTILE_SOURCE)
    folders = sanitize_copies(gcc, extract_native(native_dir, root / "extracted"), root / "sanitized")
    return host, folders


@pytest.mark.parametrize("model", FMU_NAMES)
def test_every_hostile_call_is_refused_with_a_status_and_a_message(hostile, model):
    import subprocess

    host, folders = hostile
    md = read_model_description(str(folders[model] / "modelDescription.xml"), validate=False)
    real = [v for v in md.modelVariables if v.type == "Real"]
    output = next(v for v in real if v.causality == "output")
    input_ = next((v for v in real if v.causality == "input"), None)
    fixed = next((v for v in md.modelVariables if v.causality == "parameter" and v.variability == "fixed"), None)
    command = [
        str(host),
        str(folders[model]),
        model,
        md.guid,
        str(output.valueReference),
        str(input_.valueReference if input_ else -1),
        str(fixed.valueReference if fixed else -1),
        fixed.type[0].lower() if fixed else "-",
    ]
    env = {**_clean_environment(), **SANITIZED_ENVIRONMENT}
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    _assert_clean(proc)
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = {}
    for line in proc.stdout.splitlines():
        case, status, message = line.split("\t")
        seen[case] = (status, message)
    want = expected(model, md.guid, output.name, fixed.name if fixed else None)
    if input_ is not None:
        want["fmi2SetReal input"] = (OK, None)
    assert set(seen) == set(want), set(seen) ^ set(want)
    for case, (status, fragment) in want.items():
        got_status, message = seen[case]
        assert got_status == status, f"{model}: {case}: status {got_status}, expected {status} ({message})"
        if fragment is None:
            assert message == "-", f"{model}: {case}: logged {message!r}"
        else:
            assert fragment in message, f"{model}: {case}: {message!r} lacks {fragment!r}"
