"""Every workaround for a particular fmpy or pythonfmu version, in one place.

Written for fmpy 0.3.32 and pythonfmu 0.7.0 (pyproject.toml pins them below their next minor
release). Each workaround has a test in tests/test_compat.py that shows the upstream behaviour
it works around and fails once upstream no longer needs it: then remove the workaround.

pythonfmu 0.7.0
- Entry script (fmus/build.py): pythonfmu copies the slave script and the project files flat into
  the FMU's resources/ and imports the script as a top-level module, so its relative imports
  (`from . import equations`) cannot work; `entry_script_imports` rewrites them to the versioned
  module names the build copies beside it.
- Globals (fmus/build.py): its fmi2Instantiate (findClass) calls Py_DECREF on the borrowed result
  of PyModule_GetDict(script module): every instantiation in a process drops one reference to the
  script's globals, and once they are gone the host crashes. `GLOBALS_REFERENCES` is the line each
  FMU script ends with: 100,000 extra references to its own globals (0.8 MB), enough for 100,000
  instantiations per process.
- Exit (`exit_without_finalization`): a process that loaded these FMUs may abort at exit with
  `corrupted double-linked list` (about 1 run in 11). In the library (PySlaveInstance.cpp) the
  interpreter state is a namespace-scope `std::shared_ptr<PyState>`, destroyed by the C++ static
  destructors at exit, and the library's `__attribute__((destructor)) onLibraryUnload` then
  assigns nullptr to that destroyed shared_ptr, releasing its control block a second time. The CLI,
  the test runner and scripts that load FMUs end with os._exit after flushing.
- Unloading (`free_instance`): a pythonfmu library embeds Python objects and state in the host
  interpreter; unloading it under a live interpreter aborted a process at exit with heap
  corruption. fmpy's freeInstance also unloads the library (dlclose), so the master frees the
  instance with the bare fmi2FreeInstance and the library stays mapped until exit.
  (The shim, fmus/shim/pythonfmu_shim.c, works around the rest of 0.7.0 in C: its comment.)

fmpy 0.3.32
- Raw functions (`raw_functions`): the master and the compiled core call the FMI functions
  without fmpy's Python wrappers (they convert every argument per call); fmpy keeps its ctypes
  functions in the private `FMU2Slave._functions`.
- Loading (`FMU2Slave`, `FMU3Slave`): fmpy's _loadFunctions reads the signature of every FMI
  method with inspect for each instance, 40 % of a fresh load of the four native FMUs; these
  subclasses let fmpy read them for a class's first instance and give later instances the same
  argument names, argument types and result type.
- Container types (`container_variable_type`): fmpy writes an FMI 2.0 connection's type in
  container.json as "Real"; its container only knows "Float64" (and refuses to instantiate
  otherwise), "Int32" for Integer.

Nothing here imports pythonfmu: a run of native FMUs never does.
"""

from __future__ import annotations

import os
import re
import sys
from typing import NoReturn

from fmpy import fmi2, fmi3

FMPY_VERSION = "0.3.32"
PYTHONFMU_VERSION = "0.7.0"

GLOBALS_REFERENCES = (
    "# Works around pythonfmu 0.7.0 releasing a reference to this module's globals at every\n"
    "# instantiation (see fmus/build.py).\n"
    "_PYTHONFMU_DICT_REFS = [globals()] * 100_000\n"
)
_CONTAINER_TYPES = {"Real": "Float64", "Integer": "Int32"}


def entry_script_imports(source: str, modules: dict[str, str], tag: str, every: bool = True) -> str:
    """The slave script `source` (or a module it imports) with its relative imports of `modules`
    (module -> the name it imports it as) rewritten to the versioned top-level modules
    cstr_<module>_<tag> that the build copies beside it; RuntimeError for a relative import of
    another module or under another name, and (with `every`) when one of `modules` is not imported."""
    found = set()

    def rewrite(match: re.Match) -> str:
        lines = []
        for part in match.group(1).split(","):
            module, _, alias = part.strip().partition(" as ")
            if modules.get(module) != (alias or module):
                raise RuntimeError(f"a component imports {part.strip()!r}: not one of {modules}")
            found.add(module)
            lines.append(f"import cstr_{module}_{tag} as {alias or module}")
        return "\n".join(lines)

    source = re.sub(r"^from \. import (.+)$", rewrite, source, flags=re.M)
    if every and set(modules) - found:
        raise RuntimeError(f"slaves.py must import {', '.join(sorted(set(modules) - found))} (from . import ...)")
    return source


def exit_without_finalization(code: int) -> NoReturn:
    """Flush and end the process without interpreter finalization (pythonfmu 0.7.0's library
    may corrupt the heap in its destructors at exit): the exit status stays `code`."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


_SIGNATURES: dict[type, list[tuple[str, list, list, object]]] = {}  # what fmpy read, by class


class _SignaturesOnce:
    """fmpy's _FMU._loadFunctions, the signatures read once per class (see the module's docstring)."""

    def _loadFunctions(self) -> None:
        signatures = _SIGNATURES.get(type(self))
        if signatures is None:
            super()._loadFunctions()  # type: ignore[misc]  # fmpy's own, for the first instance
            functions = self._functions.items()  # type: ignore[attr-defined]
            _SIGNATURES[type(self)] = [(n, f.argnames, f.argtypes, f.restype) for n, f in functions]
            return
        for name, argnames, argtypes, restype in signatures:
            function = getattr(self.dll, name)  # type: ignore[attr-defined]
            function.argnames, function.argtypes, function.restype = argnames, argtypes, restype
            self._functions[name] = function  # type: ignore[attr-defined]


class FMU2Slave(_SignaturesOnce, fmi2.FMU2Slave):
    """fmpy's FMU2Slave, its FMI functions loaded without reading their signatures again."""


class FMU3Slave(_SignaturesOnce, fmi3.FMU3Slave):
    """fmpy's FMU3Slave, its FMI functions loaded without reading their signatures again."""


def raw_functions(fmu) -> dict:
    """fmpy's ctypes FMI functions of an instance, by FMI name, without its Python wrappers."""
    return fmu._functions


def free_instance(fmu, fmi3: bool) -> None:
    """Free an fmpy instance but keep its shared library loaded (fmpy's freeInstance unloads it)."""
    if fmi3:
        fmu.fmi3FreeInstance(fmu.component)
    else:
        fmu.fmi2FreeInstance(fmu.component)


def container_variable_type(written: str) -> str:
    """The type fmpy's container FMU knows for a connection type fmpy writes."""
    return _CONTAINER_TYPES.get(written, written)
