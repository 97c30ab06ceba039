"""The bound on our observer FMUs' substeps per communication step.

The observers cross a communication step in substeps whose count grows with the injection
gains (fmus.components.equations: observer_plan, extended_observer_substeps): `--set
observer.L1=1e300` makes a single step run for ever inside the FMU, where neither Ctrl-C nor a
monitor reaches. So a design whose observer would take more than MAX_SUBSTEPS substeps per step
is refused before it runs, with the figure. The count is the FMU's own (the same functions).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from fmus.components import equations as eq
from orchestrator.cosim.errors import ConfigError

MAX_SUBSTEPS = 100_000  # per communication step; designs within the tune's boxes take at most a few hundred


def _number(values: Mapping[str, object], name: str) -> float:
    value = values[name]
    return float(value) if isinstance(value, (int, float, str)) else math.nan


def _hgo(values: Mapping[str, object], h: float) -> float:
    l1, l2 = eq.observer_gains(
        _number(values, "epsilon"), _number(values, "L1"), _number(values, "L2"), str(values["scaling"])
    )
    return eq.observer_plan(h, l1, l2, int(_number(values, "nsub")))[0]


def _ehgo(values: Mapping[str, object], h: float) -> float:
    epsilon, L1, L2, L3 = (_number(values, n) for n in ("epsilon", "L1", "L2", "L3"))
    l1, l2, l3 = eq.extended_observer_gains(epsilon, L1, L2, L3, str(values["scaling"]))
    return eq.extended_observer_substeps(h, l1, l2, l3, int(_number(values, "nsub")))


_COUNTS = {"HighGainObserver": _hgo, "ExtendedHighGainObserver": _ehgo}  # by model identifier


def observer_substeps(model: str, values: Mapping[str, object], step: float) -> float | None:
    """The substeps per communication step `step` of the observer FMU `model` (its model
    identifier) with these parameter values (every parameter: start values and overrides);
    inf when the count overflows a float, None for an FMU that is not one of our observers."""
    count = _COUNTS.get(model)
    if count is None:
        return None
    try:
        return float(count(values, step))
    except (ArithmeticError, ValueError):  # a count past a float (ceil of inf), or gains the FMU refuses
        return math.inf


def check_substeps(model: str, values: Mapping[str, object], step: float, where: str) -> None:
    """Refuse (ConfigError naming `where`, the count and the limit) an observer design that
    takes more than MAX_SUBSTEPS substeps per communication step."""
    count = observer_substeps(model, values, step)
    if count is not None and not count <= MAX_SUBSTEPS:
        raise ConfigError(
            f"{where}: the design would take {count:.3g} observer substeps per communication step of {step:g}, "
            f"more than the limit of {MAX_SUBSTEPS} (nsub when set, else a count that grows with the injection "
            f"gains L_i / epsilon)"
        )
