"""Loading and instances: the archive checks, one FMU instance per component, and the routing
of every instance's log messages to its own list (libcosim's slaves and their loading).

A Component reads and checks its archive before anything is extracted, extracts what runs on
this platform, instantiates the FMU once (FMI 2.0 through fmpy's FMU2Slave, 3.0 through its
FMU3Slave) and binds the raw FMI functions the steppers call: a 3.0 component's fmi3 functions
stand behind the same 2.0-shaped calls.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import math
import zipfile
from collections.abc import Container, Mapping
from pathlib import Path
from xml.etree import ElementTree

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
)
from fmpy.model_description import ScalarVariable

from fmus import compat
from fmus.archive import ArchiveError, check_archive, extract
from fmus.components.problem import value_range
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.result import Failure, RunStatus

STEPPER_INTERFACE = 6  # _stepper.c's STEPPER_INTERFACE: the calling convention this engine speaks
STEPPER_MISSING = ""  # why the compiled core cannot be imported, where it cannot
try:
    from orchestrator.cosim import _stepper  # type: ignore[attr-defined]  # the C extension, no stub
except ImportError as _missing:  # built by the install where a C compiler is there
    _stepper, STEPPER_MISSING = None, f"{type(_missing).__name__}: {_missing}"
if _stepper is not None and getattr(_stepper, "INTERFACE", 1) != STEPPER_INTERFACE:
    STEPPER_MISSING = (
        f"{_stepper.__file__} was built from an older _stepper.c (interface {getattr(_stepper, 'INTERFACE', 1)}, "
        f"this engine needs {STEPPER_INTERFACE}): run `pip install -e .` again"
    )
    _stepper = None

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
SETTERS = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}
SETTERS |= {"Float64": "setFloat64", "Int32": "setInt32"}
_FMI2_KINDS = {"Float64": "Real", "Int32": "Integer"}  # the FMI 3.0 types our FMI 2.0 logic handles
# The 2.0 calls a failure names, as a 3.0 component's failure names them.
_FMI3_CALLS = {
    "fmi2SetReal": "fmi3SetFloat64",
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetFMUstate": "fmi3SetFMUState",
    "fmi2": "fmi3",
}


def compiled_core():
    """The compiled stepping core (orchestrator.cosim._stepper), or None where it was not built."""
    return _stepper


def kind(variable: ScalarVariable) -> str:
    """The variable's type in FMI 2.0's words: Real, Integer, Boolean or String (3.0's Float64 and
    Int32 are Real and Integer)."""
    return _FMI2_KINDS.get(variable.type, variable.type)


def read_feedthrough(md) -> dict[str, list[str]]:
    """Each output's direct-feedthrough inputs, from the ModelStructure (all inputs, when it
    lists none: pythonfmu 0.7.0 writes no output dependencies)."""
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    listed = {u.variable.name: u for u in md.outputs}
    feedthrough = {}
    for v in md.modelVariables:
        if v.causality == "output":
            unknown = listed.get(v.name)
            deps = None if unknown is None else unknown.dependencies
            feedthrough[v.name] = inputs if deps is None else [d.name for d in deps if d.causality == "input"]
    return feedthrough


class Description:
    """A component's FMU as its archive and model description say, before any instance: read
    and checked (ConfigError naming the component for a missing file, a folder, a broken
    archive, no co-simulation interface, no binary for this platform)."""

    def __init__(self, name: str, path: Path):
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
        self.platform = platform_tuple if self.fmi3 else fmi2_platform
        binary = f"binaries/{self.platform}/{self.md.coSimulation.modelIdentifier}{sharedLibraryExtension}"
        if binary not in entries:
            raise ConfigError(f"component {name}: {path} has no binary for this platform ({binary})")
        self.name, self.path = name, path
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.settable: dict[str, tuple] = {}  # parameters and inputs looked up so far (resolve_parameters)
        # Outputs: a variable depends on the inputs its ModelStructure lists (all, when unknown).
        self.feedthrough = read_feedthrough(self.md)

    def variable(self, name: str, what: str):
        try:
            return self.variables[name]
        except KeyError:
            raise ConfigError(f"component {self.name} has no variable {name!r} ({what})") from None


class Component(Description):
    """One FMU instance: its model description, raw FMI functions and value buffers."""

    def __init__(self, name: str, path: Path, unzip_root: Path, description: Description | None = None):
        if description is None:
            super().__init__(name, path)
        else:  # read already (the system's checks read every description before any instance)
            vars(self).update(vars(description))
        self.messages: list[tuple[int, str]] = []
        # Only what runs here: the other platforms' binaries, sources/ and documentation/ were
        # half of a fresh load (the whole folder of this platform: a binary may load a neighbour).
        runs_here = ("resources/", f"binaries/{self.platform}/")
        try:
            self.unzip_dir = extract(
                path,
                unzip_root / name,
                keep=lambda entry: entry == "modelDescription.xml" or entry.startswith(runs_here),
            )
        except ArchiveError as error:
            raise ConfigError(f"component {name}: {error}") from None
        self.fmu = (compat.FMU3Slave if self.fmi3 else compat.FMU2Slave)(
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
            self._fmi2_functions()
        self.handle = self.fmu.component
        self.log_target = 0 if self.callbacks is None else self.callbacks.target  # the compiled logger's
        self.used = False
        self.can_save = bool(self.md.coSimulation.canGetAndSetFMUstate)
        self.state = fmi2FMUstate()  # the state saved after the last initialization (NULL until then)
        self.experiment = (0.0, 0.0)  # a 3.0 FMU's start and stop, given at initialization

    def _log(self, environment, status, category, message) -> None:
        """The FMI 3.0 logger: the message is formatted already."""
        self.messages.append((status, message.decode("utf-8", "replace") if message else ""))

    def _fmi2_functions(self) -> None:
        """fmpy's ctypes functions, without its Python wrappers."""
        functions = compat.raw_functions(self.fmu)
        self.c_set_real = functions["fmi2SetReal"]
        self.c_get_real = functions["fmi2GetReal"]
        self.c_do_step = functions["fmi2DoStep"]
        self.c_exit_initialization = functions["fmi2ExitInitializationMode"]
        self.c_get_state, self.c_set_state = functions["fmi2GetFMUstate"], functions["fmi2SetFMUstate"]
        self.c_free_state = functions["fmi2FreeFMUstate"]
        self._c_reset, self._c_setup = functions["fmi2Reset"], functions["fmi2SetupExperiment"]
        self._c_enter = functions["fmi2EnterInitializationMode"]
        # reset_initialize's (_stepper.c) calls, in its order of arguments
        self.c_initialization = (self._c_reset, self._c_setup, self._c_enter, self.c_exit_initialization)

    def _fmi3_functions(self) -> None:
        """The 3.0 functions behind the 2.0 calls the master makes (value references and values
        in the same buffers; nValues is nValueReferences, our variables being scalars)."""
        functions = compat.raw_functions(self.fmu)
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

    # A run's reset and initialization call the FMI 2.0 functions themselves, not through fmpy's
    # wrappers (a third of a native FMU's reset and initialization), raising what fmpy raises.

    def reset(self) -> None:
        """fmi2Reset (fmi3Reset), FMICallException when it fails."""
        if self.fmi3:
            self.fmu.reset()
        else:
            _checked("fmi2Reset", self._c_reset(self.handle))

    def setup_experiment(self, start: float, stop: float) -> None:
        """fmi2SetupExperiment; a 3.0 FMU takes start and stop at enter_initialization_mode."""
        if self.fmi3:
            self.experiment = (start, stop)
        else:
            _checked("fmi2SetupExperiment", self._c_setup(self.handle, 0, 0.0, start, 1, stop))

    def set_value(self, setter: str, vr: int, value: object) -> None:
        """One parameter's value by its fmpy setter's name (resolve_parameters'); a 2.0 Real one
        through fmi2SetReal itself."""
        if setter == "setReal" and not self.fmi3 and isinstance(value, float):  # _coerce made it a float
            status = self.c_set_real(
                self.handle, ctypes.byref(ctypes.c_uint(vr)), 1, ctypes.byref(ctypes.c_double(value))
            )
            _checked("fmi2SetReal", status)
        else:
            getattr(self.fmu, setter)([vr], [value])

    def enter_initialization_mode(self) -> None:
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=self.experiment[0], stopTime=self.experiment[1])
        else:
            _checked("fmi2EnterInitializationMode", self._c_enter(self.handle))

    def last_message(self) -> str:
        """The latest message the FMU logged at Warning level or worse."""
        for status, message in reversed(self.messages):
            if status >= 1:
                return message
        return ""

    def failure(self, t: float, what: str) -> Failure:
        """The failed-run record of a call of this instance that failed at time t: `what`, in
        the FMI version's own names, and the FMU's last warning or error message."""
        if self.fmi3:
            for call, name in _FMI3_CALLS.items():
                what = what.replace(call, name)
        message = self.last_message()
        return Failure(RunStatus.FAILED, float(t), self.name, f"{what}: {message}" if message else what)

    def free(self) -> None:
        """Terminate and free the instance, but keep its shared library loaded (a pythonfmu
        library embeds Python state in this interpreter: fmus.compat.free_instance)."""
        with contextlib.suppress(Exception):  # an instance that failed may refuse to terminate
            self.fmu.terminate()
        if self.state:
            self.c_free_state(self.handle, ctypes.byref(self.state))
        compat.free_instance(self.fmu, self.fmi3)
        if self.callbacks is not None:
            _MESSAGES.pop(self.callbacks.key, None)


