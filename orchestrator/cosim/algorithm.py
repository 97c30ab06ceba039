"""The algorithm (libcosim's role): the connections checked, the stepping order, and the one
plan both steppers read, the Python loop and the compiled core.

The plan holds, in stepping order, every component's FMI functions and instance handle, the
value references of its connected Real inputs and of its Real outputs, and where each input's
value comes from. Every output value lives in one float64 array (`values`), every input buffer
in another (`in_val`); the Python loop reads ctypes views into those same arrays, the compiled
core (`orchestrator.cosim._stepper`, C) reads the plan object itself. Gauss-Seidel: each
component takes the newest values; Jacobi: all read `snapshot`, a copy of `values` taken at the
communication point. Both steppers run the same calls in the same order with the same
arithmetic for time, so their samples are bit-identical; a failed call ends a stint with a code
that FAILURES turns into the same message either way.
"""

from __future__ import annotations

import ctypes
import graphlib
import math
import os
import sys
import time
from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.instances import (
    STEPPER_MISSING,
    Component,
    Description,
    compiled_core,
    kind,
    resolve_parameters,
)
from orchestrator.cosim.observers import Monitor, Recording
from orchestrator.cosim.result import Failure
from orchestrator.cosim.system import Connection, Experiment, SystemDescription

STEPPERS = ("compiled", "python")
STEPPER_VARIABLE = "CSTR_COSIM_STEPPER"
# What ended a stint of steps (the compiled core's codes, see _stepper.c): the call that failed
# and whether the failure is dated at the step's start (0) or its end (1).
SET_FAILED, STEP_FAILED, GET_FAILED, NON_FINITE = 1, 2, 3, 4
WATCH_VERDICTS = (PRUNED, DIVERGED) = (5, 6)  # a Watch's verdicts (observers.Watch)
FAILURES = {SET_FAILED: ("fmi2SetReal failed", 0), STEP_FAILED: ("fmi2DoStep failed", 0)}
FAILURES |= {GET_FAILED: ("fmi2GetReal failed", 1)}
READ_FAILED, EXCHANGE_FAILED = 1, 2  # what refused in initialization's moves of values (_stepper.c)
# What refused in the compiled reset and initialization (_stepper.c's reset_initialize), as
# CoSimulation.initialize names the phase: (code, phase, FMI function).
INITIALIZATION_CALLS = {3: ("reset", "fmi2Reset"), 4: ("setupExperiment", "fmi2SetupExperiment")}
INITIALIZATION_CALLS |= {5: ("setReal of a parameter", "fmi2SetReal")}
INITIALIZATION_CALLS |= {6: ("fmi2EnterInitializationMode", "fmi2EnterInitializationMode")}
EXIT_REFUSED = 7
_said_python_loop = False


def compiled_stepper_available() -> bool:
    """Whether the compiled stepping core was built with this installation."""
    return compiled_core() is not None


def resolve_stepper(stepper: str | None = None) -> str:
    """The stepper to use: the one asked for, else $CSTR_COSIM_STEPPER, else the compiled core
    where it was built. Asking for the compiled core where it is missing is a ConfigError; falling
    back to the Python loop by default is said once per process on stderr."""
    global _said_python_loop
    asked = stepper or os.environ.get(STEPPER_VARIABLE) or None
    if asked is not None and asked not in STEPPERS:
        where = "stepper" if stepper else f"${STEPPER_VARIABLE}"
        raise ConfigError(f"{where} = {asked!r} must be one of {', '.join(STEPPERS)}")
    if asked == "compiled" and not compiled_stepper_available():
        raise ConfigError(
            f"the compiled stepping core is not built ({STEPPER_MISSING}); reinstall with a C "
            f"compiler (pip install -e .) or use the Python loop (--stepper python)"
        )
    if asked is None and not compiled_stepper_available():
        if not _said_python_loop:
            print(
                f"note: the compiled stepping core is not built ({STEPPER_MISSING}); stepping with the Python loop",
                file=sys.stderr,
            )
            _said_python_loop = True
        return "python"
    return asked or "compiled"


