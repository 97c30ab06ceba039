"""The compiled stepping core gives the Python loop's samples bit for bit, failures and stops included,
on the FL and PID loops of pythonfmu and of native FMUs."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from orchestrator.cosim import master
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation, compiled_stepper_available, resolve_stepper
from orchestrator.cosim.result import Stop
from orchestrator.systems import builtin_system

pytestmark = pytest.mark.skipif(
    not compiled_stepper_available(), reason="the compiled stepping core is not built (no C compiler at install time)"
)


@pytest.fixture(scope="module", params=["fl", "pid", "fl-native", "pid-native"])
def loops(request, fmu_dir, native_dir):
    controller, _, kind = request.param.partition("-")
    system = builtin_system(controller, fmu_dir=native_dir if kind else fmu_dir)
    with CoSimulation(system, stepper="python") as slow, CoSimulation(system, stepper="compiled") as fast:
        yield slow, fast


def _both(loops, parameters=None, monitor=None, monitor_every=100, **experiment):
    slow, fast = loops
    setting = replace(slow.system.experiment, **experiment)
    a = slow.run(parameters, setting, monitor=monitor, monitor_every=monitor_every)
    b = fast.run(parameters, setting, monitor=monitor, monitor_every=monitor_every)
    return a, b


def _identical(a, b):
    assert a.samples.dtype == b.samples.dtype
    assert a.samples.shape == b.samples.shape
    for name in a.samples.dtype.names:
        assert np.array_equal(a.samples[name], b.samples[name]), name  # bit for bit, not approximately
    assert (a.status, a.failure_time, a.failure_component, a.message) == (
        b.status,
        b.failure_time,
        b.failure_component,
        b.message,
    )


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("step, interval", [(0.001, 0.001), (0.001, 0.01), (0.02, 0.02), (0.02, 0.1)])
def test_every_algorithm_step_and_output_interval_gives_the_same_samples(loops, algorithm, step, interval):
    a, b = _both(loops, stop=3.0, step=step, output_interval=interval, algorithm=algorithm)
    assert a.ok and len(a.samples) == round(3.0 / interval) + 1
    _identical(a, b)


def test_other_parameters_and_a_second_run_give_the_same_samples(loops):
    parameters = {"plant.Da": 0.062, "plant.b": 8.4}
    first = _both(loops, parameters, stop=2.0)
    second = _both(loops, parameters, stop=2.0)
    _identical(*first)
    _identical(*second)
    _identical(first[1], second[1])  # reset between runs: the same run again is the same


def test_a_run_that_fails_midway_fails_at_the_same_step_with_the_same_samples(loops):
    # One RK4 substep where the observer's fast pole needs many: its state runs away until the
    # FMU refuses to step; the parameters themselves are valid.
    parameters = {"observer.nsub": 1, "observer.epsilon": 0.05, "observer.L2": 10.0}
    a, b = _both(loops, parameters, stop=20.0, step=0.02, output_interval=0.02)
    assert a.status == "failed" and a.failure_component == "observer" and 0.1 < a.failure_time < 20.0, a.describe()
    _identical(a, b)


def test_a_monitor_stops_both_at_the_same_row(loops):
    seen = {"python": [], "compiled": []}

    def monitor_for(name):
        def monitor(samples):
            seen[name].append(len(samples))
            return Stop("enough") if samples["time"][-1] >= 1.0 else None

        return monitor

    slow, fast = loops
    setting = replace(slow.system.experiment, stop=3.0, step=0.001, output_interval=0.001)
    a = slow.run(None, setting, monitor=monitor_for("python"), monitor_every=250)
    b = fast.run(None, setting, monitor=monitor_for("compiled"), monitor_every=250)
    assert a.status == "stopped" and a.message == "enough"
    assert seen["python"] == seen["compiled"] == [250, 500, 750, 1000, 1250]
    _identical(a, b)


def test_a_monitor_at_the_last_row_is_still_called(loops):
    calls = []
    slow, fast = loops
    setting = replace(slow.system.experiment, stop=1.0, step=0.01, output_interval=0.01)  # 101 rows
    for cosim in (slow, fast):
        cosim.run(None, setting, monitor=lambda s: calls.append(len(s)), monitor_every=101)
    assert calls == [101, 101]


def test_the_stepper_is_chosen_by_argument_or_environment(monkeypatch):
    monkeypatch.delenv(master.STEPPER_VARIABLE, raising=False)
    assert resolve_stepper() == "compiled"
    assert resolve_stepper("python") == "python"
    monkeypatch.setenv(master.STEPPER_VARIABLE, "python")
    assert resolve_stepper() == "python"
    monkeypatch.setenv(master.STEPPER_VARIABLE, "fast")
    with pytest.raises(ConfigError, match=r"\$CSTR_COSIM_STEPPER = 'fast' must be one of compiled, python"):
        resolve_stepper()
    with pytest.raises(ConfigError, match="stepper = 'c' must be one of"):
        resolve_stepper("c")


def test_without_the_core_the_python_loop_runs_and_says_so_once(fmu_dir, tmp_path):
    # A real process in which the extension cannot be imported (a shadowing module that fails).
    script = f"""
import sys, importlib.abc
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "orchestrator.cosim._stepper":
            raise ImportError("no compiler here")
sys.meta_path.insert(0, Refuse())
from orchestrator.cosim.master import CoSimulation
from orchestrator.systems import builtin_system
from dataclasses import replace
system = builtin_system("fl", fmu_dir={str(fmu_dir)!r})
system = replace(system, experiment=replace(system.experiment, stop=0.1))
for _ in range(2):
    with CoSimulation(system) as cosim:
        print(cosim.stepper, cosim.run().ok)
try:
    CoSimulation(system, stepper="compiled")
except Exception as error:
    print(type(error).__name__, error)
from fmus.compat import exit_without_finalization; exit_without_finalization(0)
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.stdout.splitlines()[:2] == ["python True", "python True"]
    assert "ConfigError the compiled stepping core is not built (ImportError: no compiler here)" in run.stdout
    notes = [line for line in run.stderr.splitlines() if "stepping with the Python loop" in line]
    assert len(notes) == 1, run.stderr


def test_the_engine_refuses_a_compiled_core_of_another_interface():
    """_stepper.c's STEPPER_INTERFACE and the engine's agree, and the built extension is of this
    source (a stale build, left from before a pull changed the calling convention, is refused by
    name and the Python loop steps instead, rather than failing inside every run)."""
    import re
    from pathlib import Path

    from orchestrator.cosim import instances

    source = (Path(instances.__file__).parent / "_stepper.c").read_text()
    declared = int(re.search(r"#define STEPPER_INTERFACE (\d+)", source).group(1))
    assert declared == instances.STEPPER_INTERFACE
    assert instances.compiled_core() is not None, instances.STEPPER_MISSING
    assert declared == instances.compiled_core().INTERFACE