def _checked(function: str, status: int) -> None:
    """Raise fmpy's FMICallException (its message) for a status worse than fmi2Warning."""
    if status > 1:
        raise FMICallException(function=function, status=status)


def _check_archive(name: str, path: Path) -> list[str]:
    """Refuse, before anything is extracted, an FMU that is no zip, whose entries escape its
    folder or exceed the archive limits (fmus.archive), that lacks a modelDescription.xml or is
    not FMI 2.0 or 3.0; return its entry names."""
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

    _fields_ = [("target", ctypes.c_void_p), ("environment", ctypes.c_void_p), ("errors", ctypes.c_ulonglong)]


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
        _TARGETS[key] = target = _LoggerTarget(ctypes.cast(_FORMATTED, ctypes.c_void_p), key, 0)
        callbacks.logger = ctypes.cast(ctypes.c_void_p(_stepper.logger_proxy_address()), fmi2CallbackLoggerTYPE)
        callbacks.componentEnvironment = ctypes.addressof(target)
    callbacks.key = key  # which list Component.free unregisters
    callbacks.target = 0 if _stepper is None else callbacks.componentEnvironment  # the proxy's error count
    return callbacks


def resolve_parameters(
    components: Mapping[str, Description], fed: Container[tuple[str, str]], parameters: dict, ranges: bool = True
) -> list:
    """Resolve parameter values to (component, setter, value-reference, value) or raise
    ConfigError naming the first bad one: an unknown name, a connected input (`fed` holds the
    (component, input) pairs a connection feeds), a value of the wrong type, a non-finite
    number, or (with `ranges`) a value outside the FMU's declared min/max."""
    resolved = []
    for component_name, values in parameters.items():
        if component_name not in components:
            raise ConfigError(
                f"parameters for {component_name!r}: no such component (components: {', '.join(components)})"
            )
        component = components[component_name]
        settable = component.settable
        for name, value in values.items():
            entry = settable.get(name)
            if entry is None:
                entry = settable[name] = _settable_entry(component, component_name, name)
            v, real, setter, vr, low, high = entry
            if v.causality == "input" and (component_name, name) in fed:
                raise ConfigError(f"{component_name}.{name} is a connected input; it cannot be set")
            if not (real and type(value) is float):  # a Real's float (a tune's gains) needs no coercion
                value = _coerce(component_name, v, value)
            if ranges:
                _check_range(component, v, value, low, high)
            resolved.append((component, setter, vr, value))
    return resolved


