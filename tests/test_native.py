"""The native (C) FMUs: the C equations against the Python ones, the native loop against the
pythonfmu loop, the FMI behaviour (refusals, messages, reset, many instances), conformance and
the archive, a binary compiled by fmpy from the shipped sources, and the C host on Linux, under
Wine and under AddressSanitizer/UBSan.

The C equations (fmus/native/cstr_model.c) and what they borrow from CPython (pycompat.c: float()
of a str, repr, random.gauss) are compiled here into a test library and called through ctypes on
random inputs; Python's exceptions there (math range errors, divisions by zero) must come back as
the same error. Tests that need a tool missing here (cmake, wine)
skip with the reason, and fail instead when CI=true.
"""

import ctypes
import io
import math
import os
import random
import re
import shutil
import struct
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmus import native_build, toolchain
from fmus.build import FMU_NAMES
from fmus.components import equations as eq
from orchestrator import systems
from orchestrator.cosim.loader import load_system
from orchestrator.cosim.master import Component, CoSimulation
from orchestrator.cosim.system import Experiment
from orchestrator.store import COST_METRICS
from orchestrator.systems import builtin_system

N = 10_000
RTOL = 1e-13
IN_CI = os.environ.get("CI", "").lower() == "true"
HOST_SOURCE = Path(__file__).parent / "c_host" / "fmi2_host.c"
MODEL_SOURCES = ("cstr_model.c", "pycompat.c")  # the equations and the CPython they need, without an FMI layer
DEBIAN_WINE64 = "/usr/lib/wine/wine64"


def need(tool_ok: bool, reason: str) -> None:
    """Skip with the reason outside CI; fail in CI, where every tool must be there."""
    if not tool_ok:
        if IN_CI:
            pytest.fail(f"CI=true but {reason}")
        pytest.skip(reason)


# --- the C equations against the Python ones -----------------------------------------------


