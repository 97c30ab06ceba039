"""The co-simulation master on the real FMUs, checked against independent computations."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.system import system_from_dict
from orchestrator.reference import solve_reference
from orchestrator.systems import builtin_system


@pytest.fixture(scope="module")
def paper(fmu_dir):
    system = builtin_system("fl", fmu_dir=fmu_dir)
    with CoSimulation(system) as cosim:
        yield cosim


def _max_y_error(cosim, step, algorithm="gauss-seidel", overrides=None):
    experiment = replace(cosim.system.experiment, step=step, output_interval=0.01, algorithm=algorithm)
    result = cosim.run(overrides, experiment=experiment)
    assert result.ok, result.describe()
    reference = solve_reference(result["time"], overrides)
    late = result["time"] >= 1.0
    return float(np.max(np.abs(result["plant.y"] - reference["plant.y"])[late])), result, reference


def test_paper_loop_tracks_solve_ivp_within_2e4_and_converges_first_order(paper):
    """README: within 2e-4 of the reference for t >= 1 s at step 0.001 (measured 1.95e-4)."""
    error, result, reference = _max_y_error(paper, 0.001)
    half, _, _ = _max_y_error(paper, 0.0005)
    assert error < 2e-4, error
    assert 1.6 < error / half < 2.6  # zero-order hold: first order in the step
    # The estimates follow the monolithic observer too, and the loop really tracks.
    late = result["time"] >= 1.0
    assert np.max(np.abs(result["observer.xhat1"] - reference["observer.xhat1"])[late]) < 1e-3
    assert np.max(np.abs(result["signals.yr"] - result["plant.y"])[result["time"] >= 2]) < 0.05


def test_uncertain_plant_and_khalil_scaling_against_solve_ivp(paper):
    overrides = {
        "plant.Da": 0.062,
        "plant.b": 8.4,
        "plant.gamma": 18.5,
        "observer.scaling": "khalil",
        "observer.epsilon": 0.2,
        "observer.xhat1_0": 0.3,
        "controller.k_e": 5.7,
    }
    error, _, _ = _max_y_error(paper, 0.001, overrides=overrides)
    assert error < 3e-4, error  # README: within 3e-4 for this drawn plant (measured 2.57e-4)


def test_jacobi_is_an_option_and_stays_close(paper):
    error, _, _ = _max_y_error(paper, 0.001, algorithm="jacobi")
    gauss_seidel, _, _ = _max_y_error(paper, 0.001)
    assert error < 2e-3
    assert error != gauss_seidel


def test_stepping_order_is_derived_from_the_graph(paper):
    assert paper.order == ["signals", "controller", "plant", "observer"]


def test_runs_with_other_parameters_in_between_are_identical(paper):
    experiment = replace(paper.system.experiment, stop=2.0)
    first = paper.run({"observer.epsilon": 0.05}, experiment=experiment)
    paper.run({"plant.Da": 0.08, "controller.k_e": 3.0}, experiment=experiment)
    assert not paper.run({"observer.epsilon": 0.0}, experiment=experiment).ok  # a refused run in between
    again = paper.run({"observer.epsilon": 0.05}, experiment=experiment)
    assert np.array_equal(first.samples, again.samples)


FRESH = """
import sys, numpy as np
from dataclasses import replace
from orchestrator.cosim.master import CoSimulation
from orchestrator.systems import builtin_system
system = builtin_system("fl", fmu_dir=sys.argv[1])
with CoSimulation(system) as cosim:
    r = cosim.run({"plant.Da": float(sys.argv[2])}, experiment=replace(system.experiment, stop=2.0))
