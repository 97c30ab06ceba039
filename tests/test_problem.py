"""The problem definition is complete and is the only place that names the controller kinds.

Every kind in fmus.components.problem.CONTROLLER_KINDS must be usable by every command: its system
file loads with the real FMUs, each gain and setting is a parameter of them, its search bounds and
named design lie inside the FMUs' declared ranges and pass their initialization checks, and the
campaign, store and CLI pick it up from the definition alone.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from fmus.components import problem
from fmus.components.problem import CONTROLLER_KINDS, NOMINAL, PLANT_BOX, interval
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation
from orchestrator.systems import builtin_system

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", list(CONTROLLER_KINDS))
def test_every_kind_is_complete(name, fmu_dir):
    kind = CONTROLLER_KINDS[name]
    assert kind.name == name
    assert (ROOT / "orchestrator" / "systems" / kind.system).is_file(), f"{name}: no system file {kind.system}"
    assert set(kind.design) == set(kind.gains), f"{name}: the named design must give every gain"
    assert set(kind.bounds) == set(kind.gains), f"{name}: every gain needs search bounds"
    system = builtin_system(name, fmu_dir=fmu_dir)
    with CoSimulation(system) as cosim:
        for gain, (low, high) in kind.bounds.items():
            assert low <= kind.design[gain] <= high, f"{name}: {kind.design_name}'s {gain} outside its bounds"
            cosim.check_interval(kind.gains[gain], low, high, f"{name}.bounds.{gain}")  # declared min/max
        # the named design passes the FMUs' own initialization checks (epsilon > 0, u limits, ...)
        cosim.check_initialization(kind.parameters(kind.design))
        for setting, (parameter, default) in kind.settings.items():
            assert kind.parameters(kind.design)[parameter] == default, f"{name}: setting {setting}"


def test_the_plant_box_is_centred_on_the_nominal_plant(fmu_dir):
    assert set(PLANT_BOX) == set(NOMINAL)
    for name, (low, high) in PLANT_BOX.items():
        assert (low + high) / 2 == pytest.approx(NOMINAL[name])
    with CoSimulation(builtin_system("fl", fmu_dir=fmu_dir)) as cosim:  # the FMUs' defaults are the problem's
        plant = {v.name: v.start for v in cosim.components["plant"].md.modelVariables}
        signals = {v.name: v.start for v in cosim.components["signals"].md.modelVariables}
    assert {k: float(plant[k]) for k in NOMINAL} == NOMINAL
    assert {k: float(signals[k]) for k in (*problem.REFERENCE, *problem.DISTURBANCE)} == {
        **problem.REFERENCE,
        **problem.DISTURBANCE,
    }


def test_every_kind_reaches_the_campaign_store_and_cli():
    from orchestrator.cli import _parser as parser
    from orchestrator.controllers import DEFAULT_CONTROLLERS
    from orchestrator.store import COLUMNS

    assert [c.kind for c in DEFAULT_CONTROLLERS] == list(CONTROLLER_KINDS)
    for kind in CONTROLLER_KINDS.values():
        assert set(kind.gains) | set(kind.settings) <= set(COLUMNS)
        args = parser().parse_args(["tune", "--controller", kind.name, "--out", "x"])
        assert args.controller == kind.name


def _kind_lists(tree: ast.AST) -> list[int]:
    """Lines of tuples, lists or sets whose elements are exactly the kinds' names as literals."""
    kinds = set(CONTROLLER_KINDS)
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and len(node.elts) >= 2:
            values = {e.value for e in node.elts if isinstance(e, ast.Constant)}
            if len(values) == len(node.elts) and values <= kinds and len(values) >= 2:
                lines.append(node.lineno)
    return lines


def test_no_module_but_the_problem_definition_lists_the_kinds():
    """Adding a kind must not mean editing a list elsewhere (issue 16)."""
    offenders = []
    for package in ("fmus", "tuning", "analysis", "orchestrator"):
        for path in (ROOT / package).rglob("*.py"):
            if path.name == "problem.py":
                continue
            offenders += [f"{path.relative_to(ROOT)}:{line}" for line in _kind_lists(ast.parse(path.read_text()))]
    assert not offenders, f"the controller kinds are listed outside fmus/components/problem.py: {offenders}"


def test_the_kind_list_check_sees_a_list():
    assert _kind_lists(ast.parse('KINDS = ("fl", "pid")\nfor kind in ["pid", "fl"]: pass')) == [1, 2]
    assert _kind_lists(ast.parse('x = ("fl", "other")')) == []


@pytest.mark.parametrize(
    "pair, message",
    [
        ([0.1, 0.2], None),
        ((1, 1), None),
        ([0.2, 0.1], r"^k: low 0\.2 > high 0\.1$"),
        ([0.1], r"^k = \[0\.1\] must be a \[low, high\] pair"),
        ([True, 1.0], r"pair of two finite numbers"),
        ("ab", r"pair"),
        ([0.0, float("inf")], r"^k = \[0\.0, inf\] is not finite"),
        ([float("nan"), 1.0], r"is not finite"),
    ],
)
def test_one_interval_check(pair, message):
    if message is None:
        assert interval(pair, "k", ConfigError) == (float(pair[0]), float(pair[1]))
    else:
        with pytest.raises(ConfigError, match=message):
            interval(pair, "k", ConfigError)


def test_the_interval_check_is_the_only_one():
    """The [low, high] check is written once (issue 16): no other module spells its message."""
    hits = [
        str(path.relative_to(ROOT))
        for package in ("fmus", "tuning", "analysis", "orchestrator")
        for path in (ROOT / package).rglob("*.py")
        if re.search(r"> high \{", path.read_text()) and path.name != "problem.py"
    ]
    assert not hits


def test_a_design_setting_is_read_from_parameter_values_as_parameters_writes_it():
    """ControllerKind.setting is the inverse of ControllerKind.parameters for a design setting
    (the observer's gain scaling): the value under its FMU parameter, else the kind's default,
    and None for a kind that has no such setting (PID)."""
    fl, pid = CONTROLLER_KINDS["fl"], CONTROLLER_KINDS["pid"]
    written = fl.parameters(dict(fl.design), {"scaling": "khalil"})
    assert fl.setting("scaling", written) == "khalil"
    assert fl.setting("scaling", {}) == "paper" == fl.setting("scaling", fl.parameters(dict(fl.design)))
    assert pid.setting("scaling", {"observer.scaling": "khalil"}) is None
