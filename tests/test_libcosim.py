"""Each FMU of the suite runs alone in the OSP libcosim master and matches fmpy.simulate_fmu.

Both masters run the same FMU file with the same constant inputs and non-default parameters
(Real, Integer, String and Boolean) for 2 s at a fixed step; the output trajectories must agree
sample by sample, matched by time.

Every master run happens in a fresh interpreter (this file run as a script, see the bottom), so
the two masters never share process state: the pythonfmu slave modules they import, libcosim's
logging, and pythonfmu 0.7.0's reference leak at each instantiation (worked around in
fmus/build.py and tested in test_fmus.py).

libcosimpy 0.0.6 notes:
- times and step sizes are integer nanoseconds;
- start values of parameters and inputs go in with `CosimExecution.*_initial_value` and are
  applied during initialization; inputs left unconnected keep them for the whole run;
- the time series observer records step 0 (t = 0, after fmi2ExitInitializationMode) and every
  step after it, like fmpy's recorder; but `time_series_real_samples` trims its result by the
  number of step numbers equal to 0, which counts the genuine step-0 sample too, so a read that
  starts at step 0 silently loses its last sample. `_libcosim_run` reads step 0 and the later
  steps separately.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmus.components.problem import NOMINAL

STOP = 2.0
STEP = 0.001
NS = 1_000_000_000
RTOL, ATOL = 1e-9, 1e-12

# model -> (start values for inputs and parameters, outputs to compare, outputs that must vary)
CASES = {
    "CSTRPlant": (
        {"u": 9.0, "d": 0.3, "Da": 0.075, "x1_0": 0.1, "x2_0": 0.5, "nsub": 3},
        ("y", "x1", "x2"),
        ("y", "x1", "x2"),
    ),
    "HighGainObserver": (
        {"y": 4.0, "u": 9.0, "epsilon": 0.2, "scaling": "khalil", "xhat2_0": 1.0, "nsub": 2},
        ("xhat1", "xhat2"),
        ("xhat1", "xhat2"),
    ),
    "FLController": (
        {"xhat1": 0.6, "xhat2": 3.9, "yr": 4.0, "dyr": 0.1, "k_e": 12.0, "u_max": 50.0},
        ("u",),
        (),  # algebraic: constant inputs give a constant u, checked against the law
    ),
    "Signals": (  # the step sits between samples, so sample timing decides, not rounding
        {"yr_amplitude": 0.7, "yr_omega": 1.5, "yr_steps": "1.0005:4.5", "d_amplitude": 0.2},
        ("yr", "dyr", "d"),
        ("yr", "dyr", "d"),
    ),
    "PIDController": (  # u = 1.6 + 5 t runs into u_max = 6 at t = 0.88 s
        {"y": 3.8, "yr": 4.0, "Ki": 25.0, "u_max": 6.0, "anti_windup": False},
        ("u",),
        ("u",),
    ),
}


# --- the two masters (each called in its own interpreter) ------------------------------------


def _libcosim_run(fmu_path, start_values, outputs, stop=STOP, step=STEP):
    """Run one FMU alone in libcosim: sample times (ns), outputs at steps 0..n, and the start
    values as the last-value observer reads them back after the run."""
    from libcosimpy.CosimEnums import CosimVariableType as T
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)  # the default logs every FMI call at debug level
    step_ns, n_steps = round(step * NS), round(stop / step)
    execution = CosimExecution.from_step_size(step_ns)
    slave = CosimLocalSlave(fmu_path=str(fmu_path), instance_name="fmu")
    index = execution.add_local_slave(slave)
    assert index >= 0, "libcosim could not load the FMU"
    variables = {v.name.decode(): v for v in execution.slave_variables(index)}
    kind = {name: T(v.type) for name, v in variables.items()}

    set_initial = {
        T.REAL: execution.real_initial_value,
        T.INTEGER: execution.integer_initial_value,
        T.BOOLEAN: execution.boolean_initial_value,
        T.STRING: execution.string_initial_value,
    }
    for name, value in start_values.items():
        assert set_initial[kind[name]](index, variables[name].reference, value), f"initial value of {name}"

    series = CosimObserver.create_time_series(buffer_size=n_steps + 1)
    last = CosimObserver.create_last_value()
    assert execution.add_observer(series) and execution.add_observer(last)
    for name in outputs:
        assert series.start_time_series(index, variables[name].reference, T.REAL)

    assert execution.step(n_steps), "libcosim step failed"
    assert execution.status().current_time == n_steps * step_ns

    result = {}
    for name in outputs:
        ref = variables[name].reference
        t0, steps0, v0 = series.time_series_real_samples(index, ref, from_step=0, sample_count=2)
        t, steps, v = series.time_series_real_samples(index, ref, from_step=1, sample_count=n_steps)
        assert steps0[:1] == [0] and steps == list(range(1, n_steps + 1)), f"{name}: missing samples"
        result["time_ns"], result[name] = t0[:1] + t, v0[:1] + v

    read_back = {
        T.REAL: last.last_real_values,
        T.INTEGER: last.last_integer_values,
        T.BOOLEAN: last.last_boolean_values,
        T.STRING: last.last_string_values,
    }
    result["start_values"] = {}
    for name in start_values:
        (value,) = read_back[kind[name]](index, [variables[name].reference])
        result["start_values"][name] = value.decode() if isinstance(value, bytes) else value
    return result


def _fmpy_run(fmu_path, start_values, outputs, stop=STOP, step=STEP):
    """Run one FMU with fmpy.simulate_fmu, sampling every communication step."""
    import fmpy

    trajectory = fmpy.simulate_fmu(
        str(fmu_path),
        start_time=0.0,
        stop_time=stop,
        step_size=step,
        output_interval=step,
        start_values=start_values,
        output=list(outputs),
    )
    result = {name: trajectory[name].tolist() for name in outputs}
    result["time_ns"] = [round(t * NS) for t in trajectory["time"]]
    return result


MASTERS = {"libcosim": _libcosim_run, "fmpy": _fmpy_run}


def _run_isolated(master, fmu_path, model, out_dir):
    """Run `master` on one FMU in a fresh interpreter (one instantiation per process)."""
    start_values, outputs, _ = CASES[model]
    out = Path(out_dir) / f"{model}-{master}.json"
    proc = subprocess.run(
        [sys.executable, __file__, master, model, str(fmu_path), str(out)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"{master} run of {model} failed:\n{proc.stderr[-3000:]}"
    return json.loads(out.read_text())


# --- the tests -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """The six FMUs, built once for this module."""
    from fmus.build import build_all

    return build_all(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="module")
def runs(fmus, tmp_path_factory):
    """(master, model) -> result of that run, each run done once, on demand."""
    out_dir, cache = tmp_path_factory.mktemp("runs"), {}

    def get(master, model):
        if (master, model) not in cache:
            cache[master, model] = _run_isolated(master, fmus[model], model, out_dir)
        return cache[master, model]

    return get


@pytest.mark.parametrize("model", CASES)
def test_libcosim_matches_fmpy(runs, model):
    """libcosim and fmpy give the same trajectory, sample for sample, with the same start values."""
    start_values, outputs, varying = CASES[model]
    cosim, reference = runs("libcosim", model), runs("fmpy", model)
    n_samples = round(STOP / STEP) + 1
    assert reference["time_ns"] == [round(k * STEP * NS) for k in range(n_samples)]
    assert cosim["time_ns"] == reference["time_ns"], "libcosim samples at other times than fmpy"
    assert cosim["start_values"] == start_values, "libcosim did not apply the start values"

    for name in outputs:
        values = np.array(cosim[name])
        assert np.all(np.isfinite(values))
        np.testing.assert_allclose(values, reference[name], rtol=RTOL, atol=ATOL, err_msg=f"{model}.{name}")
        if name in varying:
            assert np.ptp(values) > 1e-2, f"{model}.{name} does not move: the comparison proves nothing"
        else:
            assert np.ptp(values) == 0.0


def test_flcontroller_output_is_the_control_law(runs):
    """The constant FLController output is the law at the chosen inputs and k_e, not a default."""
    from fmus.components import equations as eq

    start_values, _, _ = CASES["FLController"]
    s = {**NOMINAL, "u_min": -1.0e6, **start_values}
    expected = eq.fl_control(
        s["xhat1"], s["xhat2"], s["yr"], s["dyr"], s["Da"], s["b"], s["gamma"], s["k_e"], s["u_min"], s["u_max"]
    )
    assert abs(expected) > 1.0
    assert runs("libcosim", "FLController")["u"][0] == pytest.approx(expected, rel=1e-15)


if __name__ == "__main__":  # one master run: test_libcosim.py MASTER MODEL FMU_PATH OUT_JSON
    master_name, model_name, fmu_file, out_file = sys.argv[1:]
    start, wanted, _ = CASES[model_name]
    Path(out_file).write_text(json.dumps(MASTERS[master_name](fmu_file, start, wanted)))
    from fmus.compat import exit_without_finalization

    exit_without_finalization(0)  # results written: skip the teardown where pythonfmu 0.7.0 may abort
