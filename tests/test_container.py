"""The whole loop as one FMU (orchestrator.interop.container): its interface, its coupling, its
agreement with the master, its parameters from the outside, and the same FMU in libcosim.

What the container computes is established three ways:
- exactly: a replay of fmpy's container algorithm (lib.rs: exitInitializationMode copies the
  connections, then leaves initialization; doFixedStep steps every nested FMU, then copies
  every connection in container.json's order), written here in Python on the container's own
  container.json and nested FMUs, gives the container's samples bit for bit;
- against the master: neither of its modes is that coupling (see orchestrator/interop/container.py),
  so the differences are first order in the step: measured at h and h/2 they halve;
- against libcosim: the same container FMU in OSP libcosim gives fmpy's samples.

Run as a script, the file does one libcosim run of a container in a fresh interpreter, like
tests/test_libcosim.py (whose runner it reuses), and for the same reasons.
"""

import ctypes
import json
import os
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmus.compat import raw_functions

STOP = 20.0
STEP = 0.001
INTERVAL = 0.01
ROOT = Path(__file__).resolve().parents[1]
# A tuned-looking design (all four gains off Table 2) and a reference step at 8 s that sits
# between the samples of both step sizes compared.
TUNED = {
    "observer.epsilon": 0.3,
    "observer.L1": 8.0,
    "observer.L2": 150.0,
    "controller.k_e": 6.0,
    "signals.yr_steps": "8.0003:4.4",
}
OUTSIDE = {"plant.Da": 0.08, "controller.k_e": 8.0, "observer.epsilon": 0.2}
COMPARED = {
    "y": "plant.y",
    "u": "controller.u",
    "yr": "signals.yr",
    "xhat1": "observer.xhat1",
    "xhat2": "observer.xhat2",
}
# Container vs master at h = 0.001 over the 20 s, max abs difference; the bounds are about twice
# the larger of the two designs compared (TUNED, and TUNED with OUTSIDE), measured
#   gauss-seidel  y 4.7e-3 / 7.4e-3, u 1.1e-2 / 3.1e-2, xhat1 1.2e-3 / 1.6e-3, xhat2 2.2e-2 / 2.9e-2
#   jacobi        y 4.8e-3 / 7.4e-3, u 9.5e-2 / 1.8e-1, xhat1 4.4e-4 / 6.5e-4, xhat2 4.8e-3 / 7.4e-3
# and yr exactly 0 (a function of time). Each coupling is a zero-order hold, first order in h;
# the largest differences are in the first 0.2 s, where the loop moves fastest (u from about 33
# down). The master's Gauss-Seidel computes u like the container (from this point's estimates)
# but steps plant and observer on the newer signals and y; its Jacobi steps them on the same
# point's values like the container, but with the u of the point before (its larger u column).
BOUND = {
    "gauss-seidel": {"y": 0.015, "u": 0.06, "yr": 0.0, "xhat1": 0.003, "xhat2": 0.06},
    "jacobi": {"y": 0.015, "u": 0.35, "yr": 0.0, "xhat1": 0.0015, "xhat2": 0.015},
}
LIBCOSIM_STOP = 5.0  # libcosim calls the FMUs from a worker thread: pythonfmu is 6x slower there


def _container_run(path, start_values=None, stop=STOP, interval=INTERVAL, output=tuple(COMPARED)):
    import fmpy

    result = fmpy.simulate_fmu(
        str(path),
        start_time=0.0,
        stop_time=stop,
        output_interval=interval,
        start_values=dict(start_values or {}),
        output=list(output),
    )
    return {name: np.asarray(result[name]) for name in ("time", *output)}


def _master_run(system, parameters, step, algorithm, stop=STOP):
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.cosim.system import Experiment

    with CoSimulation(system) as cosim:
        result = cosim.run(parameters, Experiment(0.0, stop, step, INTERVAL, algorithm))
    assert result.ok, result.describe()
    return result


def _differences(container, master):
    """Max abs difference per output, sample by sample."""
    assert np.array_equal(container["time"], master["time"])
    return {name: float(np.max(np.abs(container[name] - master[column]))) for name, column in COMPARED.items()}


