"""The layout stays true: imports go down the rooms, never up, and no two modules import each other.

The rooms, from the bottom (README, Layout):
- the model, `fmus.components.equations` and `fmus.components.problem` (the problem definition):
  standard library only;
- `fmus`: the FMU sources, their build and the archive helpers; the model;
- `tuning`: optimizers and the robust-stability analysis; the model only (no FMU, master or file);
- `analysis`: metrics, plots, the report; the model and `tuning` (the report certifies designs);
- `orchestrator.cosim`: the engine (system descriptions and readers, master, results); fmus;
- `orchestrator.interop`: the bridges to other tools; the engine and fmus;
- the application, the other `orchestrator` modules: anything.

Every import counts, at module level or inside a function, since a lazy import only hides a cycle.
"""

from __future__ import annotations

import ast
import graphlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmus", "tuning", "analysis", "orchestrator")
ALLOWED = {
    "model": {"model"},
    "fmus": {"model", "fmus"},
    "tuning": {"model", "tuning"},
    "analysis": {"model", "tuning", "analysis"},
    "cosim": {"model", "fmus", "cosim"},
    "interop": {"model", "fmus", "cosim", "interop"},
    "app": {"model", "fmus", "tuning", "analysis", "cosim", "interop", "app"},
}


def room(module: str) -> str:
    if module in ("fmus.components.equations", "fmus.components.problem"):
        return "model"
    for prefix, name in (("orchestrator.cosim", "cosim"), ("orchestrator.interop", "interop")):
        if module == prefix or module.startswith(prefix + "."):
            return name
    top = module.split(".")[0]
    return "app" if top == "orchestrator" else top


def modules(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """Module name -> file, for every .py file of the packages below root."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def extensions(root: Path) -> set[str]:
    """The compiled extension modules setup.py builds (they have no .py file to walk)."""
    setup = root / "setup.py"
    return set(re.findall(r'Extension\(\s*"([\w.]+)"', setup.read_text())) if setup.exists() else set()


def imports(root: Path, packages=PACKAGES) -> dict[str, set[str]]:
    """Module -> the project modules it imports (anywhere in its body); a compiled extension counts
    as a module of its package that imports nothing."""
    known = modules(root, packages)
    compiled = extensions(root)
    graph = {}
    for name, path in known.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                candidates = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                candidates = [f"{base}.{alias.name}" for alias in node.names] + [base]
            else:
                continue
            for candidate in candidates:
                if candidate in compiled:
                    break
                while candidate and candidate not in known:  # `from pkg import name`: pkg.name or pkg
                    candidate = candidate.rpartition(".")[0]
                if candidate and candidate != name:
                    targets.add(candidate)
                    break
        graph[name] = targets
    return graph


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports that go up a room, and import cycles, each as one line."""
    found = [
        f"{a} ({room(a)}) imports {b} ({room(b)})"
        for a, targets in sorted(graph.items())
        for b in sorted(targets)
        if room(b) not in ALLOWED[room(a)]
    ]
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as error:
        found.append("import cycle: " + " -> ".join(error.args[1]))
    return found


def test_the_project_imports_only_go_down_and_have_no_cycle():
    graph = imports(ROOT)
    assert {"orchestrator.cosim.master", "orchestrator.interop.container", "orchestrator.cli"} <= set(graph)
    assert violations(graph) == []


def test_the_rooms_hold_what_the_readme_says():
    graph = imports(ROOT)
    assert {room(m) for m in graph} == set(ALLOWED)
    assert extensions(ROOT) == {"orchestrator.cosim._stepper"}  # the compiled core, seen by the walk
    assert not any(m.startswith("tuning.objective") for m in graph)  # the FMU objective is the application's
    assert (
        graph["orchestrator.cluster"] >= {"orchestrator.runs"}
        and "orchestrator.campaign" not in graph["orchestrator.cluster"]
    )


def test_the_check_finds_an_upward_import_and_a_cycle(tmp_path):
    for name, text in {
        "tuning/__init__.py": "",
        "tuning/solver.py": "from orchestrator.cosim import master\n",
        "orchestrator/__init__.py": "",
        "orchestrator/cosim/__init__.py": "",
        "orchestrator/cosim/master.py": "def f():\n    from . import system\n",
        "orchestrator/cosim/system.py": "import orchestrator.cosim.master\n",
    }.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    found = violations(imports(tmp_path, ("tuning", "orchestrator")))
    assert "tuning.solver (tuning) imports orchestrator.cosim.master (cosim)" in found
    assert any(line.startswith("import cycle:") and "orchestrator.cosim.system" in line for line in found)


@pytest.mark.parametrize(
    "public",
    [
        "tuning.minimize",
        "tuning.robust.kharitonov",
        "tuning.robust.certify",
        "tuning.robust.certify_design",
        "orchestrator.cosim.master.CoSimulation",
        "orchestrator.cosim.CoSimulation",
    ],
)
def test_public_names_import(public):
    import importlib

    module, _, name = public.rpartition(".")
    assert callable(getattr(importlib.import_module(module), name))


LONGEST_FUNCTION = 80  # lines, docstring included (issue 25: a function reads on one screen)


def long_functions(root: Path, limit: int = LONGEST_FUNCTION) -> list[str]:
    """`file:function (lines)` for each function of the packages under root longer than limit."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    length = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                    if length > limit:
                        found.append(f"{path.relative_to(root)}:{node.name} ({length} lines)")
    return found


def test_no_function_of_the_packages_is_longer_than_a_screen(tmp_path):
    assert long_functions(ROOT) == []
    (tmp_path / "tuning").mkdir()  # the check itself finds one
    (tmp_path / "tuning" / "long.py").write_text("def f():\n" + "    x = 1\n" * LONGEST_FUNCTION)
    assert long_functions(tmp_path) == ["tuning/long.py:f (81 lines)"]