def check_connections(components: Mapping[str, Description], connections: list[Connection]) -> dict:
    """Refuse a connection between unknown components or variables, from a non-output, into a
    non-input, not Real, or into an input fed twice; and an unconnected input without a start
    value. Returns the fed inputs: (component, input) -> the connection feeding it."""
    fed: dict[tuple[str, str], str] = {}
    for connection in connections:
        for who in (connection.src, connection.dst):
            if who not in components:
                raise ConfigError(
                    f"connection {connection}: no component named {who!r} (components: {', '.join(components)})"
                )
        out = components[connection.src].variable(connection.output, f"source of {connection}")
        inp = components[connection.dst].variable(connection.input, f"target of {connection}")
        if out.causality != "output":
            raise ConfigError(
                f"connection {connection}: {connection.src}.{connection.output} is a {out.causality}, not an output"
            )
        if inp.causality != "input":
            raise ConfigError(
                f"connection {connection}: {connection.dst}.{connection.input} is "
                f"{'an' if inp.causality == 'output' else 'a'} {inp.causality}, not an input"
            )
        if kind(out) != "Real" or kind(inp) != "Real":
            raise ConfigError(f"connection {connection}: only Real connections are supported")
        key = (connection.dst, connection.input)
        if key in fed:
            raise ConfigError(f"{connection.dst}.{connection.input} is fed twice: by {fed[key]} and {connection}")
        fed[key] = str(connection)
    for component in components.values():
        for v in component.md.modelVariables:
            if v.causality == "input" and (component.name, v.name) not in fed and v.start is None:
                raise ConfigError(f"input {component.name}.{v.name} is not connected and has no start value")
    return fed


def check_algebraic_loops(components: Mapping[str, Description], connections: list[Connection]) -> None:
    """Refuse a cycle of direct-feedthrough connections (an algebraic loop), naming it."""
    variable_graph: graphlib.TopologicalSorter[str] = graphlib.TopologicalSorter()
    for c in connections:
        variable_graph.add(f"{c.dst}.{c.input}", f"{c.src}.{c.output}")
    for component in components.values():
        for output, inputs in component.feedthrough.items():
            for i in inputs:
                variable_graph.add(f"{component.name}.{output}", f"{component.name}.{i}")
    try:
        variable_graph.prepare()
    except graphlib.CycleError as error:
        loop = " -> ".join(error.args[1])
        raise ConfigError(f"algebraic loop of direct-feedthrough connections: {loop}") from None


def stepping_order(components: Mapping[str, Description], connections: list[Connection]) -> list[str]:
    """Gauss-Seidel order: direct-feedthrough edges first (a cycle among them is an algebraic
    loop, refused), then other connections where they add no cycle, ties by declaration."""
    check_algebraic_loops(components, connections)
    names = list(components)
    successors: dict[str, set[str]] = {n: set() for n in names}

    def reaches(a: str, b: str) -> bool:
        stack, seen = [a], set()
        while stack:
            n = stack.pop()
            if n == b:
                return True
            if n not in seen:
                seen.add(n)
                stack.extend(successors[n])
        return False

    feedthrough = [c for c in connections if components[c.src].feedthrough.get(c.output) and c.src != c.dst]
    delayed = [c for c in connections if c not in feedthrough and c.src != c.dst]
    for c in feedthrough:
        successors[c.src].add(c.dst)
    for c in delayed:
        if not reaches(c.dst, c.src):
            successors[c.src].add(c.dst)
    graph = graphlib.TopologicalSorter({n: {m for m in names if n in successors[m]} for n in names})
    graph.prepare()
    order = []
    while graph.is_active():
        ready = sorted(graph.get_ready(), key=names.index)
        order.extend(ready)
        graph.done(*ready)
    return order


@dataclass(frozen=True)
class Structure:
    """A system checked against its FMUs' model descriptions, before any instance is made: the
    descriptions, the fed inputs ((component, input) -> connection) and the stepping order."""

    system: SystemDescription
    components: dict[str, Description]
    fed: dict[tuple[str, str], str]
    order: list[str]

    def check_parameters(self, parameters: dict[str, dict[str, object]], ranges: bool = True) -> list:
        """The values resolved for the FMUs, or ConfigError (see instances.resolve_parameters)."""
        return resolve_parameters(self.components, self.fed, parameters, ranges)


def check_structure(system: SystemDescription) -> Structure:
    """Read every FMU's description and check the system against them (names, causalities,
    unconnected inputs, algebraic loops): what importing a system checks, without instances."""
    components = {name: Description(name, Path(path)) for name, path in system.components.items()}
    fed = check_connections(components, system.connections)
    return Structure(system, components, fed, stepping_order(components, system.connections))