def replay_container(path, start_values, stop, tmp_path):
    """fmpy's container FMU algorithm, re-done in Python with fmpy's FMU2Slave on the nested
    FMUs and the container.json inside the container FMU `path`; the samples every INTERVAL."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    unzipped = Path(extract(str(path), unzipdir=str(tmp_path / "replay")))
    config = json.loads((unzipped / "resources" / "container.json").read_text())
    variables = {v.name: v.valueReference for v in read_model_description(str(path)).modelVariables}
    fmus = []
    for c in config["components"]:
        fmu = FMU2Slave(
            guid=c["instantiationToken"],
            unzipDirectory=str(unzipped / "resources" / c["path"]),
            modelIdentifier=c["modelIdentifier"],
            instanceName=c["name"],
        )
        fmu.instantiate()
        fmus.append(fmu)
    setter = {"Float64": "setReal", "Int32": "setInteger", "Boolean": "setBoolean", "String": "setString"}
    parse = {"Float64": float, "Int32": int, "Boolean": lambda text: text == "true", "String": str}
    # The container's start values (set at instantiation), then the caller's, through the mappings.
    values = {
        vr: parse[v["variableType"]](v["start"][0]) for vr, v in enumerate(config["variables"], start=1) if "start" in v
    }
    values.update({variables[name]: value for name, value in start_values.items()})
    for vr, value in values.items():
        variable = config["variables"][vr - 1]
        for component, reference in variable["mappings"]:
            getattr(fmus[component], setter[variable["variableType"]])([reference], [value])
    for fmu in fmus:
        fmu.setupExperiment(startTime=0.0, stopTime=stop)
        fmu.enterInitializationMode()

    value = ctypes.c_double()
    copies = []
    for c in config["connections"]:
        assert c["variableType"] == "Float64" and c["size"] == 1
        src, dst = fmus[c["srcComponent"]], fmus[c["dstComponent"]]
        copies.append(
            (
                raw_functions(src)["fmi2GetReal"],
                src.component,
                (ctypes.c_uint * 1)(*c["srcValueReferences"]),
                raw_functions(dst)["fmi2SetReal"],
                dst.component,
                (ctypes.c_uint * 1)(*c["dstValueReferences"]),
            )
        )

    def update_connections():
        for get, src, out, set_, dst, into in copies:
            assert get(src, out, 1, ctypes.byref(value)) == 0 and set_(dst, into, 1, ctypes.byref(value)) == 0

    update_connections()  # exitInitializationMode: the copy first, then every nested FMU leaves
    for fmu in fmus:
        fmu.exitInitializationMode()
    outputs = [(fmus[m[0]], m[1]) for m in (config["variables"][variables[n] - 1]["mappings"][0] for n in COMPARED)]

    def sample(t):
        return [t] + [fmu.getReal([reference])[0] for fmu, reference in outputs]

    h, every = config["fixedStepSize"], round(INTERVAL / config["fixedStepSize"])
    steps = [(raw_functions(fmu)["fmi2DoStep"], fmu.component) for fmu in fmus]
    rows = [sample(0.0)]
    for k in range(round(stop / h)):
        for do_step, instance in steps:  # doFixedStep: every FMU steps, then the copies
            assert do_step(instance, k * h, h, 1) == 0
        update_connections()
        if (k + 1) % every == 0:
            rows.append(sample((k + 1) * h))
    for fmu in fmus:
        fmu.terminate()
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(("time", *COMPARED))}


# --- fixtures: exported once, run once ------------------------------------------------------


@pytest.fixture(scope="module")
def fl_system(fmu_dir):
    from orchestrator.systems import builtin_system

    return builtin_system("fl", fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def exported(fl_system, tmp_path_factory):
    """step -> the FL loop with the TUNED values exported at that fixed step."""
    from orchestrator.interop.container import export_closed_loop_fmu

    out, cache = tmp_path_factory.mktemp("container"), {}

    def get(step):
        if step not in cache:
            system = replace(fl_system, experiment=replace(fl_system.experiment, step=step))
            cache[step] = export_closed_loop_fmu(system, out / f"ClosedLoop-{step}.fmu", TUNED)
        return cache[step]

    return get


@pytest.fixture(scope="module")
def runs(exported):
    """(step, outside start values) -> fmpy's run of the container, each done once."""
    cache = {}

    def get(step=STEP, start_values=(), stop=STOP):
        key = (step, tuple(sorted(dict(start_values).items())), stop)
        if key not in cache:
            cache[key] = _container_run(exported(step), dict(start_values), stop=stop)
        return cache[key]

    return get


# --- the tests ------------------------------------------------------------------------------


