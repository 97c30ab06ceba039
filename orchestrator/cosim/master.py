"""The fmpy-based co-simulation master: build a system once, run it many times.

Roles, as in libcosim: `CoSimulation` owns the FMU instances and time; the stepping order is
derived from the connections and the FMUs' ModelStructure; recording is a preallocated array.

Building checks the system against the FMUs (names, causalities, unconnected inputs, algebraic
loops) and raises ConfigError naming the component and variable. Each FMU is extracted (what
runs here) and instantiated once; every run resets the instances, sets the run's parameters (or,
repeating saved settings, restores the FMU states saved after initialization) and steps with
fmpy's raw FMI functions on preallocated ctypes buffers: one fmi2SetReal, one fmi2DoStep and
one fmi2GetReal per component per step. A run that fails returns a failed SimulationResult with
the samples up to then; it never raises.

Two steppers run that loop and give bit-identical samples: the compiled core
(`orchestrator.cosim._stepper`, C, calling the FMUs' functions through the pointers fmpy loaded,
without the GIL) and the Python loop it replaces. The default is the compiled one where it was
built, else the Python loop (said once); `CoSimulation(stepper=...)` or the environment variable
CSTR_COSIM_STEPPER ("compiled" or "python", inherited by worker processes) choose.

FMI 3.0 co-simulation FMUs run too, alone or beside 2.0 ones (fmpy's FMU3Slave; fmi3SetFloat64,
fmi3DoStep and fmi3GetFloat64 behind the same calls as the 2.0 functions, their Float64 and Int32
variables taken as Real and Integer). The compiled core calls FMI 2.0 functions only: a system
with a 3.0 component steps with the Python loop, whichever stepper is asked for.
"""

from __future__ import annotations

import contextlib
import ctypes
import graphlib
import itertools
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from fmpy import read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
)
from fmpy.fmi3 import FMU3Slave
from fmpy.model_description import ScalarVariable

from fmus.archive import ArchiveError, check_archive, extract
from fmus.components.problem import Roles
from fmus.components.slaves import value_range
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.result import Failure, RunStatus, SimulationResult, Stop
from orchestrator.cosim.substeps import check_substeps
from orchestrator.cosim.system import Experiment, SystemDescription, split_name

try:
    from orchestrator.cosim import _stepper  # type: ignore[attr-defined]  # the C extension, no stub
except ImportError as _missing:  # built by the install where a C compiler is there
    _stepper, _STEPPER_MISSING = None, f"{type(_missing).__name__}: {_missing}"

STEPPERS = ("compiled", "python")
STEPPER_VARIABLE = "CSTR_COSIM_STEPPER"
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_said_python_loop = False


def compiled_stepper_available() -> bool:
    """Whether the compiled stepping core was built with this installation."""
    return _stepper is not None


def resolve_stepper(stepper: str | None = None) -> str:
    """The stepper to use: the one asked for, else $CSTR_COSIM_STEPPER, else the compiled core
    where it was built. Asking for the compiled core where it is missing is a ConfigError; falling
    back to the Python loop by default is said once per process on stderr."""
    global _said_python_loop
    asked = stepper or os.environ.get(STEPPER_VARIABLE) or None
    if asked is not None and asked not in STEPPERS:
        where = "stepper" if stepper else f"${STEPPER_VARIABLE}"
        raise ConfigError(f"{where} = {asked!r} must be one of {', '.join(STEPPERS)}")
    if asked == "compiled" and _stepper is None:
        raise ConfigError(
            f"the compiled stepping core is not built ({_STEPPER_MISSING}); reinstall with a C "
            f"compiler (pip install -e .) or use the Python loop (--stepper python)"
        )
    if asked is None and _stepper is None:
        if not _said_python_loop:
            print(
                f"note: the compiled stepping core is not built ({_STEPPER_MISSING}); stepping with the Python loop",
                file=sys.stderr,
            )
            _said_python_loop = True
        return "python"
    return asked or "compiled"


_SETTERS = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}
_SETTERS |= {"Float64": "setFloat64", "Int32": "setInt32"}
_FMI2_KINDS = {"Float64": "Real", "Int32": "Integer"}  # the FMI 3.0 types our FMI 2.0 logic handles
# The 2.0 calls a failure names, as a 3.0 component's failure names them.
_FMI3_CALLS = {
    "fmi2SetReal": "fmi3SetFloat64",
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetFMUstate": "fmi3SetFMUState",
    "fmi2": "fmi3",
}


def kind(variable: ScalarVariable) -> str:
    """The variable's type in FMI 2.0's words: Real, Integer, Boolean or String (3.0's Float64 and
    Int32 are Real and Integer)."""
    return _FMI2_KINDS.get(variable.type, variable.type)