np.save(sys.argv[3], r.samples)
"""


def test_reused_instances_match_fresh_processes(paper, fmu_dir, tmp_path):
    experiment = replace(paper.system.experiment, stop=2.0)
    for k, Da in enumerate((0.06, 0.075, 0.08)):
        reused = paper.run({"plant.Da": Da}, experiment=experiment)
        out = tmp_path / f"fresh{k}.npy"
        subprocess.run([sys.executable, "-c", FRESH, str(fmu_dir), repr(Da), str(out)], check=True)
        assert np.array_equal(reused.samples, np.load(out))


def test_a_failing_run_returns_its_samples_and_reason(paper):
    # A reference step to 1e6 at t = 5 drives u beyond any finite state of the plant.
    result = paper.run({"signals.yr_steps": "5:1e6", "controller.u_max": 1e308})
    assert not result.ok
    assert result.failure_component in ("plant", "observer")
    assert 5.0 <= result.failure_time < 5.1
    assert "became non-finite" in result.message and "fmi2DoStep" in result.message
    assert result["time"][-1] <= result.failure_time
    assert len(result.samples) >= 500


@pytest.mark.parametrize("reverse", [False, True])
def test_each_components_reason_is_its_own_in_any_load_order(paper, fmu_dir, reverse):
    """The plant's own log message, naming the plant instance, is its failure reason, however
    the components were loaded, and after fmpy registered a logger of its own in-process."""
    from fmpy import simulate_fmu

    simulate_fmu(str(fmu_dir / "Signals.fmu"), stop_time=0.01, output_interval=0.01)  # fmpy's logger proxy
    system = paper.system
    if reverse:
        system = replace(system, components=dict(reversed(list(system.components.items()))))
    with CoSimulation(system) as cosim:
        result = cosim.run({"controller.u_min": 1e308, "controller.u_max": 1e308})  # u overflows the plant
        assert result.failure_component == "plant", result.describe()
        assert "CSTRPlant 'plant'" in result.message and "became non-finite" in result.message, result.message
        assert not any("'plant'" in m for _, m in cosim.components["observer"].messages)


def test_pid_loop_runs_and_tracks(fmu_dir):
    with CoSimulation(builtin_system("pid", fmu_dir=fmu_dir)) as cosim:
        result = cosim.run()
    assert result.ok
    late = result["time"] >= 5
    assert np.sqrt(np.mean((result["signals.yr"] - result["plant.y"])[late] ** 2)) < 0.2


def test_inputs_are_connected_before_the_fmus_leave_initialization(fmu_dir):
    """The initial exchange happens in Initialization Mode: a PID with a derivative term starts its
    filter on the true error, so u(0) = Kp*(yr(0) - y(0)), with no derivative kick."""
    gains = {"controller.Kp": 6.0, "controller.Kd": 0.05, "controller.Tf": 0.01, "plant.x2_0": 0.5}
    with CoSimulation(builtin_system("pid", fmu_dir=fmu_dir)) as cosim:
        result = cosim.run(gains)
    assert result.ok
    yr0, y0 = result["signals.yr"][0], result["plant.y"][0]
    assert (yr0, y0) == (4.0, 0.5)
    assert result["controller.u"][0] == 6.0 * (4.0 - 0.5)  # a kick would add Kd*e/Tf = 17.5


def test_a_run_after_a_refused_initialization_is_the_run_of_fresh_instances(paper, fmu_dir):
    """fmi2Error from fmi2ExitInitializationMode leaves the instances usable: the next run resets
    them and gives, bit for bit, what a new CoSimulation gives."""
    experiment = replace(paper.system.experiment, stop=1.0)
    refused = paper.run({"observer.epsilon": 0.0}, experiment=experiment)
    assert not refused.ok and refused.message.startswith("initialization refused (fmi2Error): "), refused.message
    after = paper.run({"observer.epsilon": 0.2}, experiment=experiment)
    with CoSimulation(paper.system) as fresh:
        expected = fresh.run({"observer.epsilon": 0.2}, experiment=experiment)
    assert after.ok and np.array_equal(after.samples, expected.samples)


def test_a_bad_value_is_logged_at_error_level_naming_component_variable_and_time(fmu_dir, tmp_path):
    """README: bad values are logged at Error level (fmi2Error = 3) in Initialization Mode at the
    latest, fmi2ExitInitializationMode returns fmi2Error, which the master reports as an
    initialization refusal with the reason, and an fmi2DoStep after it refuses with a message
    naming the component, the variable and the time. epsilon = 0 is inside the declared range
    [0, inf), so the FMU's own check refuses it."""
    from orchestrator.cosim.master import Component

    system = builtin_system("fl", fmu_dir=fmu_dir)
    with CoSimulation(system) as cosim:
        result = cosim.run({"observer.epsilon": 0.0}, experiment=replace(system.experiment, stop=0.1))
        logged = list(cosim.components["observer"].messages)
    assert not result.ok and result.failure_component == "observer" and result.failure_time == 0.0
    assert result.message == (
        "initialization refused (fmi2Error): HighGainObserver 'observer': parameter epsilon = 0.0 must be > 0"
    )
    assert logged and all(status == 3 for status, _ in logged), logged
    # The FMU itself, stepped after it refused to initialize with the bad value: fmi2Discard, naming the time.
    observer = Component("observer", fmu_dir / "HighGainObserver.fmu", tmp_path)
    try:
        observer.fmu.setupExperiment(startTime=0.0)
        observer.fmu.setReal([observer.variables["epsilon"].valueReference], [0.0])
        observer.fmu.enterInitializationMode()
        assert observer.c_exit_initialization(observer.handle) == 3  # fmi2Error
        assert observer.c_do_step(observer.handle, 0.0, 0.001, 1) == 2  # fmi2Discard
        errors = [message for status, message in observer.messages if status == 3]
        assert any(
            "HighGainObserver 'observer' refuses the step at t = 0: parameter epsilon = 0.0" in m for m in errors
        ), errors
    finally:
        observer.free()