def test_model_description_promises_the_loop_interface(exported, fl_system):
    from fmpy import read_model_description
    from fmpy.util import fmu_info
    from fmpy.validation import validate_fmu

    path = exported(STEP)
    assert validate_fmu(str(path)) == []  # schema, names (structured), ModelStructure, start values, units
    assert "Platforms          linux64, win64" in fmu_info(str(path))  # what `fmpy info` prints
    md = read_model_description(str(path))
    variables = {v.name: v for v in md.modelVariables}
    assert len(variables) == len(md.modelVariables), "duplicate variable names"
    assert md.variableNamingConvention == "structured" and md.coSimulation.modelIdentifier == "container_fmu"
    assert (
        float(md.defaultExperiment.startTime),
        float(md.defaultExperiment.stopTime),
        float(md.defaultExperiment.stepSize),
    ) == (0.0, 20.0, STEP)
    for name in ("y", "u", "yr", "xhat1", "xhat2", "x1", "x2", "d"):
        assert (variables[name].causality, variables[name].variability, variables[name].type) == (
            "output",
            "continuous",
            "Real",
        ), name
    assert {u.variable.name for u in md.outputs} == {"y", "u", "yr", "xhat1", "xhat2", "x1", "x2", "d"}
    # The outputs come from the loop's roles, in the order and words they had before they did.
    assert [(v.name, v.description) for v in md.modelVariables if v.causality == "output"] == [
        ("y", "measured plant output (plant.y)"),
        ("u", "control input (controller.u)"),
        ("yr", "reference (signals.yr)"),
        ("xhat1", "observer estimate of x1 (observer.xhat1)"),
        ("xhat2", "observer estimate of x2 (observer.xhat2)"),
        ("x1", "plant concentration, the true state (plant.x1)"),
        ("x2", "plant temperature, the true state (plant.x2)"),
        ("d", "disturbance (signals.d)"),
    ]
    # Every parameter of every component, under its master name; start = system + TUNED values.
    inner = {
        (name, v.name): v
        for name, fmu in fl_system.components.items()
        for v in read_model_description(str(fmu)).modelVariables
        if v.causality == "parameter"
    }
    assert {n for n, v in variables.items() if v.causality == "parameter"} == {f"{c}.{p}" for c, p in inner}
    for (component, parameter), v in inner.items():
        container = variables[f"{component}.{parameter}"]
        assert (container.type, container.variability) == (v.type, v.variability)
        expected = TUNED.get(f"{component}.{parameter}", v.start)
        assert container.start == (repr(expected) if isinstance(expected, float) else str(expected))
    assert variables["observer.epsilon"].start == "0.3" and variables["controller.k_e"].start == "6.0"
    assert variables["plant.Da"].start == "0.07" and variables["plant.x2_0"].variability == "fixed"
    # Every input is connected but the FL controller's sigmahat, which the paper loop leaves at 0
    # (the extended observer's loop connects it): the container's one input.
    assert [(v.name, v.start) for v in md.modelVariables if v.causality == "input"] == [("controller.sigmahat", "0.0")]

    with zipfile.ZipFile(path) as archive:
        config = json.loads(archive.read("resources/container.json"))
    assert {c["variableType"] for c in config["connections"]} == {"Float64"}
    assert config["fixedStepSize"] == STEP and config["parallelDoStep"] is False
    assert [c["name"] for c in config["components"]] == ["signals", "controller", "plant", "observer"]
    # The controller's inputs are copied before its output, so u is this point's u(xhat, yr).
    order = [
        (config["components"][c["srcComponent"]]["name"], config["components"][c["dstComponent"]]["name"])
        for c in config["connections"]
    ]
    assert max(i for i, (_, dst) in enumerate(order) if dst == "controller") < min(
        i for i, (src, _) in enumerate(order) if src == "controller"
    )


def test_export_is_deterministic_and_orders_feedthrough_connections(fl_system, tmp_path):
    from orchestrator.interop.container import export_closed_loop_fmu, order_connections

    first = export_closed_loop_fmu(fl_system, tmp_path / "a.fmu", TUNED)
    second = export_closed_loop_fmu(fl_system, tmp_path / "b.fmu", TUNED)
    assert first.read_bytes() == second.read_bytes()
    reversed_loop = list(reversed(fl_system.connections))  # controller.u first: must move behind its inputs
    feedthrough = {"controller": {"u": ["xhat1", "xhat2", "yr", "dyr"]}}
    ordered = [str(c) for c in order_connections(reversed_loop, feedthrough)]
    assert ordered.index("controller.u -> plant.u") > max(
        ordered.index(f"{s} -> controller.{i}")
        for s, i in [
            ("signals.yr", "yr"),
            ("signals.dyr", "dyr"),
            ("observer.xhat1", "xhat1"),
            ("observer.xhat2", "xhat2"),
        ]
    )