class Component:
    """One FMU instance: its model description, raw FMI functions and value buffers."""

    def __init__(self, name: str, path: Path, unzip_root: Path):
        if path.is_dir():
            raise ConfigError(f"component {name}: {path} is a folder, not an FMU (a .fmu archive)")
        if not path.is_file():
            raise ConfigError(f"component {name}: FMU {path} not found (run `orchestrator build`?)")
        entries = _check_archive(name, path)
        try:
            self.md = read_model_description(str(path), validate=False)
        except Exception as error:  # fmpy raises several kinds for a broken archive
            raise ConfigError(f"component {name}: cannot read {path}: {type(error).__name__}: {error}") from None
        if self.md.coSimulation is None:
            raise ConfigError(
                f"component {name}: {path} has no co-simulation interface; only FMI 2.0 and 3.0 "
                f"co-simulation FMUs are supported"
            )
        from fmpy import platform as fmi2_platform
        from fmpy import platform_tuple, sharedLibraryExtension

        self.fmi3 = self.md.fmiVersion == "3.0"
        platform = platform_tuple if self.fmi3 else fmi2_platform

        binary = f"binaries/{platform}/{self.md.coSimulation.modelIdentifier}{sharedLibraryExtension}"
        if binary not in entries:
            raise ConfigError(f"component {name}: {path} has no binary for this platform ({binary})")
        self.name, self.path = name, path
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        # Only what runs here: the other platforms' binaries, sources/ and documentation/ were
        # half of a fresh load (the whole folder of this platform: a binary may load a neighbour).
        runs_here = ("resources/", f"binaries/{platform}/")
        try:
            self.unzip_dir = extract(
                path,
                unzip_root / name,
                keep=lambda entry: entry == "modelDescription.xml" or entry.startswith(runs_here),
            )
        except ArchiveError as error:
            raise ConfigError(f"component {name}: {error}") from None
        self.fmu = (FMU3Slave if self.fmi3 else FMU2Slave)(
            guid=self.md.guid,
            unzipDirectory=self.unzip_dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.callbacks = None if self.fmi3 else _callbacks(self.messages)
        if self.fmi3:
            self.fmu.instantiate(loggingOn=True, logMessage=self._log)
            self._fmi3_functions()
        else:
            self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
            functions = self.fmu._functions  # fmpy's ctypes functions, without its Python wrappers
            self.c_set_real = functions["fmi2SetReal"]
            self.c_get_real = functions["fmi2GetReal"]
            self.c_do_step = functions["fmi2DoStep"]
            self.c_exit_initialization = functions["fmi2ExitInitializationMode"]
            self.c_get_state, self.c_set_state = functions["fmi2GetFMUstate"], functions["fmi2SetFMUstate"]
            self.c_free_state = functions["fmi2FreeFMUstate"]
        self.handle = self.fmu.component
        self.used = False
        self.can_save = bool(self.md.coSimulation.canGetAndSetFMUstate)
        self.state = fmi2FMUstate()  # the state saved after the last initialization (NULL until then)
        self.experiment = (0.0, 0.0)  # a 3.0 FMU's start and stop, given at initialization
        # Outputs: a variable depends on the inputs its ModelStructure lists (all, when unknown).
        inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.feedthrough = {}
        listed = {u.variable.name: u for u in self.md.outputs}
        for v in self.md.modelVariables:
            if v.causality == "output":
                unknown = listed.get(v.name)
                deps = None if unknown is None else unknown.dependencies
                self.feedthrough[v.name] = inputs if deps is None else [d.name for d in deps if d.causality == "input"]

    def _log(self, environment, status, category, message) -> None:
        """The FMI 3.0 logger: the message is formatted already."""
        self.messages.append((status, message.decode("utf-8", "replace") if message else ""))

    def _fmi3_functions(self) -> None:
        """The 3.0 functions behind the 2.0 calls the master makes (value references and values
        in the same buffers; nValues is nValueReferences, our variables being scalars)."""
        functions = self.fmu._functions
        set_real, get_real, do_step = functions["fmi3SetFloat64"], functions["fmi3GetFloat64"], functions["fmi3DoStep"]
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        out = (*(ctypes.byref(flag) for flag in flags), ctypes.byref(last))
        self.c_set_real = lambda handle, vr, n, values: set_real(handle, vr, n, values, n)
        self.c_get_real = lambda handle, vr, n, values: get_real(handle, vr, n, values, n)
        self.c_do_step = lambda handle, t, h, no_set: do_step(handle, t, h, no_set, *out)
        self.c_exit_initialization = functions["fmi3ExitInitializationMode"]
        self.c_get_state, self.c_set_state = functions["fmi3GetFMUState"], functions["fmi3SetFMUState"]
        self.c_free_state = functions["fmi3FreeFMUState"]

    def setup_experiment(self, start: float, stop: float) -> None:
        """fmi2SetupExperiment; a 3.0 FMU takes start and stop at enter_initialization_mode."""
        if self.fmi3:
            self.experiment = (start, stop)
        else:
            self.fmu.setupExperiment(startTime=start, stopTime=stop)

    def enter_initialization_mode(self) -> None:
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=self.experiment[0], stopTime=self.experiment[1])
        else:
            self.fmu.enterInitializationMode()

    def variable(self, name: str, what: str):
        try:
            return self.variables[name]
        except KeyError:
            raise ConfigError(f"component {self.name} has no variable {name!r} ({what})") from None

    def last_message(self) -> str:
        """The latest message the FMU logged at Warning level or worse."""
        for status, message in reversed(self.messages):
            if status >= 1:
                return message
        return ""

    def free(self) -> None:
        """Terminate and free the instance, but keep its shared library loaded.

        fmpy's freeInstance also unloads the library (dlclose). A pythonfmu library embeds
        Python objects and state in the host interpreter; unloading it under a live interpreter
        once aborted a process at exit with heap corruption, so it stays mapped until exit.
        """
        with contextlib.suppress(Exception):  # an instance that failed may refuse to terminate
            self.fmu.terminate()
        if self.state:
            self.c_free_state(self.handle, ctypes.byref(self.state))
        if self.callbacks is None:  # FMI 3.0
            self.fmu.fmi3FreeInstance(self.fmu.component)
        else:
            self.fmu.fmi2FreeInstance(self.fmu.component)
            _MESSAGES.pop(self.callbacks.key, None)