@pytest.mark.parametrize("stepper", ["python", "compiled"])
def test_one_set_dostep_and_get_per_component_per_step(fmu_dir, stepper):
    """README: the hot loop makes one fmi2SetReal (components with inputs), one fmi2DoStep and
    one fmi2GetReal per component per step; initialization adds one set per component with
    inputs and three gets per component. Counted on the real FMUs' functions: the Python loop
    calls fmpy's ctypes functions, the compiled core the function pointers of its plan, so both
    are replaced by counting wrappers."""
    import ctypes

    from orchestrator.cosim.master import compiled_stepper_available

    if stepper == "compiled" and not compiled_stepper_available():
        pytest.skip("the compiled stepping core is not built")
    calls = {"set": 0, "step": 0, "get": 0}

    def counting(function, kind):
        def call(*args):
            calls[kind] += 1
            return function(*args)

        return call

    values = ctypes.CFUNCTYPE(
        ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t, ctypes.POINTER(ctypes.c_double)
    )
    step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    system = builtin_system("fl", fmu_dir=fmu_dir)
    with CoSimulation(system, stepper=stepper) as cosim:
        for component in cosim.components.values():
            component.c_set_real = counting(component.c_set_real, "set")
            component.c_do_step = counting(component.c_do_step, "step")
            component.c_get_real = counting(component.c_get_real, "get")
        wrappers = [(values(c.c_set_real), values(c.c_get_real), step(c.c_do_step)) for c in cosim.plan.components]
        for row, functions in zip(cosim.plan.functions, wrappers, strict=True):
            row[:] = [ctypes.cast(f, ctypes.c_void_p).value for f in functions]
        n = 250
        assert cosim.run(experiment=replace(system.experiment, stop=n * system.experiment.step)).ok
    with_inputs = 3  # controller, plant, observer; the signals have none
    assert calls == {"set": (n + 1) * with_inputs, "step": n * 4, "get": n * 4 + 3 * 4}


def test_messages_reach_their_component_after_another_cosimulation_is_freed(paper, fmu_dir):
    """fmpy's logger proxy keeps one logger per process: an FMU of `paper` that logs after
    another CoSimulation was freed once crashed the process, and every message went to the
    newest component. Each message lands in its own component's list."""
    import gc

    with CoSimulation(builtin_system("pid", fmu_dir=fmu_dir)) as other:
        assert other.run(experiment=replace(other.system.experiment, stop=0.01)).ok
    del other
    gc.collect()
    result = paper.run({"plant.gamma": 0.0}, experiment=replace(paper.system.experiment, stop=0.1))
    assert result.failure_component == "plant" and "gamma = 0.0" in result.message, result.message
    assert any("gamma = 0.0" in m for _, m in paper.components["plant"].messages)
    assert not any(
        "gamma = 0.0" in m for c in ("signals", "controller", "observer") for _, m in paper.components[c].messages
    )


def _system(fmu_dir, connections, components=None, parameters=None):
    components = components or {
        "signals": "Signals",
        "controller": "FLController",
        "plant": "CSTRPlant",
        "observer": "HighGainObserver",
    }
    data = {"components": components, "connections": connections, "parameters": parameters or {}}
    return system_from_dict(data, base=fmu_dir, fmu_dir=fmu_dir)


@pytest.mark.parametrize(
    "connections, words",
    [
        (["signals.yr -> controlr.yr"], ["controlr"]),
        (["signals.yrr -> controller.yr"], ["signals", "yrr"]),
        (["signals.yr -> plant.y"], ["plant.y", "output, not an input"]),
        (["plant.u -> observer.u"], ["plant.u", "input, not an output"]),
        (["signals.yr -> controller.yr", "signals.d -> controller.yr"], ["controller.yr", "fed twice"]),
        (["signals.yr -> plant.Da"], ["plant.Da", "parameter, not an input"]),
    ],
)
def test_bad_connections_are_refused_naming_them(fmu_dir, connections, words):
    with pytest.raises(ConfigError) as error:
        CoSimulation(_system(fmu_dir, connections))
    assert all(w in str(error.value) for w in words), str(error.value)


def test_a_feedthrough_loop_is_refused_naming_it(fmu_dir):
    components = {"a": "FLController", "b": "FLController"}
    with pytest.raises(ConfigError) as error:
        CoSimulation(_system(fmu_dir, ["a.u -> b.xhat2", "b.u -> a.xhat2"], components))
    message = str(error.value)
    assert "algebraic loop" in message and "a.u" in message and "b.u" in message


def test_a_state_loop_is_not_an_algebraic_loop(fmu_dir):
    system = _system(
        fmu_dir,
        ["plant.y -> observer.y", "observer.xhat2 -> plant.u"],
        {"plant": "CSTRPlant", "observer": "HighGainObserver"},
    )
    with CoSimulation(system) as cosim:
        assert cosim.run(experiment=replace(system.experiment, stop=0.1)).ok


