"""FMU state in the native FMUs (FMI 2.0 fmi2Get/Set/FreeFMUstate and the serialization), through
fmpy's FMU2Slave: a state holds everything a step depends on (states, latched inputs,
parameters, time, the error latch, the sensor noise's generator), so that restoring it replays
the same samples to the bit, in the same instance, in a new one and in a new process; a state of
another FMU, or a truncated one, is refused with fmi2Error and a message."""

import ctypes
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from test_c_host import CASES
from test_native import _set

from fmus.build import FMU_NAMES
from orchestrator.cosim.master import Component
from orchestrator.cosim.result import Stop

H = 0.001
T1, STEPS = 50, 100  # the state is saved after T1 steps; each run then goes STEPS further


def initialized(name: str, folder: Path, tmp: Path, instance: str = "c") -> Component:
    """The native FMU `name` in step mode, with test_c_host's non-default start values (the
    plant's sensor noise on)."""
    c = Component(instance, folder / f"{name}.fmu", tmp)
    c.fmu.setupExperiment(startTime=0.0)
    _set(c, CASES[name][0])
    c.fmu.enterInitializationMode()
    c.fmu.exitInitializationMode()
    return c


def drive(c: Component, first: int, n: int) -> list[list[float]]:
    """Steps first .. first + n - 1 with the Real inputs moving with the step number; the outputs
    after each step."""
    inputs = [v for v in c.md.modelVariables if v.causality == "input" and v.type == "Real"]
    outputs = [v.valueReference for v in c.md.modelVariables if v.causality == "output"]
    base = {v.name: float(CASES[c.md.modelName][0].get(v.name, v.start or 0.0)) for v in inputs}
    samples = []
    for k in range(first, first + n):
        if inputs:
            c.fmu.setReal([v.valueReference for v in inputs], [base[v.name] + 0.01 * math.sin(0.1 * k) for v in inputs])
        assert c.c_do_step(c.handle, k * H, H, 1) == 0, c.messages[-1:]
        samples.append(c.fmu.getReal(outputs))
    return samples


def detour(c: Component) -> list[list[float]]:
    """Another way on from the saved point: a tunable parameter changed, an input set to NaN (the
    error latch then refuses every step); the outputs after each of ten steps."""
    tunable = next(v for v in c.md.modelVariables if v.causality == "parameter" and v.variability == "tunable")
    c.fmu.setReal([tunable.valueReference], [float(tunable.start) * 1.5 + 0.5])
    outputs = [v.valueReference for v in c.md.modelVariables if v.causality == "output"]
    samples = []
    for k in range(T1, T1 + 10):
        if k == T1 + 5:
            inputs = [v.valueReference for v in c.md.modelVariables if v.causality == "input"]
            c.fmu.setReal(inputs[:1], [float("nan")] * len(inputs[:1]))
        c.c_do_step(c.handle, k * H, H, 1)
        samples.append(c.fmu.getReal(outputs))
    return samples


@pytest.mark.parametrize("name", FMU_NAMES)
def test_a_restored_state_replays_the_same_samples_here_and_in_a_new_instance(native_dir, tmp_path, name):
    c = initialized(name, native_dir, tmp_path / "first")
    try:
        drive(c, 0, T1)
        state = c.fmu.getFMUstate()
        expected = drive(c, T1, STEPS)
        assert len({tuple(s) for s in expected}) > 1, "the outputs move: the comparison is not of constants"
        c.fmu.setFMUstate(state)
        assert detour(c) != expected[:10]
        c.fmu.setFMUstate(state)
        assert drive(c, T1, STEPS) == expected
        data = c.fmu.serializeFMUstate(state)
        c.fmu.fmi2GetFMUstate(c.handle, ctypes.byref(state))  # given back: updated in place, now at step T1 + STEPS
        c.fmu.setFMUstate(state)
        assert c.c_do_step(c.handle, T1 * H, H, 1) == 3
        assert c.messages[-1][1].endswith(f"currentCommunicationPoint = {T1 * H} is not the FMU's time 0.15")
        c.fmu.deSerializeFMUstate(data, state)  # into the state given back, re-used
        c.fmu.setFMUstate(state)
        assert drive(c, T1, 1) == expected[:1]
        c.fmu.freeFMUstate(state)
    finally:
        c.free()
    fresh = Component("another", native_dir / f"{name}.fmu", tmp_path / "fresh")  # instantiated only
    try:
        state = fresh.fmu.deSerializeFMUstate(data)
        fresh.fmu.setFMUstate(state)
        fresh.fmu.freeFMUstate(state)  # the instance holds its own copy
        assert drive(fresh, T1, STEPS) == expected
        assert not fresh.messages
    finally:
        fresh.free()


CONTINUE_IN_A_NEW_PROCESS = """
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from test_native_state import STEPS, T1, drive
from orchestrator.cosim.master import Component

cases = json.loads(Path(sys.argv[2]).read_text())
out = {}
for name, (fmu, data) in cases.items():
    c = Component("elsewhere", Path(fmu), Path(sys.argv[3]) / name)
    state = c.fmu.deSerializeFMUstate(bytes.fromhex(data))
    c.fmu.setFMUstate(state)
    c.fmu.freeFMUstate(state)
    out[name] = drive(c, T1, STEPS)
    c.free()
print(json.dumps(out))
"""