def _check_archive(name: str, path: Path) -> list[str]:
    """Refuse, before anything is extracted, an FMU that is no zip, whose entries escape its
    folder or exceed the archive limits (fmus.archive), that lacks a modelDescription.xml or is
    not FMI 2.0 or 3.0; return its entry names."""
    import zipfile
    from xml.etree import ElementTree

    try:
        with zipfile.ZipFile(path) as archive:
            entries = [info.filename for info in check_archive(archive, str(path))]
            description = archive.read("modelDescription.xml") if "modelDescription.xml" in entries else None
    except zipfile.BadZipFile:
        raise ConfigError(f"component {name}: {path} is not a zip archive, so not an FMU") from None
    except ArchiveError as error:
        raise ConfigError(f"component {name}: {error}") from None
    if description is None:
        raise ConfigError(f"component {name}: {path} has no modelDescription.xml")
    try:
        version = ElementTree.fromstring(description).get("fmiVersion")
    except ElementTree.ParseError as error:
        raise ConfigError(f"component {name}: cannot read {path}: malformed modelDescription.xml: {error}") from None
    if version not in ("2.0", "3.0"):
        raise ConfigError(
            f"component {name}: {path} is FMI {version}; only FMI 2.0 and 3.0 co-simulation FMUs are supported"
        )
    return entries


class _LoggerTarget(ctypes.Structure):
    """Where the compiled logger proxy sends an instance's formatted messages (see _stepper.c)."""

    _fields_ = [("target", ctypes.c_void_p), ("environment", ctypes.c_void_p)]


_FormattedLogger = ctypes.CFUNCTYPE(
    None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p
)

# One logger for the process, never freed, and a key per instance (its componentEnvironment) that
# routes the instance's messages to its own list. Not fmpy's addLoggerProxy: that proxy keeps one
# process-wide Python logger, the latest registered by anyone (fmpy.simulate_fmu in the same
# process too), so a plant's messages landed in the observer's list, and a logger freed with its
# CoSimulation crashed the process when another instance logged.
_MESSAGES: dict[int, list] = {}
_TARGETS: dict[int, _LoggerTarget] = {}  # kept for the life of the process: an FMU holds their address
_KEYS = itertools.count(1)


def _log(env, instance, status, category, message) -> None:
    messages = _MESSAGES.get(env or 0)
    if messages is not None:
        messages.append((status, message.decode("utf-8", "replace") if message else ""))


_LOGGER = fmi2CallbackLoggerTYPE(_log)  # without the compiled core: the printf format alone
_FORMATTED = _FormattedLogger(_log)  # the compiled proxy's target: the formatted message


def _callbacks(messages: list) -> fmi2CallbackFunctions:
    """FMI callbacks whose logger appends (status, message) to `messages`.

    With the compiled core the logger is its proxy, which formats the printf-style message with
    its arguments (a native FMU logs "%s" and its text) and calls the process's logger with this
    instance's key. Without it the logger reads the fixed arguments only: the format, which for
    pythonfmu FMUs is the message itself (pythonfmu passes its text with no arguments).
    """
    key = next(_KEYS)  # never reused: an FMU may hold its target's address for as long as it lives
    _MESSAGES[key] = messages
    callbacks = fmi2CallbackFunctions()
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    if _stepper is None:
        callbacks.logger = _LOGGER
        callbacks.componentEnvironment = key
    else:
        _TARGETS[key] = target = _LoggerTarget(ctypes.cast(_FORMATTED, ctypes.c_void_p), key)
        callbacks.logger = ctypes.cast(ctypes.c_void_p(_stepper.logger_proxy_address()), fmi2CallbackLoggerTYPE)
        callbacks.componentEnvironment = ctypes.addressof(target)
    callbacks.key = key  # which list Component.free unregisters
    return callbacks