@pytest.mark.parametrize(
    "parameters, words",
    [
        ({"observer": {"epsilo": 0.1}}, ["observer", "epsilo"]),
        ({"observr": {"epsilon": 0.1}}, ["observr"]),
        ({"observer": {"epsilon": "small"}}, ["observer.epsilon", "number"]),
        ({"observer": {"nsub": 2.5}}, ["observer.nsub", "whole number"]),
        ({"plant": {"y": 1.0}}, ["plant.y", "output"]),
    ],
)
def test_bad_parameters_are_refused_before_running(fmu_dir, parameters, words):
    with pytest.raises(ConfigError) as error:
        CoSimulation(_system(fmu_dir, ["controller.u -> plant.u"], parameters=parameters))
    assert all(w in str(error.value) for w in words), str(error.value)


def _altered_fmu(source, target, drop=(), add=(), replace_md=None):
    import zipfile

    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for info in original.infolist():
            if info.filename in drop:
                continue
            data = original.read(info)
            if info.filename == "modelDescription.xml" and replace_md:
                data = replace_md(data)
            copy.writestr(info.filename, data)
        for filename, data in add:
            copy.writestr(filename, data)
    return target


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(add=[("../evil.txt", b"x")]), ["'../evil.txt'", "escapes"]),
        (dict(add=[("/etc/evil.txt", b"x")]), ["'/etc/evil.txt'", "escapes"]),
        (dict(drop=["binaries/linux64/Signals.so"]), ["no binary for this platform", "binaries/linux64/Signals.so"]),
        (dict(replace_md=lambda xml: xml.replace(b"<ModelVariables>", b"<ModelVariables")), ["cannot read"]),
        (
            dict(replace_md=lambda xml: xml.replace(b'fmiVersion="2.0"', b'fmiVersion="1.0"')),
            ["FMI 1.0", "only FMI 2.0 and 3.0 co-simulation FMUs"],
        ),
        (  # a 2.0 description that says it is 3.0
            dict(replace_md=lambda xml: xml.replace(b'fmiVersion="2.0"', b'fmiVersion="3.0"')),
            ["cannot read", "KeyError: 'ScalarVariable'"],
        ),
        (dict(drop=["modelDescription.xml"]), ["no modelDescription.xml"]),
    ],
)
def test_foreign_or_broken_fmus_are_refused_before_anything_runs(fmu_dir, tmp_path, change, words):
    broken = _altered_fmu(fmu_dir / "Signals.fmu", tmp_path / "Signals.fmu", **change)
    system = system_from_dict({"components": {"signals": str(broken)}}, base=tmp_path, fmu_dir=fmu_dir)
    with pytest.raises(ConfigError) as error:
        CoSimulation(system)
    message = str(error.value)
    assert "component signals" in message and all(w in message for w in words), message
    assert not (tmp_path / "evil.txt").exists()


def test_a_file_that_is_no_zip_is_refused(fmu_dir, tmp_path):
    (tmp_path / "Signals.fmu").write_text("not a zip")
    system = system_from_dict(
        {"components": {"signals": str(tmp_path / "Signals.fmu")}}, base=tmp_path, fmu_dir=fmu_dir
    )
    with pytest.raises(ConfigError, match="not a zip archive"):
        CoSimulation(system)


def test_an_unconnected_input_without_start_value_is_refused(fmu_dir, tmp_path):
    """An FMU (not ours: ours give every input a start) whose input has no start value must be
    connected; left open, the system is refused naming the input. Connected, it runs."""

    def drop_start(xml):
        head, _, rest = xml.partition(b'<ScalarVariable name="dyr"')
        body, end, tail = rest.partition(b"</ScalarVariable>")
        return head + b'<ScalarVariable name="dyr"' + body.replace(b'start="0.0" ', b"") + end + tail

    altered = _altered_fmu(fmu_dir / "FLController.fmu", tmp_path / "FLController.fmu", replace_md=drop_start)
    components = {
        "signals": "Signals",
        "controller": str(altered),
        "plant": "CSTRPlant",
        "observer": "HighGainObserver",
    }
    loop = [
        "signals.yr -> controller.yr",
        "signals.d -> plant.d",
        "observer.xhat1 -> controller.xhat1",
        "observer.xhat2 -> controller.xhat2",
        "controller.u -> plant.u",
        "controller.u -> observer.u",
        "plant.y -> observer.y",
    ]
    with pytest.raises(ConfigError, match=r"input controller\.dyr is not connected and has no start value"):
        CoSimulation(_system(fmu_dir, loop, components=components))
    with CoSimulation(_system(fmu_dir, [*loop, "signals.dyr -> controller.dyr"], components=components)) as cosim:
        assert cosim.run().ok
