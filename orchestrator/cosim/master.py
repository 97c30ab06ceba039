"""The execution (libcosim's role): a system loaded once and run many times.

`CoSimulation` owns time and the FMU instances over the other roles: loading and instances
(`orchestrator.cosim.instances`: archive checks, instantiation, logger routing), the algorithm
(`orchestrator.cosim.algorithm`: the connections, the stepping order, the plan and its two steppers) and the observers
(`orchestrator.cosim.observers`: the recording, the monitor).

Building checks the system against the FMUs (names, causalities, unconnected inputs, algebraic loops) and raises
ConfigError naming the component and variable. Each FMU is extracted (what runs here) and instantiated once; every run
resets the instances, sets the run's parameters (or, repeating saved settings, restores the FMU states saved after
initialization) and steps with fmpy's raw FMI functions on preallocated buffers: one fmi2SetReal, one fmi2DoStep and
one fmi2GetReal per component per step. A run that fails returns a failed SimulationResult with the samples up to
then; it never raises.

Two steppers run that loop and give bit-identical samples: the compiled core (`orchestrator.cosim._stepper`, C,
calling the FMUs' functions through the pointers fmpy loaded, without the GIL) and the Python loop it replaces. The
default is the compiled one where it was built, else the Python loop (said once); `CoSimulation(stepper=...)` chooses.

FMI 3.0 co-simulation FMUs run too, alone or beside 2.0 ones (fmpy's FMU3Slave; fmi3SetFloat64, fmi3DoStep and
fmi3GetFloat64 behind the same calls as the 2.0 functions, their Float64 and Int32 variables taken as Real and
Integer). The compiled core calls FMI 2.0 functions only: a system with a 3.0 component steps with the Python loop,
whichever stepper is asked for.
"""

from __future__ import annotations

import contextlib
import ctypes
import shutil
import tempfile
import time
from pathlib import Path

from fmpy.fmi1 import FMICallException

from fmus.components.problem import Roles
from orchestrator.cosim.algorithm import (
    EXCHANGE_FAILED,
    EXIT_REFUSED,
    INITIALIZATION_CALLS,
    READ_FAILED,
    STEPPER_VARIABLE,
    STEPPERS,
    Plan,
    check_structure,
    compiled_stepper_available,
    resolve_stepper,
    step_compiled,
    step_python,
)
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.instances import STATUS, Component, compiled_core, distinct_units, kind
from orchestrator.cosim.observers import Monitor, Recorder
from orchestrator.cosim.result import Failure, SimulationResult
from orchestrator.cosim.substeps import check_substeps
from orchestrator.cosim.system import Experiment, SystemDescription

__all__ = [
    "STEPPERS",
    "STEPPER_VARIABLE",
    "CoSimulation",
    "check_runs",
    "Component",
    "compiled_stepper_available",
    "distinct_units",
    "kind",
    "resolve_stepper",
    "simulate",
]