@dataclass
class _Plan:
    """Per-component stepping data: buffers and the transfers into its inputs."""

    component: Component
    in_vr: ctypes.Array
    in_val: ctypes.Array
    out_vr: ctypes.Array
    out_val: ctypes.Array
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    transfers: list = field(default_factory=list)  # (input position, source out_val, source position)


class _Step(NamedTuple):
    """One component's share of a step in the Python loop, its FMI functions and buffers bound
    once per run. The loop unpacks it like a tuple: attribute look-ups there would cost more
    than the work between the FMI calls."""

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
    transfers: tuple  # (input position, source buffer, source position)
    plan: _Plan


@dataclass
class _Packed:
    """The stepping plan as flat arrays, for the compiled core (see _stepper.c)."""

    functions: np.ndarray  # uint64 [component][set, get, doStep]
    in_start: np.ndarray  # int64 [components + 1]: each component's first input
    in_vr: np.ndarray  # uint32 [inputs]
    in_source: np.ndarray  # int64 [inputs]: the index in `values` that feeds each input
    out_start: np.ndarray  # int64 [components + 1]: each component's first output in `values`
    out_vr: np.ndarray  # uint32 [outputs]
    snapshot: np.ndarray  # float64 [outputs]: Jacobi's copy of the values at a communication point