class Call(NamedTuple):
    """One component's share of a step in the Python loop, its FMI functions and buffers bound
    once. The loop unpacks it like a tuple: attribute look-ups there would cost more than the
    work between the FMI calls."""

    set_real: Callable
    get_real: Callable
    do_step: Callable
    handle: object
    in_vr: ctypes.Array
    in_val: ctypes.Array
    n_in: int
    out_vr: ctypes.Array
    out_val: ctypes.Array
    n_out: int
    transfers: tuple  # (input position, source buffer, index in it)
    component: int  # the position in the plan


def _address(function) -> int:
    """A ctypes function's address, for the compiled core to call."""
    return ctypes.cast(function, ctypes.c_void_p).value or 0


def _view(array: np.ndarray, ctype, start: int, stop: int) -> ctypes.Array:
    """A ctypes array over array[start:stop], sharing its memory."""
    return (ctype * int(stop - start)).from_buffer(array, int(start) * array.itemsize)


class Plan:
    """The stepping plan of a system (see the module's docstring): flat arrays the compiled
    core reads, and the Python loop's calls bound to views of the same arrays."""

    def __init__(self, components: list[Component], fed: Container[tuple[str, str]], connections: list[Connection]):
        self.components = tuple(components)
        outs = [[v for v in c.md.modelVariables if v.causality == "output" and kind(v) == "Real"] for c in components]
        ins = [
            [v for v in c.md.modelVariables if v.causality == "input" and kind(v) == "Real" and (c.name, v.name) in fed]
            for c in components
        ]
        self.inputs = [[v.name for v in vs] for vs in ins]
        self.outputs = [[v.name for v in vs] for vs in outs]
        self.in_start = np.cumsum([0] + [len(vs) for vs in ins]).astype(np.int64)
        self.out_start = np.cumsum([0] + [len(vs) for vs in outs]).astype(np.int64)
        self.in_vr = np.array([v.valueReference for vs in ins for v in vs], dtype=np.uint32)
        self.out_vr = np.array([v.valueReference for vs in outs for v in vs], dtype=np.uint32)
        self.in_val = np.zeros(len(self.in_vr))
        self.values = np.zeros(len(self.out_vr))  # every Real output: a recorded row is one take
        self.snapshot = np.zeros_like(self.values)  # Jacobi's copy of the values at a communication point
        self.names = [f"{c.name}.{o}" for c, names in zip(components, self.outputs, strict=True) for o in names]
        self.owner = [k for k, names in enumerate(self.outputs) for _ in names]  # each value's component
        pairs = [(c.name, o) for c, names in zip(components, self.outputs, strict=True) for o in names]
        self.index = {pair: k for k, pair in enumerate(pairs)}  # (component, output) -> its index in values
        position = {c.name: k for k, c in enumerate(components)}
        self.in_source = np.zeros(len(self.in_vr), dtype=np.int64)  # the index in `values` feeding each input
        for c in connections:
            k = position[c.dst]
            self.in_source[self.in_start[k] + self.inputs[k].index(c.input)] = self.index[(c.src, c.output)]
        self.functions = np.array(
            [[0 if c.fmi3 else _address(f) for f in (c.c_set_real, c.c_get_real, c.c_do_step)] for c in components],
            dtype=np.uint64,
        ).reshape(len(components), 3)  # FMI 3.0: Python wrappers, which the compiled core cannot call
        self.handles = np.array([c.handle for c in components], dtype=np.uint64)
        self.position = position  # a component's position in stepping order, by name
        # The compiled reset and initialization's calls (FMI 2.0 only) and each instance's logger target.
        self.init_functions = np.array(
            [[0] * 4 if c.fmi3 else [_address(f) for f in c.c_initialization] for c in components], dtype=np.uint64
        ).reshape(len(components), 4)
        self.targets = np.array([c.log_target for c in components], dtype=np.uint64)
        self._bound = {jacobi: tuple(self._bind(k, jacobi) for k in range(len(components))) for jacobi in (False, True)}

    def _bind(self, k: int, jacobi: bool) -> Call:
        """Component k's call on views of the plan's arrays; with `jacobi` its inputs read the snapshot."""
        c = self.components[k]
        i0, i1, o0, o1 = self.in_start[k], self.in_start[k + 1], self.out_start[k], self.out_start[k + 1]
        source = _view(self.snapshot if jacobi else self.values, ctypes.c_double, 0, len(self.values))
        transfers = tuple((i - i0, source, int(self.in_source[i])) for i in range(i0, i1))
        in_vr, in_val = _view(self.in_vr, ctypes.c_uint, i0, i1), _view(self.in_val, ctypes.c_double, i0, i1)
        out_vr, out_val = _view(self.out_vr, ctypes.c_uint, o0, o1), _view(self.values, ctypes.c_double, o0, o1)
        n_in, n_out = int(i1 - i0), int(o1 - o0)
        return Call(
            c.c_set_real, c.c_get_real, c.c_do_step, c.handle, in_vr, in_val, n_in, out_vr, out_val, n_out, transfers, k
        )

    def calls(self, jacobi: bool = False) -> tuple[Call, ...]:
        """The Python loop's calls in stepping order, bound to the components' FMI functions as
        they are now; with `jacobi` the inputs read the snapshot."""
        return tuple(
            call._replace(set_real=c.c_set_real, get_real=c.c_get_real, do_step=c.c_do_step)
            for c, call in zip(self.components, self._bound[jacobi], strict=True)
        )

    def read_outputs(self) -> int | None:
        """fmi2GetReal of every output into `values`; the position of a component refusing it."""
        for c, call in zip(self.components, self._bound[False], strict=True):
            if c.c_get_real(c.handle, call.out_vr, call.n_out, call.out_val) > 1:
                return call.component
        return None

    def initial_values(self, exchange: bool, compiled: bool) -> tuple[int, int, int]:
        """Initialization's moves of values: read every output (read_outputs) and, with `exchange`,
        exchange them in stepping order (exchange). Returns (0, -1, 0), or (READ_FAILED or
        EXCHANGE_FAILED, the position of the component refusing, its status). With `compiled`
        the compiled core makes the same calls in the same order (one call, not ten from Python)."""
        if compiled:
            return compiled_core().initial_exchange(self, exchange)
        refused = self.read_outputs()
        if refused is not None:
            return READ_FAILED, refused, 3
        for k in range(len(self.components) if exchange else 0):
            status = self.exchange(k)
            if status > 1:
                return EXCHANGE_FAILED, k, status
        return 0, -1, 0

    def exchange(self, k: int) -> int:
        """Set component k's inputs from the values and read its outputs; the worst status."""
        c, call = self.components[k], self._bound[False][k]
        for position, source, index in call.transfers:
            call.in_val[position] = source[index]
        status = 0
        if call.n_in:
            status = c.c_set_real(c.handle, call.in_vr, call.n_in, call.in_val)
        return max(status, c.c_get_real(c.handle, call.out_vr, call.n_out, call.out_val))

    def failure(self, code: int, component: int, t: float, h: float, index: int) -> Failure:
        """The failed-run record of a stint that ended with `code` at step time t (FAILURES)."""
        if code == NON_FINITE:
            owner = self.components[self.owner[index]]
            return owner.failure(t + h, f"{self.names[index]} became non-finite ({float(self.values[index])!r})")
        what, late = FAILURES[code]
        return self.components[component].failure(t + late * h, what)