def test_container_is_exactly_the_documented_coupling(exported, runs, tmp_path):
    """A Python replay of the container algorithm on its own container.json gives its samples
    bit for bit: the coupling is the one orchestrator/interop/container.py describes."""
    container = runs(STEP)
    replay = replay_container(exported(STEP), {}, STOP, tmp_path)
    for name in ("time", *COMPARED):
        assert np.array_equal(container[name], replay[name]), name


def test_connection_order_decides_when_the_controller_is_evaluated(exported, runs, tmp_path):
    """The same container with controller.u copied before the controller's inputs: the binary
    follows container.json's order (the replay of that order matches it bit for bit), and u
    then reaches plant and observer one step late, so the loop differs."""
    from fmus.archive import write_zip

    with zipfile.ZipFile(exported(STEP)) as archive:
        entries = {info.filename: archive.read(info) for info in archive.infolist() if not info.is_dir()}
    config = json.loads(entries["resources/container.json"])
    controller = [c["name"] for c in config["components"]].index("controller")
    config["connections"].sort(key=lambda c: c["srcComponent"] != controller)  # u first
    entries["resources/container.json"] = json.dumps(config).encode()
    late_u = write_zip(tmp_path / "LateU.fmu", entries)
    stop = 2.0
    container = _container_run(late_u, stop=stop)
    replay = replay_container(late_u, {}, stop, tmp_path)
    for name in ("time", *COMPARED):
        assert np.array_equal(container[name], replay[name]), name
    ordered = runs(STEP)
    assert np.max(np.abs(container["y"] - ordered["y"][: len(container["y"])])) > 1e-3


def test_container_agrees_with_the_master_to_first_order_in_the_step(exported, runs, fl_system):
    """Against the master's Gauss-Seidel and Jacobi: within BOUND at h, and halved at h/2."""
    half = STEP / 2
    for algorithm in ("gauss-seidel", "jacobi"):
        coarse = _differences(runs(STEP), _master_run(fl_system, TUNED, STEP, algorithm))
        fine = _differences(
            runs(half),
            _master_run(
                replace(fl_system, experiment=replace(fl_system.experiment, step=half)), TUNED, half, algorithm
            ),
        )
        for name in COMPARED:
            assert coarse[name] <= BOUND[algorithm][name], (algorithm, name, coarse[name])
            if name == "yr":  # a function of time alone: the same samples
                assert coarse[name] == fine[name] == 0.0
            else:
                assert 1.8 < coarse[name] / fine[name] < 2.2, (algorithm, name, coarse[name], fine[name])
    # The loop really tracks (the comparison is of a working loop) and the step matters.
    result = runs(STEP)
    late = result["time"] >= 2.0
    assert np.max(np.abs(result["y"] - result["yr"])[late]) < 0.5
    assert np.ptp(result["yr"][result["time"] >= 7.0]) > 0.9


def test_parameters_set_from_outside_reach_the_inner_fmus(exported, runs, fl_system):
    """start_values on the container's parameters act like the master's parameters."""
    outside = runs(STEP, OUTSIDE)
    master = _master_run(fl_system, {**TUNED, **OUTSIDE}, STEP, "gauss-seidel")
    differences = _differences(outside, master)
    for name in COMPARED:
        assert differences[name] <= BOUND["gauss-seidel"][name], (name, differences[name])
    # ... and they change the trajectory by far more than the coupling difference.
    default = runs(STEP)
    for name in ("y", "u", "xhat2"):
        assert np.max(np.abs(outside[name] - default[name])) > 10 * differences[name], name
    # Read back through the container: the inner FMUs hold the values set from outside.
    read_back = _container_run(
        exported(STEP), OUTSIDE, stop=0.02, output=("plant.Da", "controller.k_e", "observer.epsilon", "observer.L2")
    )
    assert [read_back[n][-1] for n in ("plant.Da", "controller.k_e", "observer.epsilon", "observer.L2")] == [
        0.08,
        8.0,
        0.2,
        150.0,
    ]