class CoSimulation:
    """A system loaded once and run many times with different parameters."""

    def __init__(self, system: SystemDescription, stepper: str | None = None):
        self.system = system
        self.stepper = resolve_stepper(stepper)
        self._tmp = Path(tempfile.mkdtemp(prefix="cstr_cosim_"))
        self.components: dict[str, Component] = {}
        self._last_start: tuple | None = None  # the settings and experiment of the last run's start
        self._saved_for: tuple | None = None  # those the saved FMU states start, once saved
        try:
            for name, path in system.components.items():
                self.components[name] = Component(name, Path(path), self._tmp)
            self.fmi3 = any(c.fmi3 for c in self.components.values())
            if self.fmi3:
                self.stepper = "python"  # the compiled core calls FMI 2.0 functions only
            self._check_connections()
            self.order = self._stepping_order()
            self._build_plans()
            self.check_roles()
            self.check_initialization()
        except BaseException:
            self.close()
            raise

    # --- building ------------------------------------------------------------------------

    def _check_connections(self) -> None:
        fed: dict[tuple[str, str], str] = {}
        for connection in self.system.connections:
            for who in (connection.src, connection.dst):
                if who not in self.components:
                    raise ConfigError(
                        f"connection {connection}: no component named {who!r} "
                        f"(components: {', '.join(self.components)})"
                    )
            out = self.components[connection.src].variable(connection.output, f"source of {connection}")
            inp = self.components[connection.dst].variable(connection.input, f"target of {connection}")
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
        for component in self.components.values():
            for v in component.md.modelVariables:
                if v.causality == "input" and (component.name, v.name) not in fed and v.start is None:
                    raise ConfigError(f"input {component.name}.{v.name} is not connected and has no start value")
        self.fed = fed

    def _stepping_order(self) -> list[str]:
        """Gauss-Seidel order: direct-feedthrough edges first (a cycle among them is an
        algebraic loop), then other connections where they add no cycle, ties by declaration."""
        variable_graph: graphlib.TopologicalSorter[str] = graphlib.TopologicalSorter()
        for c in self.system.connections:
            variable_graph.add(f"{c.dst}.{c.input}", f"{c.src}.{c.output}")
        for component in self.components.values():
            for output, inputs in component.feedthrough.items():
                for i in inputs:
                    variable_graph.add(f"{component.name}.{output}", f"{component.name}.{i}")
        try:
            variable_graph.prepare()
        except graphlib.CycleError as error:
            loop = " -> ".join(error.args[1])
            raise ConfigError(f"algebraic loop of direct-feedthrough connections: {loop}") from None

        names = list(self.components)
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

        feedthrough = [
            c for c in self.system.connections if self.components[c.src].feedthrough.get(c.output) and c.src != c.dst
        ]
        delayed = [c for c in self.system.connections if c not in feedthrough and c.src != c.dst]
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

    def _build_plans(self) -> None:
        outputs = {}
        self.plans: list[_Plan] = []
        real_outputs = {
            name: [v for v in self.components[name].md.modelVariables if v.causality == "output" and kind(v) == "Real"]
            for name in self.order
        }
        # Every component's output buffer is a ctypes view into one numpy array, so that a
        # recorded row is a single numpy take, not a Python loop.
        real_inputs = {
            name: [
                v
                for v in self.components[name].md.modelVariables
                if v.causality == "input" and kind(v) == "Real" and (name, v.name) in self.fed
            ]
            for name in self.order
        }
        self.values = np.zeros(sum(len(outs) for outs in real_outputs.values()))
        self.input_values = np.zeros(sum(len(ins) for ins in real_inputs.values()))
        offset, in_offset = 0, 0
        for name in self.order:
            component = self.components[name]
            outs, ins = real_outputs[name], real_inputs[name]
            plan = _Plan(
                component,
                (ctypes.c_uint * len(ins))(*[v.valueReference for v in ins]),
                (ctypes.c_double * len(ins)).from_buffer(self.input_values, in_offset * 8),  # type: ignore[arg-type]  # numpy arrays are buffers
                (ctypes.c_uint * len(outs))(*[v.valueReference for v in outs]),
                (ctypes.c_double * len(outs)).from_buffer(self.values, offset * 8),  # type: ignore[arg-type]
                inputs=[v.name for v in ins],
                outputs=[v.name for v in outs],
            )
            for position, v in enumerate(outs):
                outputs[(name, v.name)] = (plan, position, offset + position)
            offset += len(outs)
            in_offset += len(ins)
            self.plans.append(plan)
        by_name = {plan.component.name: plan for plan in self.plans}
        in_source = np.zeros(len(self.input_values), dtype=np.int64)
        in_start = np.cumsum([0] + [len(p.inputs) for p in self.plans])
        for c in self.system.connections:
            plan = by_name[c.dst]
            source, position, index = outputs[(c.src, c.output)]
            plan.transfers.append((plan.inputs.index(c.input), source.out_val, position))
            in_source[in_start[self.plans.index(plan)] + plan.inputs.index(c.input)] = index
        self._packed = _Packed(
            functions=np.array(
                [
                    [
                        0 if p.component.fmi3 else ctypes.cast(f, ctypes.c_void_p).value  # 3.0: Python wrappers
                        for f in (p.component.c_set_real, p.component.c_get_real, p.component.c_do_step)
                    ]
                    for p in self.plans
                ],
                dtype=np.uint64,
            ).reshape(len(self.plans), 3),
            in_start=in_start.astype(np.int64),
            in_vr=np.array([vr for p in self.plans for vr in p.in_vr], dtype=np.uint32),
            in_source=in_source,
            out_start=np.cumsum([0] + [len(p.outputs) for p in self.plans]).astype(np.int64),
            out_vr=np.array([vr for p in self.plans for vr in p.out_vr], dtype=np.uint32),
            snapshot=np.zeros_like(self.values),
        )
        record = self.system.record or [f"{p.component.name}.{o}" for p in self.plans for o in p.outputs]
        self.recorded = []
        for text in record:
            owner, variable = split_name(text, "recorded variable")
            if owner not in self.components:
                raise ConfigError(f"recorded variable {text}: no component named {owner!r}")
            self.components[owner].variable(variable, "recorded")
            if (owner, variable) not in outputs:
                raise ConfigError(f"recorded variable {text} is not a Real output")
            self.recorded.append((text, *outputs[(owner, variable)]))
        self.column_index = np.array([0] + [1 + r[3] for r in self.recorded], dtype=np.intp)
        self.outputs = [(f"{p.component.name}.{o}", p.component) for p in self.plans for o in p.outputs]
        self.columns = ["time"] + [r[0] for r in self.recorded]
        self.dtype = np.dtype([(name, np.float64) for name in self.columns])

    @property
    def roles(self) -> Roles:
        """The system's roles ([signals]), or ConfigError: the metrics and J read them."""
        if self.system.roles is None:
            raise ConfigError(f"{self.system.source}: no [signals] table: the metrics read the loop's roles")
        return self.system.roles

    def check_roles(self) -> None:
        """Refuse [signals] roles the metrics could not read, naming the file, key and value: a
        role must name a recorded Real output (a plant's input is fed by an output: the message
        names it)."""
        roles = self.system.roles
        if roles is None:
            return
        named = [(f"signals.{key}", getattr(roles, key)) for key in ("reference", "output", "input")]
        named += [(f"signals.estimates.{state!r}", estimate) for state, estimate in roles.estimates]
        named += [("signals.estimates (a state)", state) for state, _ in roles.estimates]
        for where, text in named:
            owner, variable = split_name(text, where)
            problem = None
            if owner not in self.components:
                problem = f"no component named {owner!r} (components: {', '.join(self.components)})"
            elif variable not in self.components[owner].variables:
                problem = f"component {owner} has no variable {variable!r}"
            else:
                v = self.components[owner].variables[variable]
                if v.causality != "output" or kind(v) != "Real":
                    fed = [c for c in self.system.connections if (c.dst, c.input) == (owner, variable)]
                    hint = f"; it is fed by {fed[0].src}.{fed[0].output}: name that" if fed else ""
                    article = "an" if v.causality in ("input", "output") else "a"
                    problem = f"{article} {v.causality} ({kind(v)}), not a Real output the master records{hint}"
                elif text not in self.columns:
                    problem = "not recorded (add it to record)"
            if problem:
                raise ConfigError(f"{self.system.source}: {where} = {text!r}: {problem}")

    def check_parameters(self, parameters: dict[str, dict[str, object]], ranges: bool = True) -> list:
        """Resolve parameter values to (component, setter, value-reference, value) or raise
        ConfigError naming the first bad one: an unknown name, a value of the wrong type, a
        non-finite number, or (with `ranges`) a value outside the FMU's declared min/max."""
        resolved = []
        for component_name, values in parameters.items():
            if component_name not in self.components:
                raise ConfigError(
                    f"parameters for {component_name!r}: no such component (components: {', '.join(self.components)})"
                )
            component = self.components[component_name]
            for name, value in values.items():
                v = component.variable(name, "parameter")
                if v.causality == "input" and (component_name, name) in self.fed:
                    raise ConfigError(f"{component_name}.{name} is a connected input; it cannot be set")
                if v.causality not in ("parameter", "input"):
                    raise ConfigError(
                        f"{component_name}.{name} is {'an' if v.causality == 'output' else 'a'} "
                        f"{v.causality}, not a parameter"
                    )
                value = _coerce(component_name, v, value)
                if ranges:
                    _check_range(component, v, value)
                resolved.append((component, _SETTERS[v.type], v.valueReference, value))
        return resolved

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
        """Run the FMUs' initialization with the system's and these "component.parameter"
        values, and raise ConfigError with the reason when one refuses it: the checks an FMU
        makes that FMI's min/max cannot state (epsilon > 0, u_min <= u_max, a step schedule's
        syntax), before any step and before anything is written."""
        experiment = experiment or self.system.experiment
        failure = self._initialize(
            self.check_parameters(self.system.with_parameters(parameters or {}).parameters), experiment
        )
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
        monitor: Callable[[np.ndarray], Stop | str | None] | None = None,
        monitor_every: int = 100,
    ) -> SimulationResult:
        """Reset, apply the system's and these "component.parameter" values, and simulate.

        Bad parameter names or types raise ConfigError before anything runs; a failure of an
        FMU during the run is returned as a failed result. `monitor`, when given, sees the
        samples recorded so far (a structured array) every `monitor_every` recorded rows; a
        reason it returns stops the run early with status "stopped" and that message, a Stop
        with the Stop's status (e.g. diverged).
        """
        experiment = experiment or self.system.experiment
        merged = self.system.with_parameters(parameters or {}).parameters
        settings = self.check_parameters(merged)
        started = time.perf_counter()
        samples = experiment.n_steps // experiment.record_every + 1
        try:
            table = np.empty((samples, len(self.columns)))
        except MemoryError:
            raise ConfigError(
                f"experiment: {samples:,} samples of {len(self.columns)} values (stop {experiment.stop:g} every "
                f"{experiment.output_interval:g}) do not fit in memory; shorten stop or lengthen output_interval"
            ) from None
        rows: list[list[float]] = []  # time and every output, appended as recorded
        failure = self._start(settings, experiment)
        n = 0
        if failure is None and self.stepper == "compiled" and not self.fmi3:
            n, failure = self._step_compiled(table, experiment, monitor, monitor_every)
        elif failure is None:
            rows.append([experiment.start, *self.values.tolist()])
            failure = self._step_loop(rows, table, experiment, monitor, monitor_every)
            n = self._fill(table, rows, 0)
        return SimulationResult.from_array(
            table[:n],
            self.columns,
            failure=failure,
            wall_time_s=time.perf_counter() - started,
            experiment=experiment,
            guids={n: c.md.guid for n, c in self.components.items()},
        )

    def _fill(self, table: np.ndarray, rows: list, start: int) -> int:
        """Copy the recorded columns of rows[start:] into the table; return the rows filled."""
        if len(rows) > start:
            table[start : len(rows)] = np.array(rows[start:])[:, self.column_index]
        return len(rows)

    def _start(self, settings: list, experiment: Experiment) -> Failure | None:
        """Bring every instance to the start of a run with these settings: restore the FMU states
        saved after an initialization with the same settings and experiment (5x faster than reset
        and initialization on the native FMUs), else reset and initialize. The states are saved
        when a run repeats the previous one's settings, where every component can save them:
        saving costs a tenth of an initialization, wasted on runs that never repeat (a tune's)."""
        key = ([(c.name, setter, vr, value) for c, setter, vr, value in settings], experiment.start, experiment.stop)
        if key == self._saved_for:
            return self._restore(experiment)
        repeated = key == self._last_start
        self._last_start, self._saved_for = key, None
        failure = self._initialize(settings, experiment)
        if failure is None and repeated and all(c.can_save for c in self.components.values()):
            for component in self.components.values():
                if component.c_get_state(component.handle, ctypes.byref(component.state)) > 1:
                    return None  # not saved: the next run initializes again
            self._saved_for = key
        return failure

    def _restore(self, experiment: Experiment) -> Failure | None:
        """Every instance back to its state saved after initialization, the outputs read again:
        the run starts as after reset and initialization, in fewer calls."""
        for component in self.components.values():
            component.messages.clear()
            if component.c_set_state(component.handle, component.state) > 1:
                self._saved_for = None
                return self._failure(component, experiment.start, "fmi2SetFMUstate failed")
        for plan in self.plans:
            c = plan.component
            if c.c_get_real(c.handle, plan.out_vr, len(plan.out_val), plan.out_val) > 1:
                return self._failure(c, experiment.start, "initial fmi2GetReal failed")
        return None

    def _initialize(self, settings: list, experiment: Experiment):
        phase = "reset"
        try:
            for component in self.components.values():
                component.messages.clear()
                if component.used:
                    phase = "reset"
                    component.fmu.reset()
                component.used = True
                phase = "setupExperiment"
                component.setup_experiment(experiment.start, experiment.stop)
            for component, setter, vr, value in settings:
                phase = f"{setter} of a parameter"
                getattr(component.fmu, setter)([vr], [value])
            for component in self.components.values():
                phase = "fmi2EnterInitializationMode"
                component.enter_initialization_mode()
        except Exception as error:
            return self._failure(component, experiment.start, f"{phase} failed: {error}")
        # Initial values, in Initialization Mode (as FMI 2.0 intends, and libcosim and fmpy's
        # container do): read all outputs, then exchange in stepping order, so that every FMU
        # leaves initialization with its inputs connected (a PID's derivative filter starts on
        # the true error) and no buffer holds a previous run's values.
        for plan in self.plans:
            c = plan.component
            if c.c_get_real(c.handle, plan.out_vr, len(plan.out_val), plan.out_val) > 1:
                return self._failure(c, experiment.start, "initial fmi2GetReal failed")
        for plan in self.plans:
            status = self._exchange(plan)
            if status > 1:
                return self._failure(plan.component, experiment.start, f"initial exchange: status {_STATUS[status]}")
        for component in self.components.values():
            # fmi2Error with the reason logged (our FMUs, through the shim on linux64); a pythonfmu
            # FMU without it returns fmi2OK, and its Error message logged meanwhile is the refusal.
            status = component.c_exit_initialization(component.handle)
            if status > 1 or any(logged >= 3 for logged, _ in component.messages):
                return self._failure(component, experiment.start, f"initialization refused (fmi2{_STATUS[status]})")
        for plan in self.plans:  # the outputs as the FMUs start stepping
            c = plan.component
            if c.c_get_real(c.handle, plan.out_vr, len(plan.out_val), plan.out_val) > 1:
                return self._failure(c, experiment.start, "initial fmi2GetReal failed")
        return None

    def _exchange(self, plan: _Plan) -> int:
        """Set a component's inputs from the buffers and read its outputs; the worst status."""
        for position, source, source_position in plan.transfers:
            plan.in_val[position] = source[source_position]
        c = plan.component
        status = 0
        if len(plan.in_val):
            status = c.c_set_real(c.handle, plan.in_vr, len(plan.in_val), plan.in_val)
        return max(status, c.c_get_real(c.handle, plan.out_vr, len(plan.out_val), plan.out_val))

    def _step_loop(self, rows: list, table: np.ndarray, experiment: Experiment, monitor=None, monitor_every: int = 100):
        """The hot loop. Gauss-Seidel: each component takes the newest values; Jacobi: all
        take the values of the previous communication point. Returns a failure or None."""
        h, t0, every = experiment.step, experiment.start, experiment.record_every
        jacobi = experiment.algorithm == "jacobi"
        # Jacobi reads every input from a copy of the outputs taken at the communication point.
        snapshot = [(p.out_val, (ctypes.c_double * len(p.out_val))()) for p in self.plans] if jacobi else []
        source_of = {id(live): copy for live, copy in snapshot}
        steps = [
            _Step(
                p.component.c_set_real,
                p.component.c_get_real,
                p.component.c_do_step,
                p.component.handle,
                p.in_vr,
                p.in_val,
                len(p.in_val),
                p.out_vr,
                p.out_val,
                len(p.out_val),
                tuple((i, source_of.get(id(src), src), j) for i, src, j in p.transfers),
                p,
            )
            for p in self.plans
        ]
        snapshot_of_values, append, filled = self.values.tolist, rows.append, 0
        for k in range(experiment.n_steps):
            t = t0 + k * h
            if jacobi:
                for live, copy in snapshot:
                    ctypes.memmove(copy, live, ctypes.sizeof(live))
            for (
                set_real,
                get_real,
                do_step,
                handle,
                in_vr,
                in_val,
                n_in,
                out_vr,
                out_val,
                n_out,
                transfers,
                plan,
            ) in steps:
                for position, source, source_position in transfers:
                    in_val[position] = source[source_position]
                if n_in and set_real(handle, in_vr, n_in, in_val) > 1:
                    return self._failure(plan.component, t, "fmi2SetReal failed")
                if do_step(handle, t, h, 1) > 1:
                    return self._failure(plan.component, t, "fmi2DoStep failed")
                if get_real(handle, out_vr, n_out, out_val) > 1:
                    return self._failure(plan.component, t + h, "fmi2GetReal failed")
            if (k + 1) % every == 0:
                values = snapshot_of_values()
                total = sum(values)
                if total - total != 0.0:  # NaN or inf: a value an FMU did not flag itself; not kept
                    bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
                    if bad:
                        name, component = self.outputs[bad[0]]
                        return self._failure(component, t + h, f"{name} became non-finite ({values[bad[0]]!r})")
                values.insert(0, t0 + (k + 1) * h)
                append(values)
                if monitor is not None and len(rows) % monitor_every == 0:
                    filled = self._fill(table, rows, filled)
                    verdict = monitor(table[:filled].view(self.dtype).reshape(filled))
                    if verdict:
                        return _stopped(verdict, rows[-1][0])
        return None

    def _step_compiled(
        self, table: np.ndarray, experiment: Experiment, monitor=None, monitor_every: int = 100
    ) -> tuple[int, Failure | None]:
        """The hot loop in C (_stepper.c): the same steps, rows and failures as _step_loop.
        With a monitor it runs in chunks of monitor_every rows and calls the monitor between
        them, where the Python loop calls it. Returns the rows filled and a failure or None."""
        h, t0, n_steps = experiment.step, experiment.start, experiment.n_steps
        p = self._packed
        handles = np.array([plan.component.handle for plan in self.plans], dtype=np.uint64)
        rows = np.empty((len(table), 1 + len(self.values)))
        rows[0, 0], rows[0, 1:] = t0, self.values
        k, row, filled = 0, 1, 0
        while True:
            stop = len(rows) if monitor is None else min(len(rows), (row // monitor_every + 1) * monitor_every)
            k, row, code, failed, index = _stepper.run(
                p.functions,
                handles,
                p.in_start,
                p.in_vr,
                p.in_source,
                self.input_values,
                p.out_start,
                p.out_vr,
                self.values,
                p.snapshot,
                rows,
                t0,
                h,
                k,
                n_steps,
                experiment.record_every,
                experiment.algorithm == "jacobi",
                row,
                stop,
            )
            table[filled:row] = rows[filled:row][:, self.column_index]
            filled = row
            if code:
                t = t0 + k * h
                component = self.plans[failed].component  # a failed call names its component (failed >= 0)
                if code == 1:
                    return row, self._failure(component, t, "fmi2SetReal failed")
                if code == 2:
                    return row, self._failure(component, t, "fmi2DoStep failed")
                if code == 3:
                    return row, self._failure(component, t + h, "fmi2GetReal failed")
                name, component = self.outputs[index]
                return row, self._failure(component, t + h, f"{name} became non-finite ({float(self.values[index])!r})")
            if monitor is not None and row == stop and row % monitor_every == 0:
                verdict = monitor(table[:row].view(self.dtype).reshape(row))
                if verdict:
                    return row, _stopped(verdict, float(rows[row - 1, 0]))
            if k >= n_steps:
                return row, None

    def _failure(self, component: Component, t: float, what: str) -> Failure:
        if component.fmi3:
            for call, name in _FMI3_CALLS.items():
                what = what.replace(call, name)
        message = component.last_message()
        return Failure(RunStatus.FAILED, float(t), component.name, f"{what}: {message}" if message else what)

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


def _coerce(component: str, variable, value):
    """Check a parameter value against the variable's FMI type; return the value to set."""
    where = f"{component}.{variable.name}"
    if kind(variable) == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r} must be a number")
        return float(value)
    if kind(variable) == "Integer":
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{where} = {value!r} must be a whole number")
        if not -(2**31) <= value < 2**31:  # an fmi2Integer is a C int: a larger value would wrap around
            raise ConfigError(f"{where} = {value!r} is outside an FMI Integer's range [-2147483648, 2147483647]")
        return int(value)
    if variable.type == "Boolean":
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r} must be true or false")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{where} = {value!r} must be a string")
    return value