def _settable_entry(component: Description, component_name: str, name: str) -> tuple:
    """(variable, whether it is a Real, its setter, value reference, declared min, max) of a
    parameter or input, or ConfigError naming a missing one or one of another causality."""
    v = component.variable(name, "parameter")
    if v.causality not in ("parameter", "input"):
        raise ConfigError(
            f"{component_name}.{name} is {'an' if v.causality == 'output' else 'a'} {v.causality}, not a parameter"
        )
    low = None if v.min is None else float(v.min)
    high = None if v.max is None else float(v.max)
    return v, kind(v) == "Real", SETTERS[v.type], v.valueReference, low, high


def _coerce(component: str, variable, value):
    """Check a parameter value against the variable's FMI type; return the value to set. (The
    messages are formatted only on a refusal: every run of a tune checks its gains here.)"""
    real_or_integer = kind(variable)
    if real_or_integer == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{component}.{variable.name} = {value!r} must be a number")
        return float(value)
    if real_or_integer == "Integer":
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{component}.{variable.name} = {value!r} must be a whole number")
        if not -(2**31) <= value < 2**31:  # an fmi2Integer is a C int: a larger value would wrap around
            raise ConfigError(
                f"{component}.{variable.name} = {value!r} is outside an FMI Integer's range [-2147483648, 2147483647]"
            )
        return int(value)
    if variable.type == "Boolean":
        if not isinstance(value, bool):
            raise ConfigError(f"{component}.{variable.name} = {value!r} must be true or false")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{component}.{variable.name} = {value!r} must be a string")
    return value


def _check_range(component: Description, variable, value, low: float | None, high: float | None) -> None:
    """Refuse a non-finite number, or one outside the variable's declared min/max (low, high)."""
    if kind(variable) not in ("Real", "Integer"):
        return
    if not math.isfinite(value):
        raise ConfigError(f"{component.name}.{variable.name} = {value!r} must be a finite number")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ConfigError(
            f"{component.name}.{variable.name} = {value!r} is outside its range {value_range(low, high)} "
            f"declared by {component.path.name}"
        )


def distinct_units(descriptions) -> list:
    """The unit definitions of several model descriptions, each name once (the first wins)."""
    units: dict[str, object] = {}
    for md in descriptions:
        for unit in md.unitDefinitions:
            units.setdefault(unit.name, unit)
    return list(units.values())