@pytest.fixture(scope="module")
def model_lib(tmp_path_factory):
    """fmus/native/cstr_model.c and pycompat.c as a shared library of their own, with the FMUs' flags."""
    cc = shutil.which("cc") or shutil.which("gcc")
    need(cc is not None, "no C compiler on PATH")
    out = tmp_path_factory.mktemp("model_lib") / "libcstr_model.so"
    flags = [flag for flag in native_build.CFLAGS if flag != "-fvisibility=hidden"]  # ctypes needs the symbols
    proc = subprocess.run(
        [
            cc,
            *flags,
            "-shared",
            "-fPIC",
            *(str(native_build.NATIVE_DIR / f) for f in MODEL_SOURCES),
            "-o",
            str(out),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    lib = ctypes.CDLL(str(out))
    lib.py_error_type.restype = lib.py_error_text.restype = ctypes.c_char_p
    for name in (
        "cstr_arrhenius",
        "cstr_reaction",
        "cstr_fl_control",
        "cstr_disturbance",
        "py_random_gauss",
        "py_random_random",
    ):
        getattr(lib, name).restype = ctypes.c_double
    return lib


D = ctypes.c_double


class C:
    """Calls into the test library: doubles in, (outputs, error) back."""

    def __init__(self, lib):
        self.lib = lib

    def error(self, err):
        return None if err == 0 else (self.lib.py_error_type(err).decode(), self.lib.py_error_text(err).decode())

    def call(self, name, *args, out=0, restype=None):
        err = ctypes.c_int(0)
        converted = [D(a) if isinstance(a, float) else a for a in args]
        if out:
            buffer = (D * out)()
            value = getattr(self.lib, name)(*converted, buffer, ctypes.byref(err))
            result = tuple(buffer) if restype is None else (value, tuple(buffer))
        else:
            result = getattr(self.lib, name)(*converted, ctypes.byref(err))
        return result, self.error(err.value)


def python(function, *args):
    """(result, None), or (None, (exception type, message)) as the C code reports it."""
    try:
        return function(*args), None
    except (ArithmeticError, ValueError) as error:
        return None, (type(error).__name__, str(error))


def same(c_result, py_result, what):
    (c_value, c_error), (py_value, py_error) = c_result, py_result
    assert c_error == py_error, f"{what}: C error {c_error}, Python {py_error}"
    if py_error is None:
        c_values, py_values = np.ravel(c_value).tolist(), np.ravel(py_value).tolist()
        assert len(c_values) == len(py_values) and all(close(a, b) for a, b in zip(c_values, py_values, strict=True)), (
            f"{what}: C {c_values}, Python {py_values}"
        )


def close(a: float, b: float) -> bool:
    """Within RTOL of each other (relative; so far every case is bit-identical), or both NaN
    (an unstable RK4 step on a stiff random design diverges in both)."""
    return a == b or (a != a and b != b) or abs(a - b) <= RTOL * abs(b)


def plant_args(rng):
    """x1, x2, u, d, Da, b, gamma; one draw in 50 hits a Python exception (x2 = -gamma: a
    division by zero; a huge gamma and x2: exp overflows)."""
    args = [
        rng.uniform(-0.5, 1.5),
        rng.uniform(-5.0, 10.0),
        rng.uniform(-50, 50),
        rng.uniform(-1, 1),
        rng.uniform(0.01, 0.2),
        rng.uniform(1.0, 15.0),
        rng.uniform(5.0, 40.0),
    ]
    pick = rng.random()
    if pick < 0.01:
        args[1] = -args[6]
    elif pick < 0.02:
        args[1], args[6] = 5000.0, 5000.0
    return args


def test_rates_and_right_hand_sides_match_python(model_lib):
    c, rng = C(model_lib), random.Random(1)
    for _ in range(N):
        x1, x2, u, d, Da, b, gamma = plant_args(rng)
        same(c.call("cstr_arrhenius", x2, gamma), python(eq.arrhenius, x2, gamma), "arrhenius")
        same(c.call("cstr_reaction", x1, x2, Da, gamma), python(eq.reaction, x1, x2, Da, gamma), "reaction")
        same(
            c.call("cstr_plant_rhs", x1, x2, u, d, Da, b, gamma, out=2),
            python(eq.plant_rhs, x1, x2, u, d, Da, b, gamma),
            "plant_rhs",
        )
        l1, l2 = rng.uniform(0, 1000), rng.uniform(0, 1e4)
        same(
            c.call("cstr_observer_rhs", x1, x2, u / 10, u, Da, b, gamma, l1, l2, out=2),
            python(eq.observer_rhs, x1, x2, u / 10, u, Da, b, gamma, l1, l2),
            "observer_rhs",
        )
        k_e, low = rng.uniform(0, 30), rng.uniform(-100, 10)
        high = low + rng.uniform(0, 100)
        sigmahat = rng.choice([0.0, rng.uniform(-20, 20)])
        same(
            c.call("cstr_fl_control", x1, x2, d + 4, d, Da, b, gamma, k_e, low, high, sigmahat),
            python(eq.fl_control, x1, x2, d + 4, d, Da, b, gamma, k_e, low, high, sigmahat),
            "fl_control",
        )
        l3 = rng.uniform(0, 1e7)
        same(
            c.call("cstr_extended_observer_rhs", x1, x2, d * 5, u / 10, u, Da, b, gamma, l1, l2, l3, out=3),
            python(eq.extended_observer_rhs, x1, x2, d * 5, u / 10, u, Da, b, gamma, l1, l2, l3),
            "extended_observer_rhs",
        )


def test_observer_gains_substeps_plan_and_phi_functions_match_python(model_lib):
    c, rng = C(model_lib), random.Random(2)
    for k in range(N):
        epsilon = rng.choice([rng.uniform(0.01, 1.0), 1e-200, 0.0]) if k % 100 == 0 else rng.uniform(0.01, 1.0)
        L1, L2, scaling = rng.uniform(0.1, 100), rng.uniform(1, 1000), rng.randrange(2)
        same(
            c.call("cstr_observer_gains", epsilon, L1, L2, scaling, out=2),
            python(eq.observer_gains, epsilon, L1, L2, eq.SCALINGS[scaling]),
            "observer_gains",
        )
        L3 = rng.uniform(0, 1e5)
        same(
            c.call("cstr_extended_observer_gains", epsilon, L1, L2, L3, scaling, out=3),
            python(eq.extended_observer_gains, epsilon, L1, L2, L3, eq.SCALINGS[scaling]),
            "extended_observer_gains",
        )
        l1, l2 = rng.uniform(0, 1e4), rng.uniform(0, 1e5)
        h, nsub = rng.choice([0.001, 0.02, rng.uniform(1e-4, 0.1)]), rng.choice([0, 0, 1, 3])
        same(
            c.call("cstr_observer_substeps", h, l1, l2, nsub),
            python(eq.observer_substeps, h, l1, l2, nsub),
            "observer_substeps",
        )
        l3 = rng.choice([rng.uniform(0, 1e8), math.inf]) if k % 100 == 1 else rng.uniform(0, 1e8)
        same(
            c.call("cstr_extended_observer_substeps", h, l1, l2, l3, nsub),
            python(eq.extended_observer_substeps, h, l1, l2, l3, nsub),
            "extended_observer_substeps",
        )
        etd, coefficients, err = ctypes.c_int(0), (D * 18)(), ctypes.c_int(0)
        n = model_lib.cstr_observer_plan(D(h), D(l1), D(l2), nsub, ctypes.byref(etd), coefficients, ctypes.byref(err))
        py_n, py_coefficients = eq.observer_plan(h, l1, l2, nsub)
        assert (n, bool(etd), err.value) == (py_n, py_coefficients is not None, 0)
        if py_coefficients:
            assert all(close(a, b) for a, b in zip(coefficients, np.ravel(py_coefficients).tolist(), strict=True))
        x = rng.uniform(-0.5, 0.5) if k % 2 else rng.uniform(-60, 60)
        same(c.call("cstr_phi_functions", x, out=4), python(eq.phi_functions, x), "phi_functions")
        dt = rng.uniform(1e-4, 0.05)
        l2 = max(l2, 1.0 / dt)
        same(
            c.call("cstr_etd_coefficients", l1, l2, dt, out=18),
            python(lambda *a: np.ravel(eq.etd_coefficients(*a)), l1, l2, dt),
            "etd_coefficients",
        )


def test_integrators_match_python(model_lib):
    c, rng = C(model_lib), random.Random(3)
    for _ in range(N):
        x1, x2, u, d, Da, b, gamma = plant_args(rng)
        h, n = rng.uniform(1e-4, 0.05), rng.randrange(1, 5)
        same(
            c.call("cstr_rk4_plant", x1, x2, u, d, Da, b, gamma, h, n, out=2),
            python(eq.rk4_plant, x1, x2, u, d, Da, b, gamma, h, n),
            "rk4_plant",
        )
        epsilon, L1, L2 = rng.uniform(0.02, 0.5), rng.uniform(1, 50), rng.uniform(10, 400)
        l1, l2 = eq.observer_gains(epsilon, L1, L2, rng.choice(eq.SCALINGS))
        nsub = rng.choice([0, 0, 0, 1, 2])
        etd, coefficients, err = ctypes.c_int(0), (D * 18)(), ctypes.c_int(0)
        m = model_lib.cstr_observer_plan(D(h), D(l1), D(l2), nsub, ctypes.byref(etd), coefficients, ctypes.byref(err))
        y = rng.uniform(0, 6)
        same(
            c.call("cstr_advance_observer", x1, x2, y, u, Da, b, gamma, l1, l2, h, m, etd, coefficients, out=2),
            python(eq.advance_observer, x1, x2, y, u, Da, b, gamma, l1, l2, h, nsub),
            "advance_observer",
        )
        same(
            c.call("cstr_rk4_observer", x1, x2, y, u, Da, b, gamma, l1, l2, h, n, out=2),
            python(eq.rk4_observer, x1, x2, y, u, Da, b, gamma, l1, l2, h, n),
            "rk4_observer",
        )
        l1, l2, l3 = eq.extended_observer_gains(epsilon, L1, L2, rng.uniform(0, 1e5), rng.choice(eq.SCALINGS))
        m = eq.extended_observer_substeps(h, l1, l2, l3, nsub)
        sh = rng.uniform(-10, 10)
        same(
            c.call("cstr_rk4_extended_observer", x1, x2, sh, y, u, Da, b, gamma, l1, l2, l3, h, m, out=3),
            python(eq.rk4_extended_observer, x1, x2, sh, y, u, Da, b, gamma, l1, l2, l3, h, m),
            "rk4_extended_observer",
        )


def test_pid_and_signals_match_python(model_lib):
    c, rng = C(model_lib), random.Random(4)
    for _ in range(N):
        e, integral, e_f = rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-10, 10)
        Kp, Ki, Kd = rng.uniform(0, 20), rng.uniform(0, 50), rng.uniform(0, 1)
        Tf = rng.choice([0.0, rng.uniform(1e-3, 0.1)])
        low = rng.uniform(-200, 0)
        high = low + rng.uniform(0, 300)
        u = D(0.0)
        err = ctypes.c_int(0)
        saturation = model_lib.cstr_pid_output(
            D(e), D(integral), D(e_f), D(Kp), D(Ki), D(Kd), D(Tf), D(low), D(high), ctypes.byref(u), ctypes.byref(err)
        )
        assert ((u.value, saturation), err.value) == (eq.pid_output(e, integral, e_f, Kp, Ki, Kd, Tf, low, high), 0)
        h, anti_windup = rng.uniform(1e-4, 0.05), rng.randrange(2)
        sat = rng.choice([-1, 0, 1])
        same(
            c.call("cstr_pid_advance", e, integral, e_f, sat, Ki, Tf, h, anti_windup, out=2),
            python(eq.pid_advance, e, integral, e_f, sat, Ki, Tf, h, bool(anti_windup)),
            "pid_advance",
        )
        t, offset, amplitude, omega = rng.uniform(0, 30), rng.uniform(0, 5), rng.uniform(0, 1), rng.uniform(0, 3)
        steps = sorted((rng.uniform(0, 30), rng.uniform(0, 5)) for _ in range(rng.randrange(4)))
        flat = (D * max(1, 2 * len(steps)))(*[v for step in steps for v in step])
        same(
            c.call("cstr_reference", t, offset, amplitude, omega, flat, ctypes.c_size_t(len(steps)), out=2),
            python(eq.reference, t, offset, amplitude, omega, steps),
            "reference",
        )
        same(
            c.call("cstr_disturbance", t, amplitude, omega), python(eq.disturbance, t, amplitude, omega), "disturbance"
        )
    assert c.call("cstr_disturbance", math.inf, 1.0, 1.0)[1] == ("ValueError", "math domain error")


NUMBERS = [
    "1",
    "2.5",
    " 3e1 ",
    "1_0",
    "+4",
    "-2",
    ".5",
    "7.",
    "1e-3",
    "inf",
    "-Infinity",
    "nan",
    "1__0",
    "_1",
    "0x10",
    "abc",
    "",
    "1e",
    "1.5.2",
    "\t6\n",
    "1e400",
    "2:3",
    "1_000.2_5",
    "e5",
    "+",
    "-.5e+2",
]


def test_step_schedule_parser_matches_python(model_lib):
    rng = random.Random(5)
    message = ctypes.create_string_buffer(1024)
    for _ in range(N):
        items = []
        for _ in range(rng.randrange(5)):
            items.append(
                rng.choice(
                    [
                        f"{rng.choice(NUMBERS)}:{rng.choice(NUMBERS)}",
                        f"{rng.uniform(0, 20):.6g} : {rng.uniform(0, 6):.4g}",
                        rng.choice(NUMBERS),
                        " ",
                    ]
                )
            )
        text = (
            "".join(f"{item}{rng.choice([',', ';', ' ,'])}" for item in items)[:-1] if items else rng.choice(["", " "])
        )
        encoded = text.encode()
        steps = (D * (2 * model_lib.cstr_count_steps(encoded)))()
        model_lib.cstr_parse_steps.restype = ctypes.c_long
        n = model_lib.cstr_parse_steps(encoded, steps, message, ctypes.c_size_t(1024))
        try:
            expected = eq.parse_steps(text)
        except ValueError as error:
            assert n == -1 and message.value.decode() == str(error), text
        else:
            assert n == len(expected), (text, n, expected)
            assert [(steps[2 * k], steps[2 * k + 1]) for k in range(n)] == expected, text


def _exported_functions(source: str) -> set[str]:
    """The names of the functions a C file defines without `static`."""
    text = (native_build.NATIVE_DIR / source).read_text()
    return set(re.findall(r"^(?!static)[a-z][\w ]*?\**\b(\w+)\([^;]*?$", text, flags=re.MULTILINE))


def test_the_model_file_holds_the_equations_and_pycompat_what_they_borrow_from_cpython():
    """cstr_model.c reads as equations.py does: each function it exports is equations.py's of the
    same name (count_steps aside: the room parse_steps needs); the CPython it needs, pycompat.c's."""
    twins = {name for name in dir(eq) if callable(getattr(eq, name))}
    model = _exported_functions("cstr_model.c")
    assert model and {name.removeprefix("cstr_") for name in model} - twins == {"count_steps"}
    assert all(name.startswith("cstr_") for name in model), model
    borrowed = _exported_functions("pycompat.c")
    assert {"py_float", "py_repr_float", "py_repr_str", "py_random_gauss", "py_error_text"} <= borrowed
    assert all(name.startswith("py_") for name in borrowed), borrowed


def test_repr_and_random_match_python(model_lib):
    """Messages quote values as Python's repr() does; the sensor noise is random.Random's."""
    rng = random.Random(6)
    out = ctypes.create_string_buffer(128)
    specials = [
        0.0,
        -0.0,
        1e16,
        1e15,
        123456789012345678.0,
        1e-4,
        1e-5,
        0.1,
        -1.5,
        5e-324,
        1.7976931348623157e308,
        math.inf,
        -math.inf,
        math.nan,
        1e6,
        0.07,
        199.82,
        2.0**60,
    ]
    values = (
        specials
        + [struct.unpack("d", rng.randbytes(8))[0] for _ in range(N)]
        + [round(rng.uniform(-1e3, 1e3), rng.randrange(8)) for _ in range(N)]
    )
    for value in values:
        model_lib.py_repr_float(D(value), out, ctypes.c_size_t(128))
        assert out.value.decode() == repr(value)
    alphabet = "ab '\"\\\n\t\x01\x7f:,;"
    for _ in range(N // 10):
        text = "".join(rng.choice(alphabet) for _ in range(rng.randrange(8)))
        model_lib.py_repr_str(text.encode(), out, ctypes.c_size_t(128))
        assert out.value.decode() == repr(text)
    state = ctypes.create_string_buffer(8192)
    for seed in (0, 1, 7, -5, 2**31 - 1, -(2**31), 123456789):
        model_lib.py_random_seed(state, ctypes.c_longlong(seed))
        reference = random.Random(seed)
        draws = [model_lib.py_random_gauss(state) for _ in range(1500)]
        assert draws == [reference.gauss(0.0, 1.0) for _ in range(1500)], seed


# --- the native FMUs against the pythonfmu FMUs ----------------------------------------------

LOOP_COLUMNS = ("plant.y", "plant.x1", "observer.xhat1", "observer.xhat2", "controller.u")


def _loop_system(kind, folder):
    """The built-in paper loop (fl, pid) or the EHGO-FL loop of orchestrator/systems/ehgo_loop.toml."""
    if kind == "ehgo":
        return load_system(Path(systems.__file__).parent / "ehgo_loop.toml", fmu_dir=folder)
    return builtin_system(kind, fmu_dir=folder)


@pytest.mark.parametrize("kind", ["fl", "pid", "ehgo"])
@pytest.mark.parametrize("step", [0.001, 0.02])
def test_native_loop_matches_the_pythonfmu_loop(fmu_dir, native_dir, kind, step):
    """The paper's 20 s loop through our master, once on each kind of FMU."""
    experiment = Experiment(stop=20.0, step=step, output_interval=0.02)
    results = {}
    for folder in (fmu_dir, native_dir):
        with CoSimulation(_loop_system(kind, folder)) as cosim:
            results[folder] = cosim.run(experiment=experiment)
        assert results[folder].ok, results[folder].message
    python_result, native_result = results[fmu_dir], results[native_dir]
    assert len(native_result.samples) == len(python_result.samples) == 1001
    for column in LOOP_COLUMNS + (("observer.sigmahat",) if kind == "ehgo" else ()):
        assert np.ptp(python_result[column]) > 1e-2, column  # it moves: the comparison is not of constants
        difference = np.max(np.abs(native_result[column] - python_result[column]))
        assert difference <= 1e-10, f"{kind} at step {step}: {column} differs by {difference}"


def test_model_description_equals_the_pythonfmu_one(fmu_dir, native_dir):
    """Every variable, unit, structure and experiment as the pythonfmu FMU says; only the GUID,
    generationTool, needsExecutionTool, SourceFiles and the FMU state capabilities differ."""
    from xml.etree import ElementTree

    for name in FMU_NAMES:
        python_md = ElementTree.fromstring(zipfile.ZipFile(fmu_dir / f"{name}.fmu").read("modelDescription.xml"))
        native_md = ElementTree.fromstring(zipfile.ZipFile(native_dir / f"{name}.fmu").read("modelDescription.xml"))
        assert native_md.get("guid") == native_build.native_guid(name) != python_md.get("guid")
        assert native_md.get("generationTool") == native_build.GENERATION_TOOL
        cosim = native_md.find("CoSimulation")
        assert (
            cosim.get("needsExecutionTool") == "false"
            and python_md.find("CoSimulation").get("needsExecutionTool") == "true"
        )
        listed = [f.get("name") for f in cosim.find("SourceFiles")]
        assert listed == [f"{name}.c", "fmi2_cosim.c", "cstr_model.c", "pycompat.c"]
        cosim.remove(cosim.find("SourceFiles"))
        for attribute in ("guid", "generationTool"):
            native_md.set(attribute, python_md.get(attribute))
        cosim.set("needsExecutionTool", "true")
        for capability in native_build.STATE_CAPABILITIES:
            assert cosim.get(capability) == "true" and python_md.find("CoSimulation").get(capability) == "false"
            cosim.set(capability, "false")
        for root in (native_md, python_md):  # compare content, not indentation
            for element in root.iter():
                element.text = element.tail = None
        assert ElementTree.tostring(native_md) == ElementTree.tostring(python_md), name


def _set(c, values):
    for key, value in values.items():
        v = c.variables[key]
        setter = {
            "Real": c.fmu.setReal,
            "Integer": c.fmu.setInteger,
            "String": c.fmu.setString,
            "Boolean": c.fmu.setBoolean,
        }[v.type]
        setter([v.valueReference], [value])


def _scenario(c, parameters, later=None, t=0.0, h=0.001):
    """Initialize with `parameters`, step twice (setting `later` before the first step); the
    statuses (fmi2ExitInitializationMode's, then the steps'), the outputs and every message logged."""
    c.fmu.setupExperiment(startTime=0.0)
    _set(c, parameters)
    c.fmu.enterInitializationMode()
    statuses = [c.c_exit_initialization(c.handle)]
    _set(c, later or {})
    statuses += [c.c_do_step(c.handle, t, h, 1), c.c_do_step(c.handle, t + h, h, 1)]
    outputs = [v.valueReference for v in c.md.modelVariables if v.causality == "output"]
    return statuses, c.fmu.getReal(outputs), list(c.messages)


@pytest.mark.parametrize(
    "name, parameters, later, t, h",
    [
        ("HighGainObserver", {"epsilon": -0.1}, None, 0.0, 0.001),
        ("HighGainObserver", {"epsilon": 0.0}, None, 0.0, 0.001),
        ("HighGainObserver", {"scaling": "textbook"}, None, 0.0, 0.001),
        ("HighGainObserver", {"scaling": "it's"}, None, 0.0, 0.001),
        ("HighGainObserver", {"nsub": -1}, None, 0.0, 0.001),
        ("HighGainObserver", {"gamma": -2.5}, None, 0.0, 0.001),
        ("FLController", {"u_min": 5.0, "u_max": 1.0}, None, 0.0, 0.001),
        ("FLController", {"gamma": 0.0}, None, 0.0, 0.001),
        ("FLController", {}, {"xhat2": -20.0}, 0.0, 0.001),  # the law divides by gamma + xhat2 = 0
        ("FLController", {}, {"sigmahat": float("nan")}, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"epsilon": 0.0}, None, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"scaling": "it's"}, None, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"L3": -1.0}, None, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"gamma": 0.0}, None, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"sigmahat_0": float("inf")}, None, 0.0, 0.001),
        ("ExtendedHighGainObserver", {"L3": 1e300, "nsub": 1}, {"y": 1e10}, 0.0, 0.001),  # non-finite state
        ("ExtendedHighGainObserver", {"sigmahat_0": 2.0}, {"y": 4.0, "u": 9.0}, 0.0, 0.02),  # no problem
        ("CSTRPlant", {"Da": float("nan")}, None, 0.0, 0.001),
        ("CSTRPlant", {"nsub": 0}, None, 0.0, 0.001),
        ("CSTRPlant", {"gamma": -1.0}, None, 0.0, 0.001),
        ("CSTRPlant", {"noise_std": -0.1}, None, 0.0, 0.001),
        ("CSTRPlant", {}, {"u": float("inf")}, 0.0, 0.001),
        ("CSTRPlant", {}, {"u": 1e308}, 0.0, 10.0),  # the state turns non-finite
        ("CSTRPlant", {"noise_std": 0.1, "noise_seed": -3}, {"u": 9.0}, 0.0, 0.01),  # no problem: the same noise
        ("Signals", {"yr_steps": "2:five"}, None, 0.0, 0.001),
        ("Signals", {"yr_steps": "1:2:3"}, None, 0.0, 0.001),
        ("Signals", {"yr_steps": "inf:2; 1:3"}, None, 0.0, 0.001),
        ("Signals", {"yr_steps": " 0.0005 : 4.5 ; 1_0:3"}, None, 0.0, 0.001),  # valid, the step at once
        ("PIDController", {"Tf": -1.0}, None, 0.0, 0.001),
        ("PIDController", {"u_min": 2.0, "u_max": -2.0}, None, 0.0, 0.001),
        ("PIDController", {"Kd": 0.5, "anti_windup": False}, {"y": 3.0, "yr": 4.0}, 0.0, 0.001),
    ],
)
def test_refusals_and_messages_are_the_pythonfmu_ones(fmu_dir, native_dir, tmp_path, name, parameters, later, t, h):
    """The same calls on both kinds: the same statuses (fmi2Error from fmi2ExitInitializationMode
    on a refused value, fmi2Discard on a refused step), the same outputs and the same messages,
    word for word, logged at Error level."""
    runs = []
    for folder in (fmu_dir, native_dir):  # one after the other: fmpy's logger proxy serves the latest instance
        c = Component("c", folder / f"{name}.fmu", tmp_path / folder.name)
        try:
            runs.append(_scenario(c, parameters, later, t, h))
        finally:
            c.free()
    python_run, native_run = runs
    assert native_run == python_run
    statuses, _, messages = native_run
    refused = statuses != [0, 0, 0]
    assert refused == bool(messages), messages
    assert statuses[0] in (0, 3), statuses  # fmi2OK, or fmi2Error: the value is refused at initialization
    if refused:
        assert 2 in statuses[1:] and all(status == 3 for status, _ in messages), native_run  # fmi2Discard, fmi2Error
        assert any(f"{name} 'c' refuses the step at t = " in message for _, message in messages), messages