def test_a_serialized_state_continues_the_same_in_a_new_process(native_dir, tmp_path):
    expected, cases = {}, {}
    for name in FMU_NAMES:
        c = initialized(name, native_dir, tmp_path / name)
        try:
            drive(c, 0, T1)
            state = c.fmu.getFMUstate()
            cases[name] = (str(native_dir / f"{name}.fmu"), c.fmu.serializeFMUstate(state).hex())
            c.fmu.freeFMUstate(state)
            expected[name] = drive(c, T1, STEPS)
        finally:
            c.free()
    (tmp_path / "states.json").write_text(json.dumps(cases))
    proc = subprocess.run(
        [sys.executable, "-c", CONTINUE_IN_A_NEW_PROCESS, str(Path(__file__).parent), str(tmp_path / "states.json")]
        + [str(tmp_path / "elsewhere")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.splitlines()[-1]) == expected  # JSON keeps every float exactly


def test_a_state_of_another_fmu_or_cut_short_is_refused_with_a_message(native_dir, tmp_path):
    plant = initialized("CSTRPlant", native_dir, tmp_path / "plant", instance="plant")
    signals = initialized("Signals", native_dir, tmp_path / "signals", instance="signals")
    try:
        plant_state = plant.fmu.getFMUstate()
        data = plant.fmu.serializeFMUstate(plant_state)
        guids = plant.md.guid, signals.md.guid
        refusals = [
            (lambda: signals.fmu.deSerializeFMUstate(data), "fmi2DeSerializeFMUstate: a state of another FMU"),
            (lambda: signals.fmu.setFMUstate(plant_state), "fmi2SetFMUstate: a state of another FMU"),
            (lambda: plant.fmu.deSerializeFMUstate(data[:-1]), "but the state holds"),
            (lambda: plant.fmu.deSerializeFMUstate(data[:20]), "but the state holds"),
            (lambda: plant.fmu.deSerializeFMUstate(data + b"\0"), "but the state holds"),
            (lambda: plant.fmu.deSerializeFMUstate(b"\0" * 64), "64 bytes that are not a state"),
        ]
        for call, words in refusals:
            instance = signals if "another FMU" in words else plant
            with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
                call()
            status, message = instance.messages[-1]
            assert status == 3 and words in message, message
        assert signals.messages[0][1] == (
            f"Signals 'signals': fmi2DeSerializeFMUstate: a state of another FMU (GUID '{guids[0]}', not {guids[1]})"
        )
        assert plant.messages[0][1] == (
            f"CSTRPlant 'plant': fmi2DeSerializeFMUstate: {len(data) - 1} bytes, but the state holds {len(data)} "
            f"(truncated)"
        )
        with pytest.raises(FMICallException):  # a buffer too small for the state
            plant.fmu.fmi2SerializeFMUstate(plant.handle, plant_state, bytes(10), 10)
        assert plant.messages[-1][1].endswith(f"a buffer of 10 bytes for a state of {len(data)}")
        for c in (plant, signals):  # both step on, untouched by what they refused
            assert c.c_do_step(c.handle, 0.0, H, 1) == 0
        plant.fmu.freeFMUstate(plant_state)
    finally:
        plant.free()
        signals.free()


def test_the_master_restores_the_saved_states_for_a_repeated_run_with_the_same_samples(native_dir):
    """A run that repeats the previous run's settings saves the states after initializing; the
    runs after it restore them instead of reset and initialization: the same samples as a fresh
    master's, also after a run stopped midway or one with other settings."""
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.cosim.system import Experiment
    from orchestrator.systems import builtin_system

    system = builtin_system("fl", fmu_dir=native_dir)
    experiment = Experiment(stop=0.5, step=0.001, output_interval=0.01)
    noisy = {"plant.noise_std": 0.01, "plant.noise_seed": 3, "controller.k_e": 12.0}
    with CoSimulation(system) as reference:
        expected = reference.run(noisy, experiment)
    assert expected.ok and np.ptp(expected["plant.y"]) > 0.01
    restores = []
    with CoSimulation(system) as cosim:
        for component in cosim.components.values():  # count the master's fmi2SetFMUstate calls
            set_state = component.c_set_state
            component.c_set_state = lambda *args, f=set_state, n=component.name: restores.append(n) or f(*args)
        stopped = cosim.run(noisy, experiment, monitor=lambda rows: Stop("enough"), monitor_every=10)
        assert stopped.status.value == "stopped" and len(stopped.samples) == 10
        results = [cosim.run(noisy, experiment)]  # repeats the stopped run's settings: saves the states
        assert restores == []
        results.append(cosim.run(noisy, experiment))  # restores them
        assert restores == list(cosim.components)
        results.append(cosim.run(noisy, experiment, monitor=lambda rows: Stop("enough"), monitor_every=10))  # restores
        results.append(cosim.run(noisy, experiment))  # restores after a run stopped midway
        assert len(restores) == 3 * len(cosim.components)
        other = cosim.run({**noisy, "plant.noise_seed": 4}, experiment)
        results += [cosim.run(noisy, experiment) for _ in range(3)]  # initializes, saves, restores
        assert len(restores) == 4 * len(cosim.components)
    assert not np.array_equal(other["plant.y"], expected["plant.y"])  # the noise's seed is in the state
    for result in results[:2] + results[3:]:
        assert result.ok and np.array_equal(result.samples, expected.samples), result.message
    np.testing.assert_array_equal(results[2].samples, expected.samples[:10])