class Stint(NamedTuple):
    """Which steps the compiled core runs: steps k0 .. k1 - 1 from time t0 at step h, recording
    a row every `every` steps into rows[row:], returning when row reaches row_stop."""

    t0: float
    h: float
    k0: int
    k1: int
    every: int
    jacobi: bool
    row: int
    row_stop: int


def step_python(plan: Plan, recording: Recording, experiment: Experiment, monitor: Monitor | None, every: int):
    """The hot loop in Python; every `every` recorded rows the monitor sees the samples so far.
    Returns a failure or None; the rows recorded until then are in `recording` either way."""
    rows = [[experiment.start, *plan.values.tolist()]]  # time and every output, appended as recorded
    failure = _python_loop(plan, rows, recording, experiment, monitor, every)
    recording.take(rows)
    return failure


def _python_loop(plan: Plan, rows: list, recording: Recording, experiment: Experiment, monitor, every: int):
    h, t0, record_every = experiment.step, experiment.start, experiment.record_every
    jacobi = experiment.algorithm == "jacobi"
    calls = plan.calls(jacobi)
    values, snapshot, size = plan.values, plan.snapshot.ctypes.data, plan.values.nbytes
    live = values.ctypes.data
    snapshot_of_values, append = values.tolist, rows.append
    for k in range(experiment.n_steps):
        t = t0 + k * h
        if jacobi:
            ctypes.memmove(snapshot, live, size)
        for set_real, get_real, do_step, handle, in_vr, in_val, n_in, out_vr, out_val, n_out, transfers, c in calls:
            for position, source, index in transfers:
                in_val[position] = source[index]
            if n_in and set_real(handle, in_vr, n_in, in_val) > 1:
                return plan.failure(SET_FAILED, c, t, h, -1)
            if do_step(handle, t, h, 1) > 1:
                return plan.failure(STEP_FAILED, c, t, h, -1)
            if get_real(handle, out_vr, n_out, out_val) > 1:
                return plan.failure(GET_FAILED, c, t, h, -1)
        if (k + 1) % record_every == 0:
            row = snapshot_of_values()
            total = sum(row)
            if total - total != 0.0:  # NaN or inf: a value an FMU did not flag itself; not kept
                bad = [i for i, v in enumerate(row) if not math.isfinite(v)]
                if bad:
                    return plan.failure(NON_FINITE, -1, t, h, bad[0])
            row.insert(0, t0 + (k + 1) * h)
            append(row)
            if monitor is not None and len(rows) % every == 0:
                looked = time.perf_counter()
                recording.take(rows)
                stop = monitor(recording.samples())
                recording.looking_s += time.perf_counter() - looked
                if stop is not None:
                    return stop.failure(rows[-1][0])
    return None