class CoSimulation:
    """A system loaded once and run many times with different parameters."""

    def __init__(self, system: SystemDescription, stepper: str | None = None):
        self.system = system
        self.stepper = resolve_stepper(stepper)
        self.structure = check_structure(system)
        self.fed = self.structure.fed
        self.order = self.structure.order
        self._tmp = Path(tempfile.mkdtemp(prefix="cstr_cosim_"))
        self.components: dict[str, Component] = {}
        self._last_start: tuple | None = None  # the settings and experiment of the last run's start
        self._saved_for: tuple | None = None  # those the saved FMU states start, once saved
        try:
            for name, description in self.structure.components.items():
                self.components[name] = Component(name, description.path, self._tmp, description)
            self.fmi3 = any(c.fmi3 for c in self.components.values())
            if self.fmi3:
                self.stepper = "python"  # the compiled core calls FMI 2.0 functions only
            self.plan = Plan([self.components[name] for name in self.order], self.fed, system.connections)
            self.recorder = Recorder(system.record, self.plan.names, self.components)
            self.columns = self.recorder.columns
            self.recorder.check_roles(system.roles, self.components, system.connections, system.source)
            self.check_initialization()
        except BaseException:
            self.close()
            raise

    # --- checks ----------------------------------------------------------------------------

    @property
    def roles(self) -> Roles:
        """The system's roles ([signals]), or ConfigError: the metrics and J read them."""
        if self.system.roles is None:
            raise ConfigError(f"{self.system.source}: no [signals] table: the metrics read the loop's roles")
        return self.system.roles

    def check_parameters(self, parameters: dict[str, dict[str, object]], ranges: bool = True) -> list:
        """Resolve parameter values to (component, setter, value-reference, value) or raise
        ConfigError naming the first bad one: an unknown name, a value of the wrong type, a
        non-finite number, or (with `ranges`) a value outside the FMU's declared min/max."""
        from orchestrator.cosim.instances import resolve_parameters

        return resolve_parameters(self.components, self.fed, parameters, ranges)

    def check_interval(self, name: str, low: float, high: float, where: str) -> None:
        """Refuse an interval of "component.parameter" values (a campaign range, tune bounds)
        that leaves the parameter's declared range; `where` names it in the message."""
        try:
            for value in (low, high):
                self.check_parameters(self.system.with_parameters({name: value}).parameters)
        except ConfigError as error:
            raise ConfigError(f"{where} = [{low:g}, {high:g}]: {error}") from None

    def check_initialization(
        self, parameters: dict[str, object] | None = None, experiment: Experiment | None = None
    ) -> None:
        """Run the FMUs' initialization with the system's and these "component.parameter" values, and raise ConfigError
        with the reason when one refuses it: the checks an FMU makes that FMI's min/max cannot state (epsilon > 0,
        u_min <= u_max, a step schedule's syntax), before any step and before anything is written."""
        experiment = experiment or self.system.experiment
        settings = self.check_parameters(self.system.with_parameters(parameters or {}).parameters)
        failure = self.initialize(settings, experiment)
        if failure is not None:
            raise ConfigError(f"{failure.component}: {failure.message}")
        self.check_substeps(parameters, experiment)

    def check_substeps(
        self, parameters: dict[str, object] | None = None, experiment: Experiment | None = None, where: str = ""
    ) -> None:
        """Refuse (ConfigError, after `where` when given) a design whose observer FMU would take
        more substeps per communication step than orchestrator.cosim.substeps allows."""
        experiment = experiment or self.system.experiment
        merged = self.system.with_parameters(parameters or {}).parameters
        for name, component in self.components.items():
            values = {v.name: v.start for v in component.md.modelVariables if v.causality == "parameter"}
            model = component.md.coSimulation.modelIdentifier
            check_substeps(model, {**values, **merged.get(name, {})}, experiment.step, f"{where}component {name}")

    # --- running ---------------------------------------------------------------------------

    def run(
        self,
        parameters: dict[str, object] | None = None,
        experiment: Experiment | None = None,
        monitor: Monitor | None = None,
        monitor_every: int = 100,
        stepper: str | None = None,
    ) -> SimulationResult:
        """Reset, apply the system's and these "component.parameter" values, and simulate.

        Bad parameter names or types raise ConfigError before anything runs; a failure of an FMU during the run is
        returned as a failed result. `monitor`, when given, sees the samples recorded so far (a structured array) every
        `monitor_every` recorded rows; a Stop it returns ends the run early with the Stop's status (stopped, or
        diverged) and reason. `stepper` overrides this CoSimulation's stepper for this run."""
        experiment = experiment or self.system.experiment
        settings = self.check_parameters(self.system.merged_parameters(parameters or {}))
        compiled = (resolve_stepper(stepper) if stepper else self.stepper) == "compiled" and not self.fmi3
        started = time.perf_counter()
        recording = self.recorder.recording(experiment)
        failure = self.start(settings, experiment, compiled)
        stepped = stepping = 0.0
        if failure is None:
            step = step_compiled if compiled else step_python
            stepping = time.perf_counter()
            failure = step(self.plan, recording, experiment, monitor, monitor_every)
            stepped = time.perf_counter() - stepping - recording.looking_s  # the steps alone
        return SimulationResult.from_array(
            recording.table[: recording.filled],
            self.recorder.dtype,
            failure=failure,
            wall_time_s=time.perf_counter() - started,
            stepping_time_s=stepped,
            experiment=experiment,
            guids={n: c.md.guid for n, c in self.components.items()},
        )

    def start(self, settings: list, experiment: Experiment, compiled: bool | None = None) -> Failure | None:
        """Bring every instance to the start of a run with these settings (check_parameters'): restore the FMU states
        saved after an initialization with the same settings and experiment (5x faster than reset and initialization
        on the native FMUs), else reset and initialize. The states are saved when a run repeats the previous one's
        settings, where every component can save them: saving costs a tenth of an initialization, wasted on runs that
        never repeat (a tune's). `compiled`: see initialize."""
        key = ([(c.name, setter, vr, value) for c, setter, vr, value in settings], experiment.start, experiment.stop)
        if key == self._saved_for:
            return self._restore(experiment, compiled)
        repeated = key == self._last_start
        self._last_start, self._saved_for = key, None
        failure = self.initialize(settings, experiment, compiled)
        if failure is None and repeated and all(c.can_save for c in self.components.values()):
            for component in self.components.values():
                if component.c_get_state(component.handle, ctypes.byref(component.state)) > 1:
                    return None  # not saved: the next run initializes again
            self._saved_for = key
        return failure

    def _restore(self, experiment: Experiment, compiled: bool | None) -> Failure | None:
        """Every instance back to its state saved after initialization, the outputs read again:
        the run starts as after reset and initialization, in fewer calls."""
        for component in self.components.values():
            component.messages.clear()
            if component.c_set_state(component.handle, component.state) > 1:
                self._saved_for = None
                return component.failure(experiment.start, "fmi2SetFMUstate failed")
        return self._move_initial_values(experiment, False, compiled)

    def _move_initial_values(self, experiment: Experiment, exchange: bool, compiled: bool | None) -> Failure | None:
        """Read every output and, with `exchange`, exchange the values in stepping order
        (Plan.initial_values; through the compiled core where `compiled`, default this
        CoSimulation's stepper): the failure of the first FMU to refuse, or None."""
        compiled = self.stepper == "compiled" if compiled is None else compiled  # a 3.0 system steps in Python
        return self._value_failure(*self.plan.initial_values(exchange, compiled), experiment)

    def _value_failure(self, code: int, k: int, status: int, experiment: Experiment) -> Failure | None:
        """The failure a refused reading (READ_FAILED) or initial exchange of values names, or None."""
        if code == READ_FAILED:
            return self.plan.components[k].failure(experiment.start, "initial fmi2GetReal failed")
        if code == EXCHANGE_FAILED:
            return self.plan.components[k].failure(experiment.start, f"initial exchange: status {STATUS[status]}")
        return None

    def initialize(self, settings: list, experiment: Experiment, compiled: bool | None = None) -> Failure | None:
        """Reset every instance, set up the experiment, set these settings (check_parameters') and initialize: the
        failure of the first FMU to refuse, or None. The values move through the compiled core where `compiled`
        (default: where this CoSimulation steps with it); the calls and the samples are the same either way."""
        compiled = self.stepper == "compiled" if compiled is None else compiled
        reals = all(setter == "setReal" and isinstance(value, float) for _, setter, _, value in settings)
        if compiled and reals and not self.fmi3 and all(c.used for c in self.components.values()):
            return self._initialize_compiled(settings, experiment)
        phase = "reset"
        try:
            for component in self.components.values():
                component.messages.clear()
                if component.used:
                    phase = "reset"
                    component.reset()
                component.used = True
                phase = "setupExperiment"
                component.setup_experiment(experiment.start, experiment.stop)
            for component, setter, vr, value in settings:
                phase = f"{setter} of a parameter"
                component.set_value(setter, vr, value)
            for component in self.components.values():
                phase = "fmi2EnterInitializationMode"
                component.enter_initialization_mode()
        except Exception as error:
            return component.failure(experiment.start, f"{phase} failed: {error}")
        return self._exchange_initial_values(experiment, compiled)

    def _initialize_compiled(self, settings: list, experiment: Experiment) -> Failure | None:
        """initialize's calls, in its order, in one call of the compiled core (reset_initialize: a
        native FMU's reset and initialization in a third of the time), and the same failures: a
        refused call's FMICallException message, a refused initialization's, a refused reading's."""
        for component in self.components.values():
            component.messages.clear()
        position = self.plan.position
        values = [(position[c.name], vr, value) for c, _, vr, value in settings]
        code, k, status = compiled_core().reset_initialize(self.plan, experiment.start, experiment.stop, values)
        if code in INITIALIZATION_CALLS:
            phase, function = INITIALIZATION_CALLS[code]
            component = settings[k][0] if function == "fmi2SetReal" else self.plan.components[k]
            error = FMICallException(function=function, status=status)
            return component.failure(experiment.start, f"{phase} failed: {error}")
        if code == EXIT_REFUSED:
            return self.plan.components[k].failure(experiment.start, f"initialization refused (fmi2{STATUS[status]})")
        return self._value_failure(code, k, status, experiment)

    def _exchange_initial_values(self, experiment: Experiment, compiled: bool | None) -> Failure | None:
        """Initial values, in Initialization Mode (as FMI 2.0 intends, and libcosim and fmpy's
        container do): read all outputs, then exchange in stepping order, so that every FMU
        leaves initialization with its inputs connected (a PID's derivative filter starts on the
        true error) and no buffer holds a previous run's values; then exit initialization."""
        failure = self._move_initial_values(experiment, True, compiled)
        if failure is not None:
            return failure
        for component in self.components.values():
            # fmi2Error with the reason logged (our FMUs, through the shim on linux64); a pythonfmu
            # FMU without it returns fmi2OK, and its Error message logged meanwhile is the refusal.
            status = component.c_exit_initialization(component.handle)
            if status > 1 or any(logged >= 3 for logged, _ in component.messages):
                return component.failure(experiment.start, f"initialization refused (fmi2{STATUS[status]})")
        return self._move_initial_values(experiment, False, compiled)  # the outputs as the FMUs start stepping

    # --- life cycle ----------------------------------------------------------------------

    def close(self) -> None:
        """Free the instances and remove the extracted FMUs."""
        for component in self.components.values():
            with contextlib.suppress(Exception):  # free the others whatever one of them does
                component.free()
        self.components = {}
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_runs(system: SystemDescription) -> None:
    """Load the system and initialize it once, then free it: ConfigError naming what the master
    or an FMU refuses (what an export checks before it writes anything)."""
    CoSimulation(system).close()


def simulate(system: SystemDescription, parameters: dict[str, object] | None = None) -> SimulationResult:
    """Load, run once and close: the convenience path for a single run."""
    with CoSimulation(system) as cosim:
        return cosim.run(parameters)