def test_wrong_state_calls_are_errors(native_dir, tmp_path):
    """The FMI 2.0 state machine: stepping before initialization, initializing twice."""
    c = Component("c", native_dir / "CSTRPlant.fmu", tmp_path)
    try:
        assert c.c_do_step(c.handle, 0.0, 0.001, 1) == 3
        assert c.messages[-1] == (3, "CSTRPlant 'c': fmi2DoStep is not allowed in Instantiated")
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):  # fmpy's error for a call that returns fmi2Error
            c.fmu.enterInitializationMode()
        assert "fmi2EnterInitializationMode is not allowed in Initialization Mode" in c.messages[-1][1]
        c.fmu.exitInitializationMode()
        assert c.c_do_step(c.handle, 0.0, 0.001, 1) == 0
    finally:
        c.free()


def test_forty_instances_interleaved_are_independent_and_reset_to_start(native_dir, tmp_path):
    """40 observers of one FMU in one process, each with its own gains and input, stepped in
    turn: each follows its own Python trajectory exactly; a reset brings back the start values
    and the same run again."""
    instances = []
    try:
        for k in range(40):
            c = Component(f"o{k}", native_dir / "HighGainObserver.fmu", tmp_path / str(k))
            values = {
                "epsilon": 0.05 + 0.01 * k,
                "xhat2_0": 0.1 * k,
                "scaling": eq.SCALINGS[k % 2],
                "nsub": 30 if k % 3 == 0 else 0,
            }
            c.fmu.setupExperiment(startTime=0.0)
            _set(c, values)
            c.fmu.enterInitializationMode()
            c.fmu.exitInitializationMode()
            _set(c, {"y": 4.0 + 0.01 * k, "u": 9.0})
            instances.append((c, values))
        vrs = [instances[0][0].variables[n].valueReference for n in ("xhat1", "xhat2")]
        h = 0.01
        for step in range(100):
            for c, _ in instances:
                assert c.c_do_step(c.handle, step * h, h, 1) == 0
        for k, (c, values) in enumerate(instances):
            l1, l2 = eq.observer_gains(values["epsilon"], 10.0, 199.82, values["scaling"])
            x = (0.0, values["xhat2_0"])
            for _ in range(100):
                x = eq.advance_observer(*x, 4.0 + 0.01 * k, 9.0, 0.07, 8.0, 20.0, l1, l2, h, values["nsub"])
            assert tuple(c.fmu.getReal(vrs)) == x, k
        c, values = instances[7]
        c.fmu.reset()
        start = [c.variables[n].valueReference for n in ("epsilon", "xhat1", "xhat2", "nsub")]
        assert c.fmu.getReal(start[:3]) == [0.1, 0.0, 0.0] and c.fmu.getInteger(start[3:]) == [0]
        assert c.fmu.getString([c.variables["scaling"].valueReference]) == [b"paper"]
    finally:
        for c, _ in instances:
            c.free()