def test_libcosim_runs_the_container_like_fmpy(exported, runs, tmp_path):
    """The same container FMU in libcosim (1 ms steps, every sample) and in fmpy (10 ms
    communication steps: the container steps 1 ms inside) agree to the last bit."""
    start_values = {**OUTSIDE, "signals.yr_steps": "3.0003:4.2"}
    out = tmp_path / "libcosim.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(
        [sys.executable, __file__, str(exported(STEP)), json.dumps(start_values), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )
    assert proc.returncode == 0, f"libcosim run failed:\n{proc.stderr[-3000:]}"
    cosim = json.loads(out.read_text())
    assert cosim["start_values"] == start_values, "libcosim did not apply the start values"
    reference = runs(STEP, start_values, stop=LIBCOSIM_STOP)
    every = round(INTERVAL / STEP)
    assert cosim["time_ns"][::every] == [round(t * 1e9) for t in reference["time"]]
    for name in COMPARED:
        values = np.array(cosim[name][::every])
        assert np.all(np.isfinite(values))
        np.testing.assert_allclose(values, reference[name], rtol=1e-12, atol=1e-12, err_msg=name)
    assert np.max(np.abs(np.array(cosim["y"][::every]) - runs(STEP)["y"][: len(reference["y"])])) > 0.05


def test_pid_loop_exports_with_its_gains(fmu_dir, tmp_path):
    from fmpy import read_model_description

    from orchestrator.interop.container import export_closed_loop_fmu
    from orchestrator.systems import builtin_system

    system = builtin_system("pid", fmu_dir=fmu_dir)
    gains = {"controller.Kp": 6.0, "controller.Ki": 15.0, "controller.anti_windup": False}
    path = export_closed_loop_fmu(system, tmp_path / "PID.fmu", gains)
    variables = {v.name: v for v in read_model_description(str(path)).modelVariables}
    assert (variables["controller.Kp"].start, variables["controller.anti_windup"].start) == ("6.0", "false")
    assert variables["controller.anti_windup"].type == "Boolean"
    stop = 5.0
    container = _container_run(path, stop=stop)
    master = _master_run(system, gains, STEP, "gauss-seidel", stop=stop)
    differences = _differences(container, master)  # measured: y 3.0e-3, u 0.13, xhat2 2.3e-2
    assert differences["y"] < 0.006 and differences["u"] < 0.25 and differences["xhat2"] < 0.05, differences
    assert differences["yr"] == 0.0
    assert np.max(np.abs(container["y"] - container["yr"])[container["time"] >= 4.0]) < 0.2
    # With a D term from the outside: the PID starts its derivative filter on the initial error
    # (the initialization copy gives it yr and y), so u(0) = Kp * (yr - y), no derivative kick.
    kicked = _container_run(path, {"controller.Kd": 0.05, "controller.Tf": 0.01}, stop=0.05)
    assert kicked["u"][0] == pytest.approx(6.0 * (kicked["yr"][0] - kicked["y"][0]), rel=1e-12)
    assert kicked["u"][1] != container["u"][1]


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda s: {"parameters": {"observer.epsilonn": 0.3}}, ["observer", "epsilonn"]),
        (lambda s: {"parameters": {"estimator.epsilon": 0.3}}, ["estimator"]),
        (lambda s: {"parameters": {"plant.y": 1.0}}, ["plant.y", "output"]),
        (lambda s: {"parameters": {"observer.epsilon": "small"}}, ["observer.epsilon", "number"]),
        (lambda s: {"outputs": {"T": "plant.temperature"}}, ["T", "plant.temperature"]),
        (
            lambda s: {"system": replace(s, components={**s.components, "plant": Path("/nowhere/CSTRPlant.fmu")})},
            ["plant", "/nowhere/CSTRPlant.fmu"],
        ),
        (lambda s: {"out": "ClosedLoop.zip"}, ["ClosedLoop.zip", ".fmu"]),
    ],
)
def test_bad_input_is_a_config_error_naming_it(fl_system, tmp_path, change, words):
    from orchestrator.cosim.errors import ConfigError
    from orchestrator.interop.container import export_closed_loop_fmu

    arguments = {"system": fl_system, "out": tmp_path / "ClosedLoop.fmu", **change(fl_system)}
    arguments["out"] = tmp_path / arguments["out"]
    with pytest.raises(ConfigError) as error:
        export_closed_loop_fmu(**arguments)
    for word in words:
        assert word in str(error.value)
    assert "\n" not in str(error.value)
    assert not list(tmp_path.iterdir()), "nothing is written for bad input"