def step_compiled(plan: Plan, recording: Recording, experiment: Experiment, monitor: Monitor | None, every: int):
    """The hot loop in C (_stepper.c): the same steps, rows and failures as step_python. A
    monitor with a Watch is looked at by the core itself, in one call for the whole run; another
    monitor runs the loop in stints of `every` rows and is called between them, where the Python
    loop calls it. Returns a failure or None."""
    h, t0, n_steps = experiment.step, experiment.start, experiment.n_steps
    jacobi = experiment.algorithm == "jacobi"
    rows = recording.full_rows(1 + len(plan.values))
    rows[0, 0], rows[0, 1:] = t0, plan.values
    watch = getattr(monitor, "watch", None)
    if watch is not None:
        return _step_watched(plan, recording, experiment, monitor, every, rows)
    k, row = 0, 1
    while True:
        stop = len(rows) if monitor is None else min(len(rows), (row // every + 1) * every)
        stint = Stint(t0, h, k, n_steps, experiment.record_every, jacobi, row, stop)
        k, row, code, failed, index, *_ = compiled_core().run(plan, rows, stint)
        recording.take(rows[:row])
        if code:
            return plan.failure(code, failed, t0 + k * h, h, index)
        if monitor is not None and row == stop and row % every == 0:
            looked = time.perf_counter()
            verdict = monitor(recording.samples())
            recording.looking_s += time.perf_counter() - looked
            if verdict is not None:
                return verdict.failure(float(rows[row - 1, 0]))
        if k >= n_steps:
            return None


def _step_watched(plan: Plan, recording: Recording, experiment: Experiment, monitor, every: int, rows: np.ndarray):
    """step_compiled's run under a Watch: one call, the core looking every `every` rows as the
    monitor would; the core leaves J's three integrals over the rows recorded in monitor.integrals."""
    looks = (every, *monitor.watch)  # run's watch argument: the look interval, then the Watch's fields in order
    h, jacobi = experiment.step, experiment.algorithm == "jacobi"
    stint = Stint(experiment.start, h, 0, experiment.n_steps, experiment.record_every, jacobi, 1, len(rows))
    k, row, code, failed, index, J, looking_s, monitor.integrals = compiled_core().run(plan, rows, stint, looks)
    recording.take(rows[:row])
    recording.looking_s += looking_s
    if code in WATCH_VERDICTS:
        return monitor.stopped(code, J).failure(float(rows[row - 1, 0]))
    if code:
        return plan.failure(code, failed, experiment.start + k * h, h, index)
    return None