# --- conformance and the archive -------------------------------------------------------------


@pytest.mark.parametrize("name", FMU_NAMES)
def test_native_fmu_conformance(native_dir, name):
    """fmpy validate, the FMI 2.0 XSD, no escaping paths, no Python, the binaries and sources."""
    import fmpy
    from lxml import etree

    path = native_dir / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    schema = etree.XMLSchema(file=str(Path(fmpy.__file__).parent / "schema" / "fmi2" / "fmi2ModelDescription.xsd"))
    archive = zipfile.ZipFile(path)
    assert schema.validate(etree.fromstring(archive.read("modelDescription.xml"))), [str(e) for e in schema.error_log]
    entries = archive.namelist()
    assert all(not e.startswith("/") and ".." not in e.split("/") for e in entries)
    assert not [e for e in entries if e.endswith((".py", ".pyc")) or "python" in e.lower()]
    assert {f"binaries/linux64/{name}.so", f"binaries/win64/{name}.dll"} <= set(entries)
    assert {f"sources/{f}" for f in native_build.source_files(name)} <= set(entries)
    assert (
        set(archive.read(f"binaries/linux64/{name}.so")[:4]) and archive.read(f"binaries/win64/{name}.dll")[:2] == b"MZ"
    )


def test_same_sources_give_a_byte_identical_fmu(native_dir, tmp_path):
    found, _ = native_build.toolchains()
    again = native_build.build_fmu("Signals", tmp_path, found)
    assert again.read_bytes() == (native_dir / "Signals.fmu").read_bytes()
    assert len({native_build.native_guid(name) for name in FMU_NAMES}) == len(FMU_NAMES)