def test_a_system_read_from_an_ssp_exports_the_same_interface(fl_system, exported, tmp_path):
    """`--config loop.ssp` systems (FMUs extracted from the archive) export like the built-in one."""
    from fmpy import read_model_description

    from orchestrator.cosim.errors import ConfigError
    from orchestrator.cosim.ssp import load_ssp
    from orchestrator.interop.container import export_closed_loop_fmu
    from orchestrator.interop.ssp_export import export_ssp

    system = load_ssp(export_ssp(fl_system, tmp_path / "loop.ssp", TUNED))
    with pytest.raises(ConfigError, match="no roles"):  # an archive carries none
        export_closed_loop_fmu(system, tmp_path / "FromSSP.fmu")
    system = replace(system, roles=fl_system.roles)  # as `export-fmu --config loop.ssp` gives them
    path = export_closed_loop_fmu(system, tmp_path / "FromSSP.fmu")

    def interface(fmu):
        return [(v.name, v.causality, v.type, v.start) for v in read_model_description(str(fmu)).modelVariables]

    assert interface(path) == interface(exported(STEP))


if __name__ == "__main__":  # one libcosim run: test_container.py CONTAINER_FMU START_VALUES_JSON OUT_JSON
    from test_libcosim import _libcosim_run

    fmu_file, start_json, out_file = sys.argv[1:]
    result = _libcosim_run(fmu_file, json.loads(start_json), tuple(COMPARED), stop=LIBCOSIM_STOP, step=STEP)
    Path(out_file).write_text(json.dumps(result))
    from fmus.compat import exit_without_finalization

    exit_without_finalization(0)  # results written: skip the teardown where pythonfmu 0.7.0 may abort


def test_cli_exports_the_tuned_loop(fmu_dir, tmp_path, capsys):
    """`orchestrator export-fmu --tune tune.json --set ...`: the tuned gains and the override are
    the FMU's start values; --algorithm, which cannot apply, is not an option (status 2)."""
    from fmpy import read_model_description

    from orchestrator.cli import main

    tune = tmp_path / "tune.json"
    tune.write_text(
        json.dumps({"best": {"epsilon": 0.25, "L1": 12.0, "L2": 90.0, "k_e": 7.5}, "settings": {"controller": "fl"}})
    )
    out = tmp_path / "ClosedLoop.fmu"
    assert (
        main(
            ["export-fmu", "--fmu-dir", str(fmu_dir), "--tune", str(tune), "--set", "plant.Da=0.075", "--out", str(out)]
        )
        == 0
    )
    assert "fixed internal step 0.001" in capsys.readouterr().out
    start = {v.name: v.start for v in read_model_description(str(out)).modelVariables}
    assert (
        start["observer.epsilon"],
        start["observer.L1"],
        start["observer.L2"],
        start["controller.k_e"],
        start["plant.Da"],
    ) == ("0.25", "12.0", "90.0", "7.5", "0.075")
    # export-fmu has no --algorithm (its coupling is fixed): argparse refuses it, status 2.
    with pytest.raises(SystemExit) as refused:
        main(["export-fmu", "--fmu-dir", str(fmu_dir), "--algorithm", "jacobi", "--out", str(tmp_path / "other.fmu")])
    assert refused.value.code == 2
    assert "unrecognized arguments: --algorithm" in capsys.readouterr().err and not (tmp_path / "other.fmu").exists()


HOST = """
import json, sys
from fmpy import simulate_fmu
messages = []
def logger(env, name, status, category, message):
    messages.append([status, message.decode()])
try:
    simulate_fmu(sys.argv[1], start_values={"observer.epsilon": 0.0}, stop_time=0.01, output_interval=0.001,
                 debug_logging=sys.argv[2] == "debug", logger=logger)
    outcome = "finished"
except Exception as error:
    outcome = str(error)
print(json.dumps({"outcome": outcome, "messages": messages}))
"""


@pytest.mark.parametrize("logging", ["debug", "quiet"])
def test_an_inner_fmus_refusal_reaches_the_hosts_logger_and_never_crashes_it(exported, tmp_path, logging):
    """fmpy's container passes its nested FMUs a callbacks struct that lives on its stack; the
    shim in front of pythonfmu keeps a copy, so a message after fmi2Instantiate does not crash
    the host (it did with debug logging on, rc 139); the inner Error reaches the host with debug
    logging off, and the container passes the inner fmi2Error of fmi2ExitInitializationMode on."""
    run = subprocess.run(
        [sys.executable, "-c", HOST, str(exported(0.001)), logging], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
    result = json.loads(run.stdout.splitlines()[-1])
    errors = [m for status, m in result["messages"] if status == 3]
    assert any("HighGainObserver 'observer': parameter epsilon = 0.0 must be > 0" in m for m in errors), result
    assert result["outcome"] == "fmi2ExitInitializationMode failed with status 3 (error).", result