def _check_range(component: Component, variable, value) -> None:
    """Refuse a non-finite number, or one outside the variable's declared min/max."""
    if kind(variable) not in ("Real", "Integer"):
        return
    where = f"{component.name}.{variable.name} = {value!r}"
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number")
    low = None if variable.min is None else float(variable.min)
    high = None if variable.max is None else float(variable.max)
    if (low is not None and value < low) or (high is not None and value > high):
        raise ConfigError(f"{where} is outside its range {value_range(low, high)} declared by {component.path.name}")


def _stopped(stop: Stop | str, t: float) -> Failure:
    """The failure record of a run its monitor ended: a Stop, or a plain reason (stopped)."""
    if isinstance(stop, Stop):
        return Failure(stop.status, float(t), None, stop.reason)
    return Failure(RunStatus.STOPPED, float(t), None, stop)


def distinct_units(descriptions) -> list:
    """The unit definitions of several model descriptions, each name once (the first wins)."""
    units: dict[str, object] = {}
    for md in descriptions:
        for unit in md.unitDefinitions:
            units.setdefault(unit.name, unit)
    return list(units.values())


def simulate(system: SystemDescription, parameters: dict[str, object] | None = None) -> SimulationResult:
    """Load, run once and close: the convenience path for a single run."""
    with CoSimulation(system) as cosim:
        return cosim.run(parameters)
