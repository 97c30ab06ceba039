"""The suite's FMUs run in a plain C host, given the environment from orchestrator.interop.host_env.

tests/c_host/fmi2_host.c is a minimal FMI 2.0 co-simulation importer (dlopen, fmi2Instantiate,
start values in initialization mode, fixed steps, fmi2GetReal, a CSV line per step). It is
compiled with the system gcc, run in a subprocess on each extracted FMU with non-default start
values of all four types, and its trajectory compared sample by sample with fmpy.simulate_fmu:
both run the same binary and the same Python slave, so they agree to the last bit.

Without the environment the host fails as pythonfmu issue 202 reports: dlopen cannot resolve
_Py_NoneStruct. With a wrong PYTHONHOME the embedded interpreter dies at start.
"""

import io
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from fmus.components.problem import NOMINAL
from orchestrator.cosim.errors import RunError
from orchestrator.interop.host_env import host_environment, shared_libpython, shell_exports

HOST_SOURCE = Path(__file__).parent / "c_host" / "fmi2_host.c"
STOP, STEP = 2.0, 0.001
N_STEPS = round(STOP / STEP)
TYPE_LETTER = {"Real": "r", "Integer": "i", "Boolean": "b", "String": "s", "Float64": "r", "Int32": "i"}

# model -> (start values of inputs and parameters, Real outputs to compare); the values of
# tests/test_libcosim.py's CASES, and seeded sensor noise on the plant. Integer and String
# values change the outputs; anti_windup (the only Boolean) cannot with constant inputs.
CASES = {
    "CSTRPlant": (
        {"u": 9.0, "d": 0.3, "Da": 0.075, "x1_0": 0.1, "x2_0": 0.5, "nsub": 3, "noise_std": 0.01, "noise_seed": 7},
        ("y", "x1", "x2"),
    ),
    "HighGainObserver": (
        {"y": 4.0, "u": 9.0, "epsilon": 0.2, "scaling": "khalil", "xhat2_0": 1.0, "nsub": 2},
        ("xhat1", "xhat2"),
    ),
    "FLController": (
        {"xhat1": 0.6, "xhat2": 3.9, "yr": 4.0, "dyr": 0.1, "k_e": 12.0, "u_max": 50.0, "sigmahat": 0.7},
        ("u",),
    ),
    "Signals": (
        {"yr_amplitude": 0.7, "yr_omega": 1.5, "yr_steps": "1.0005:4.5", "d_amplitude": 0.2},
        ("yr", "dyr", "d"),
    ),
    "PIDController": ({"y": 3.8, "yr": 4.0, "Ki": 25.0, "u_max": 6.0, "anti_windup": False}, ("u",)),
    "ExtendedHighGainObserver": (
        {"y": 4.0, "u": 9.0, "epsilon": 0.2, "scaling": "khalil", "L3": 2.0e4, "xhat2_0": 1.0, "sigmahat_0": 0.5},
        ("xhat1", "xhat2", "sigmahat"),
    ),
}


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    """The C host, compiled against the FMI 2.0 headers that fmpy ships."""
    import fmpy

    gcc = shutil.which("gcc")
    if gcc is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but no gcc on PATH: CI must compile and run the C host")
        pytest.skip("no gcc on PATH: cannot compile the C host (CI=true turns this into a failure)")
    headers = Path(fmpy.__file__).parent / "c-code"
    assert (headers / "fmi2FunctionTypes.h").is_file(), f"no FMI 2.0 headers in {headers}"
    exe = tmp_path_factory.mktemp("c_host") / "fmi2_host"
    proc = subprocess.run(
        [
            gcc,
            "-std=c99",
            "-D_DEFAULT_SOURCE",
            "-O2",
            "-Wall",
            "-Wextra",
            f"-I{headers}",
            str(HOST_SOURCE),
            "-o",
            str(exe),
            "-ldl",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, f"gcc failed:\n{proc.stderr}"
    return exe


@pytest.fixture(scope="module")
def extracted(fmu_dir, tmp_path_factory):
    """model -> the FMU extracted to a folder of its own, with a space in its name (the host
    must pass the resources path as pythonfmu reads it, see fmi2_host.c)."""
    root = tmp_path_factory.mktemp("extracted")
    folders = {}
    for model in CASES:
        folders[model] = root / f"{model} fmu"
        with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as fmu:
            fmu.extractall(folders[model])
    return folders


def host_command(host, folder, start_values, outputs, n_steps=N_STEPS, step=STEP):
    """The C host's command line for the extracted FMU in `folder`."""
    md = read_model_description(str(folder / "modelDescription.xml"), validate=False)
    variables = {v.name: v for v in md.modelVariables}
    settings = []
    for name, value in start_values.items():
        v = variables[name]
        text = (
            repr(float(value)) if TYPE_LETTER[v.type] == "r" else str(int(value)) if v.type == "Boolean" else str(value)
        )
        settings.append(f"{TYPE_LETTER[v.type]}{v.valueReference}={text}")  # repr: exact round trip
    vrs = ",".join(str(variables[name].valueReference) for name in outputs)
    return [str(host), str(folder), md.coSimulation.modelIdentifier, md.guid, repr(step), str(n_steps), vrs, *settings]


def run_host(command, env):
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)


def with_host_environment(**overrides):
    """os.environ with orchestrator.host_env's variables (and `overrides`) set."""
    return {**os.environ, **overrides, **host_environment()}


def without_host_environment():
    return {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}


# --- the FMUs in the C host ----------------------------------------------------------------


@pytest.mark.parametrize("model", CASES)
def test_c_host_matches_fmpy(host, extracted, fmu_dir, model):
    """Same FMU, same start values, same communication points: the same numbers as fmpy."""
    start_values, outputs = CASES[model]
    proc = run_host(host_command(host, extracted[model], start_values, outputs), with_host_environment())
    assert proc.returncode == 0, f"C host failed on {model}:\n{proc.stderr[-3000:]}"
    assert "[fmi2Error]" not in proc.stderr and "[fmi2Fatal]" not in proc.stderr, proc.stderr[-3000:]
    c = np.loadtxt(io.StringIO(proc.stdout), delimiter=",", ndmin=2)
    assert c.shape == (N_STEPS + 1, 1 + len(outputs))

    reference = simulate_fmu(
        str(fmu_dir / f"{model}.fmu"),
        start_time=0.0,
        stop_time=STOP,
        step_size=STEP,
        output_interval=STEP,
        start_values=start_values,
        output=list(outputs),
    )
    np.testing.assert_array_equal(c[:, 0], reference["time"], err_msg=f"{model}: other sample times")
    assert c[-1, 0] == pytest.approx(STOP, abs=1e-12)
    for column, name in enumerate(outputs, start=1):
        values = c[:, column]
        assert np.all(np.isfinite(values)), f"{model}.{name}"
        np.testing.assert_array_equal(values, reference[name], err_msg=f"{model}.{name}")  # same binary: exact
        if model != "FLController":  # the others move: the comparison is not of constants
            assert np.ptp(values) > 1e-2, f"{model}.{name} does not move: the comparison proves nothing"


def test_c_host_flcontroller_output_is_the_control_law(host, extracted):
    """The FL controller is algebraic: with constant inputs its u is the law at the start values
    the host set (inputs and k_e, u_max), not at the defaults."""
    from fmus.components import equations as eq

    start_values, outputs = CASES["FLController"]
    proc = run_host(
        host_command(host, extracted["FLController"], start_values, outputs, n_steps=10), with_host_environment()
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    u = np.loadtxt(io.StringIO(proc.stdout), delimiter=",", ndmin=2)[:, 1]
    s = {**NOMINAL, "u_min": -1.0e6, **start_values}
    expected = eq.fl_control(
        *(s[k] for k in ("xhat1", "xhat2", "yr", "dyr", "Da", "b", "gamma", "k_e", "u_min", "u_max", "sigmahat"))
    )
    assert abs(expected) > 1.0 and np.all(u == expected)


def test_c_host_plant_trajectory_is_plausible(host, extracted):
    """The plant in the C host moves from its start values the way the CSTR does: heated by u = 9
    from x2_0 = 0.5, the temperature rises and stays bounded, the concentration stays in [0, 1]."""
    start_values, outputs = CASES["CSTRPlant"]
    start_values = {**start_values, "noise_std": 0.0}
    proc = run_host(host_command(host, extracted["CSTRPlant"], start_values, outputs), with_host_environment())
    assert proc.returncode == 0, proc.stderr[-3000:]
    t, y, x1, x2 = np.loadtxt(io.StringIO(proc.stdout), delimiter=",", ndmin=2).T
    assert (x1[0], x2[0]) == (0.1, 0.5) and np.array_equal(y, x2)  # no noise: y is x2
    assert 1.0 < x2[-1] < 20.0 and x2[-1] > x2[0] + 0.5
    assert np.all((x1 >= 0.0) & (x1 <= 1.0)) and np.ptp(x1) > 1e-3


@pytest.mark.parametrize("quiet", [True, False])
def test_c_host_sees_fmi2error_and_the_reason_when_initialization_is_refused(host, extracted, quiet):
    """An invalid parameter: fmi2ExitInitializationMode returns fmi2Error and the reason reaches
    the host's logger at Error level with the instance name, with debug logging off (-q) or on;
    the host stops before its first sample."""
    command = host_command(host, extracted["CSTRPlant"], {"gamma": -1.0}, ("y",), n_steps=10)
    proc = run_host([command[0], *(["-q"] if quiet else []), *command[1:]], with_host_environment())
    assert proc.returncode == 1, proc.stderr[-3000:]
    reason = (
        "[fmi2Error] CSTRPlant (logStatusError): CSTRPlant 'CSTRPlant': parameter gamma = -1.0 is outside its "
        "range [0, inf)"
    )
    assert proc.stderr.splitlines() == [reason, "fmi2_host: fmi2ExitInitializationMode failed at t = 0 with fmi2Error"]
    assert proc.stdout == ""


# --- why the environment is needed -----------------------------------------------------------


def test_without_the_environment_dlopen_fails_on_a_python_symbol(host, extracted):
    """pythonfmu issue 202: pythonfmu's library is not linked against libpython. The shim in
    front of it loads it in fmi2Instantiate and logs why it cannot, through the host's logger."""
    proc = run_host(host_command(host, extracted["CSTRPlant"], {}, ("y",), n_steps=1), without_host_environment())
    assert proc.returncode == 1 and proc.stdout == ""
    assert re.search(
        r"\[fmi2Error\] CSTRPlant \(logStatusError\): cannot load pythonfmu's library: "
        r".*/binaries/linux64/pythonfmu-export\.so: undefined symbol: _?Py\w+",
        proc.stderr,
    ), proc.stderr
    assert "fmi2_host: fmi2Instantiate failed" in proc.stderr
    assert "_Py_NoneStruct" in proc.stderr  # the symbol issue 202 reports; the first data relocation


def test_a_wrong_pythonhome_kills_the_embedded_interpreter(host, extracted, tmp_path):
    """The embedded interpreter takes its standard library from PYTHONHOME: a stale one is fatal,
    and host_environment() overrides it."""
    command = host_command(host, extracted["CSTRPlant"], {}, ("y",), n_steps=1)
    stale = {**without_host_environment(), "LD_PRELOAD": host_environment()["LD_PRELOAD"], "PYTHONHOME": str(tmp_path)}
    proc = run_host(command, stale)
    assert proc.returncode != 0 and "No module named 'encodings'" in proc.stderr, proc.stderr[-3000:]
    proc = run_host(command, with_host_environment(PYTHONHOME=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_the_shell_recipe_runs_the_host(host, extracted):
    """eval "$(exports)" in a POSIX shell, then the host: what the README tells a user to do."""
    command = host_command(host, extracted["Signals"], {"yr_amplitude": 0.7}, ("yr",), n_steps=100)
    proc = subprocess.run(
        ["sh", "-c", 'eval "$EXPORTS" && exec "$@"', "sh", *command],
        env={**without_host_environment(), "EXPORTS": shell_exports(host_environment())},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(proc.stdout.splitlines()) == 101


def test_orchestrator_host_env_runs_the_host(host, extracted):
    """`orchestrator host-env -- HOST ARGS` runs the host with the environment set, from an
    environment that lacks it; without a command it prints the exports."""
    orchestrator = Path(sys.executable).parent / "orchestrator"
    if not orchestrator.is_file():
        pytest.skip(f"no console script beside {sys.executable} (the project is not installed)")
    command = host_command(host, extracted["Signals"], {"yr_amplitude": 0.7}, ("yr",), n_steps=100)
    proc = run_host([str(orchestrator), "host-env", "--", *command], without_host_environment())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(proc.stdout.splitlines()) == 101
    printed = run_host([str(orchestrator), "host-env"], without_host_environment())
    assert printed.returncode == 0 and printed.stdout == shell_exports(host_environment({}))
    missing = run_host([str(orchestrator), "host-env", "--", "no-such-host"], without_host_environment())
    assert missing.returncode == 2 and "cannot run 'no-such-host'" in missing.stderr


# --- orchestrator.interop.host_env--------------------------------------------------------------


def test_ld_preload_is_this_interpreters_libpython():
    library = Path(host_environment()["LD_PRELOAD"].split()[0])
    assert library.is_absolute() and library.is_file()
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert re.fullmatch(rf"libpython{re.escape(version)}\.so(\.[0-9.]+)?", library.name), library.name
    if shutil.which("readelf"):
        dynamic = subprocess.run(["readelf", "-d", str(library)], capture_output=True, text=True, check=True).stdout
        assert f"Library soname: [{sysconfig.get_config_var('INSTSONAME')}]" in dynamic
    # this process runs on a shared libpython: it must be the very file mapped here, not
    # another build of the same version (Debian's beside pyenv's)
    mapped = {
        line.split(None, 5)[5]
        for line in Path("/proc/self/maps").read_text().splitlines()
        if len(line.split(None, 5)) == 6 and "/libpython" in line
    }
    assert mapped, "this interpreter has no libpython mapped"
    assert any(os.path.samefile(path, library) for path in mapped), (library, mapped)


def test_pythonhome_holds_this_interpreters_standard_library():
    home = Path(host_environment()["PYTHONHOME"].split(":")[0])
    stdlib = home / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    assert (stdlib / "os.py").is_file() and (stdlib / "encodings" / "__init__.py").is_file()
    assert os.path.samefile(stdlib / "os.py", os.__file__)


def test_ld_preload_merges_with_the_existing_one_and_is_idempotent():
    library = str(shared_libpython())
    env = host_environment(
        {"LD_PRELOAD": "/opt/libfaketime.so:/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0 /x/liby.so"}
    )
    assert env["LD_PRELOAD"] == f"{library} /opt/libfaketime.so /x/liby.so"  # no second libpython
    assert host_environment(env) == env
    assert host_environment({})["LD_PRELOAD"] == library


def test_no_shared_libpython_is_a_config_error(monkeypatch, tmp_path):
    static = {
        "LIBDIR": str(tmp_path),
        "INSTSONAME": "libpython3.11.a",
        "LDLIBRARY": "libpython3.11.a",
        "Py_ENABLE_SHARED": 0,
        "MULTIARCH": "",
        "LIBPL": str(tmp_path),
    }
    monkeypatch.setattr(sysconfig, "get_config_var", static.get)
    with pytest.raises(RunError, match="no shared libpython") as error:
        host_environment({})
    assert "--enable-shared" in str(error.value) and "\n" not in str(error.value)


def test_shell_exports_survive_the_shell():
    variables = {"LD_PRELOAD": "/a/lib python.so /b/it's.so", "PYTHONHOME": "/opt/py $HOME"}
    text = shell_exports(variables)
    assert text.splitlines()[0].startswith("export LD_PRELOAD=")
    out = subprocess.run(
        ["sh", "-c", 'eval "$0"; printf "%s\\n" "$LD_PRELOAD" "$PYTHONHOME"', text],
        capture_output=True,
        text=True,
        check=True,
        env={"PATH": os.environ["PATH"]},
    ).stdout
    assert out.splitlines() == list(variables.values())