# --- other hosts: the C host on Linux, under Wine, and under the sanitizers -------------------


def _fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def _compile_host(compiler: list[str], out: Path, extra=(), source: Path = HOST_SOURCE) -> Path:
    proc = subprocess.run(
        [
            *compiler,
            "-std=c99",
            "-D_DEFAULT_SOURCE",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            *extra,
            f"-I{_fmi_headers()}",
            str(source),
            "-o",
            str(out),
            # Windows: stripped as the FMUs' DLLs are (toolchain.compile_binary), so that zig links the
            # mingw-w64 runtime it built for them; unstripped it builds a second one (~3 CPU-minutes)
            *(["-ldl"] if out.suffix != ".exe" else ["-g0", "-s"]),
        ],
        # Outside the checkout: zig keys its mingw-w64 runtime by the path of its lib folder, which it
        # takes relative to the working directory when the venv is below it (the Quickstart's .venv),
        # so a compile from the checkout builds a second runtime (2-3 CPU-minutes) beside the DLLs'.
        cwd=out.parent,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, f"compiling the C host failed:\n{proc.stderr}"
    return out


def _clean_environment() -> dict:
    """No LD_PRELOAD, no PYTHONHOME, no PYTHONPATH: nothing but a PATH."""
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin")}


def extract_native(native_dir: Path, root: Path, models: tuple[str, ...] = FMU_NAMES) -> dict[str, Path]:
    """model -> the native FMU extracted to a folder with a space in its name."""
    folders = {}
    for model in models:
        folders[model] = root / f"{model} fmu"
        with zipfile.ZipFile(native_dir / f"{model}.fmu") as fmu:
            fmu.extractall(folders[model])
    return folders


@pytest.fixture(scope="module")
def extracted_native(native_dir, tmp_path_factory):
    return extract_native(native_dir, tmp_path_factory.mktemp("native_extracted"))


@pytest.fixture(scope="module")
def linux_host(tmp_path_factory):
    gcc = shutil.which("gcc")
    need(gcc is not None, "no gcc on PATH: cannot compile the C host")
    return _compile_host([gcc], tmp_path_factory.mktemp("host") / "fmi2_host")


def _host_rows(proc) -> np.ndarray:
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[fmi2Error]" not in proc.stderr, proc.stderr[-3000:]
    return np.loadtxt(io.StringIO(proc.stdout), delimiter=",", ndmin=2)


@pytest.mark.parametrize("model", FMU_NAMES)
def test_c_host_runs_native_fmus_without_any_environment(linux_host, extracted_native, native_dir, model):
    """The C host with a bare environment (pythonfmu FMUs need LD_PRELOAD and PYTHONHOME there):
    the same numbers as fmpy on the same FMU."""
    from test_c_host import CASES, N_STEPS, STEP, STOP, host_command

    start_values, outputs = CASES[model]
    proc = subprocess.run(
        host_command(linux_host, extracted_native[model], start_values, outputs),
        env=_clean_environment(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    rows = _host_rows(proc)
    assert rows.shape == (N_STEPS + 1, 1 + len(outputs))
    reference = simulate_fmu(
        str(native_dir / f"{model}.fmu"),
        start_time=0.0,
        stop_time=STOP,
        step_size=STEP,
        output_interval=STEP,
        start_values=start_values,
        output=list(outputs),
    )
    for column, name in enumerate(outputs, start=1):
        np.testing.assert_array_equal(rows[:, column], reference[name], err_msg=f"{model}.{name}")


def wine_loader() -> str | None:
    """Wine's loader: `wine` or `wine64` on PATH, else where Debian's wine64 package puts it
    (/usr/lib/wine/wine64, with nothing on PATH unless the `wine` package is installed too)."""
    found = shutil.which("wine") or shutil.which("wine64")
    if found is None and os.access(DEBIAN_WINE64, os.X_OK):
        found = DEBIAN_WINE64
    return found


@pytest.fixture(scope="module")
def wine(tmp_path_factory):
    """(wine command, the C host cross-compiled for win64 by zig, environment with a fresh prefix).
    The prefix's wineserver stays up for the module (each Wine start then skips starting it) and
    is shut down at the end."""
    wine = wine_loader()
    need(wine is not None, "no wine on PATH nor in /usr/lib/wine (Debian: apt-get install wine)")
    zig = toolchain.zig_command()
    need(zig is not None, "the ziglang package is not installed")
    root = tmp_path_factory.mktemp("wine")
    exe = _compile_host([*zig, "cc", "-target", "x86_64-windows-gnu"], root / "fmi2_host.exe")
    env = {
        **_clean_environment(),
        "HOME": str(root),
        "WINEPREFIX": str(root / "prefix"),
        "WINEDEBUG": "-all",
        "WINEDLLOVERRIDES": "mscoree,mshtml=",  # no offer to install Mono or Gecko into the new prefix
    }
    server = shutil.which("wineserver") or str(Path(wine).parent / "wineserver64")
    (root / "prefix").mkdir()
    quiet = {"env": env, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}  # the server forks, keeping pipes
    subprocess.run([server, "--persistent"], **quiet, timeout=60, check=True)
    subprocess.run([wine, "wineboot", "--init"], **quiet, timeout=300)  # the prefix, once
    yield wine, exe, env
    subprocess.run([server, "--kill"], **quiet, timeout=60)


def _windows_path(path: Path) -> str:
    return "Z:" + str(path).replace("/", "\\")


def test_c_host_under_wine_runs_the_win64_binaries_as_linux_does(linux_host, wine, extracted_native):
    """The win64 DLLs in the same host compiled for Windows, under Wine: the Linux numbers to 1e-12."""
    from test_c_host import CASES, host_command

    wine_command, exe, env = wine
    for model in FMU_NAMES:
        start_values, outputs = CASES[model]
        command = host_command(linux_host, extracted_native[model], start_values, outputs, n_steps=500)
        linux = _host_rows(
            subprocess.run(command, env=_clean_environment(), capture_output=True, text=True, timeout=60)
        )
        windows_command = [wine_command, str(exe), _windows_path(extracted_native[model]), *command[2:]]
        windows = _host_rows(subprocess.run(windows_command, env=env, capture_output=True, text=True, timeout=300))
        assert windows.shape == linux.shape == (501, 1 + len(outputs)), model
        np.testing.assert_allclose(windows, linux, rtol=0, atol=1e-12, err_msg=model)


def test_c_host_under_wine_runs_the_fmi3_windows_binaries_as_linux_does(wine, tmp_path):
    """tests/c_host/fmi3_host.c, compiled for Windows by zig, on the FMI 3.0 x86_64-windows DLLs
    under Wine (this module's prefix): the Linux host's numbers to 1e-12, as for 2.0. Two FMUs,
    built here for both platforms, keep it cheap."""
    from test_c_host import CASES, host_command
    from test_native_fmi3 import run_host

    wine_command, _, env = wine
    zig = toolchain.zig_command()
    assert zig is not None  # the wine fixture needs it too
    source = HOST_SOURCE.with_name("fmi3_host.c")
    hosts = {
        "linux": _compile_host([str(shutil.which("gcc"))], tmp_path / "fmi3_host", source=source),
        "windows": _compile_host(
            [*zig, "cc", "-target", "x86_64-windows-gnu"], tmp_path / "fmi3_host.exe", source=source
        ),
    }
    models = ("CSTRPlant", "HighGainObserver")
    folders = extract_native(
        native_build.build_all(tmp_path / "fmus", models, fmi=3).fmus["CSTRPlant"].parent, tmp_path, models
    )
    for model in models:
        command = host_command(hosts["linux"], folders[model], *CASES[model], n_steps=500)
        linux = np.loadtxt(io.StringIO(run_host(command, _clean_environment())), delimiter=",", ndmin=2)
        windows_command = [wine_command, str(hosts["windows"]), _windows_path(folders[model]), *command[2:]]
        windows = np.loadtxt(io.StringIO(run_host(windows_command, env)), delimiter=",", ndmin=2)
        assert windows.shape == linux.shape == (501, 1 + len(CASES[model][1])), model
        np.testing.assert_allclose(windows, linux, rtol=0, atol=1e-12, err_msg=model)


SANITIZERS = ("-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-fno-sanitize-recover=undefined", "-g")
SANITIZED_ENVIRONMENT = {
    "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
    "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1",
}


def sanitizing_gcc(tmp: Path) -> str:
    """gcc, once it has linked a program with ASan and UBSan (Debian's gcc brings libasan and
    libubsan with it); skips, or fails in CI, where it cannot."""
    gcc = shutil.which("gcc")
    need(gcc is not None, "no gcc on PATH")
    (tmp / "probe.c").write_text("int main(void) { return 0; }\n")
    proc = subprocess.run(
        [gcc, *SANITIZERS, str(tmp / "probe.c"), "-o", str(tmp / "probe")], capture_output=True, text=True
    )
    need(proc.returncode == 0, f"gcc cannot link with -fsanitize=address,undefined (libasan?): {proc.stderr[-300:]}")
    return gcc


def sanitize_copies(gcc: str, extracted: dict[str, Path], root: Path, fmi: int = 2) -> dict[str, Path]:
    """model -> a copy of the extracted FMI `fmi` FMU whose Linux binary is its shipped sources
    compiled with ASan and UBSan. The shared sources (the same bytes in every FMU) are compiled once."""

    def compile_c(*args: str) -> None:
        proc = subprocess.run([gcc, *native_build.CFLAGS, *SANITIZERS, "-fPIC", *args], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr

    folders = {model: root / model for model in extracted}
    for model, folder in extracted.items():
        shutil.copytree(folder, folders[model])
    shared = folders[next(iter(folders))] / "sources"
    shared_sources = native_build.source_files(next(iter(folders)), fmi)[1:]  # all but the model's own file
    objects = [str(root / f"{Path(f).stem}.o") for f in shared_sources]
    for source, obj in zip(shared_sources, objects, strict=True):
        compile_c("-c", f"-I{shared}", str(shared / source), "-o", obj)
    platform = "linux64" if fmi == 2 else native_build.FMI3_PLATFORMS["linux64"]
    for model, folder in folders.items():
        sources = folder / "sources"
        library = folder / "binaries" / platform / f"{model}.so"
        library.parent.mkdir(parents=True, exist_ok=True)
        compile_c("-shared", f"-I{sources}", str(sources / f"{model}.c"), *objects, "-o", str(library), "-lm")
    return folders


@pytest.fixture(scope="module")
def sanitized(extracted_native, tmp_path_factory):
    """The C host and every native FMU's shipped sources compiled with ASan and UBSan."""
    root = tmp_path_factory.mktemp("sanitized")
    gcc = sanitizing_gcc(root)
    host = _compile_host([gcc], root / "fmi2_host", extra=SANITIZERS)
    return host, sanitize_copies(gcc, extracted_native, root), {**_clean_environment(), **SANITIZED_ENVIRONMENT}


def _assert_clean(proc):
    report = proc.stderr
    assert "AddressSanitizer" not in report and "runtime error" not in report and "LeakSanitizer" not in report, report[
        -4000:
    ]


@pytest.mark.parametrize("model", FMU_NAMES)
def test_sanitizers_find_nothing_in_2000_resets(sanitized, model):
    from test_c_host import CASES, host_command

    host, folders, env = sanitized
    start_values, outputs = CASES[model]
    command = host_command(host, folders[model], start_values, outputs, n_steps=20)
    proc = subprocess.run(
        [command[0], "-r", "2000", *command[1:]], env=env, capture_output=True, text=True, timeout=300
    )
    _assert_clean(proc)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(proc.stdout.splitlines()) == 21  # the last run only


@pytest.mark.parametrize(
    "model, bad",
    [
        ("CSTRPlant", {"gamma": -1.0}),
        ("Signals", {"yr_steps": "1:2, x:'3'"}),
        ("HighGainObserver", {"scaling": "z" * 3000}),
        ("ExtendedHighGainObserver", {"scaling": "z" * 3000}),
        ("PIDController", {"Tf": -1.0}),
    ],
)
def test_sanitizers_find_nothing_on_bad_input(sanitized, model, bad):
    from test_c_host import CASES, host_command

    host, folders, env = sanitized
    start_values, outputs = CASES[model]
    proc = subprocess.run(
        host_command(host, folders[model], {**start_values, **bad}, outputs, n_steps=5),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    _assert_clean(proc)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "fmi2ExitInitializationMode failed at t = 0 with fmi2Error" in proc.stderr, proc.stderr[-3000:]
    assert f"{model} '{model}': parameter " in proc.stderr, proc.stderr[-3000:]


def test_a_binary_fmpy_compiles_from_the_shipped_sources_gives_the_same_results(native_dir, tmp_path):
    """A user's way to a binary: fmpy's build_platform_binary (CMake) on the FMU's sources/."""
    from fmpy.build import build_platform_binary

    need(shutil.which("cmake") is not None, "no cmake on PATH (fmpy's build_platform_binary needs it)")
    need(shutil.which("c++") is not None, "no C++ compiler on PATH (fmpy's CMake project enables C++)")
    from test_c_host import CASES

    for model in ("CSTRPlant", "HighGainObserver"):
        folder = tmp_path / model
        with zipfile.ZipFile(native_dir / f"{model}.fmu") as fmu:
            fmu.extractall(folder)
        shipped = folder / "binaries" / "linux64" / f"{model}.so"
        shipped.unlink()
        (tmp_path / f"{model}-build").mkdir()
        build_platform_binary(folder, build_dir=tmp_path / f"{model}-build")
        assert shipped.is_file()
        start_values, outputs = CASES[model]
        runs = [
            simulate_fmu(
                str(path),
                stop_time=2.0,
                step_size=0.001,
                output_interval=0.001,
                start_values=start_values,
                output=list(outputs),
            )
            for path in (native_dir / f"{model}.fmu", folder)
        ]
        for name in outputs:
            np.testing.assert_allclose(runs[1][name], runs[0][name], rtol=1e-13, atol=0, err_msg=f"{model}.{name}")


# --- the native loop in other FMI tools --------------------------------------------------------


def test_libcosim_runs_the_native_loop_from_export_ssp_like_our_jacobi_master(native_dir, tmp_path):
    """`orchestrator export-ssp --fmu-dir <native>` in OSP libcosim (a fresh interpreter, as in
    tests/test_ssp.py): our master's Jacobi samples on the same native FMUs, to 1e-12."""
    pytest.importorskip("libcosimpy")
    from test_ssp import _max_difference, _ours, _run_isolated

    from orchestrator.cli import main

    archive = tmp_path / "loop.ssp"
    assert main(["export-ssp", "--fmu-dir", str(native_dir), "--out", str(archive)]) == 0
    theirs = _run_isolated("libcosim", archive, 0.001, 5.0, tmp_path)
    ours = _ours(builtin_system("fl", native_dir), 0.001, 5.0, "jacobi")
    assert len(theirs["time_ns"]) == 5000 and np.ptp(theirs["plant.y"]) > 1.0
    difference = _max_difference(theirs, ours)
    assert max(difference.values()) < 1e-12, difference


def test_fmpy_runs_the_native_closed_loop_fmu_from_export_fmu(fmu_dir, native_dir, tmp_path):
    """`orchestrator export-fmu --fmu-dir <native>` in fmpy: the pythonfmu container's samples to
    1e-10 (tests/test_container.py pins that container to our master: an exact replay of its
    coupling, and first-order differences from both master modes)."""
    from test_container import COMPARED, _container_run

    from orchestrator.cli import main

    stop, runs = 5.0, {}
    for folder in (fmu_dir, native_dir):
        path = tmp_path / f"{folder.name}-ClosedLoop.fmu"
        assert main(["export-fmu", "--fmu-dir", str(folder), "--out", str(path)]) == 0
        runs[folder] = _container_run(path, stop=stop)
    for name in COMPARED:
        assert np.ptp(runs[fmu_dir][name]) > 1e-2, name
        assert np.max(np.abs(runs[native_dir][name] - runs[fmu_dir][name])) <= 1e-10, name


# --- the command ---------------------------------------------------------------------------------


def test_orchestrator_build_native_says_what_it_built(native_dir, tmp_path, capsys, monkeypatch):
    """One line names the platforms built; with no compiler at all, one line says what is
    missing and the status is 2."""
    import functools

    from orchestrator.cli import main

    monkeypatch.setattr(native_build, "build_all", functools.partial(native_build.build_all, names=("Signals",)))
    assert main(["build", "--native", "--out", str(tmp_path / "one")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"built {tmp_path / 'one' / 'Signals.fmu'}", "native FMUs for linux64, win64, darwin64"]
    assert (tmp_path / "one" / "Signals.fmu").read_bytes() == (native_dir / "Signals.fmu").read_bytes()

    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.setattr(toolchain, "zig_command", lambda: None)
    assert main(["build", "--native", "--out", str(tmp_path / "none")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and error.startswith("orchestrator build: error: cannot build native FMUs: ")
    assert (
        "linux64: no C compiler `cc` on PATH" in error and "win64: the Python package ziglang is not installed" in error
    )
    assert not (tmp_path / "none").exists()


def test_warming_zigs_runtimes_links_a_library_for_every_platform_zig_builds(native_dir):
    """fmus.toolchain.warm_runtime (.ci/run's background step on a new machine) links for win64
    and darwin64, the platforms zig builds, so that both runtimes are cached before the native
    build (after it, as here, they are cached already and this takes a second)."""
    assert toolchain.warm_runtime() == ("win64", "darwin64")


def test_a_tune_and_a_campaign_on_native_fmus_give_the_pythonfmu_results(fmu_dir, native_dir, tmp_path):
    """The same seeded tune and the same campaign on either folder: the same convergence and the
    same best J (to 1e-9 relative), the same table of runs."""
    import csv

    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.tune import Progress, TuneSettings, run_tune

    settings = TuneSettings(population=4, iterations=2, stop=5.0, step=0.02, output_interval=0.02, seed=3)
    tunes = [
        run_tune(
            settings,
            tmp_path / f"tune-{folder.name}",
            fmu_dir=folder,
            progress=Progress(settings, io.StringIO()),
            figures=False,
        )
        for folder in (fmu_dir, native_dir)
    ]
    python_tune, native_tune = tunes
    assert native_tune.fun == pytest.approx(python_tune.fun, rel=1e-9) and math.isfinite(python_tune.fun)
    assert native_tune.best == python_tune.best  # the same designs chosen
    campaign = CampaignSettings(runs=3, stop=3.0)
    tables = []
    for folder in (fmu_dir, native_dir):
        run_campaign(campaign, tmp_path / f"campaign-{folder.name}", fmu_dir=folder, stream=io.StringIO())
        with open(tmp_path / f"campaign-{folder.name}" / "runs.csv") as f:
            tables.append([{k: v for k, v in row.items() if k not in COST_METRICS} for row in csv.DictReader(f)])
    assert len(tables[0]) >= 3 and all(row["status"] == "ok" for row in tables[0])
    for python_row, native_row in zip(*tables, strict=True):
        for key, value in python_row.items():
            try:
                assert float(native_row[key]) == pytest.approx(float(value), rel=1e-9, abs=1e-12), key
            except ValueError:
                assert native_row[key] == value, key
