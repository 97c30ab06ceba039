"""The settings of a multi-objective tune (`[tune] objectives`, `choose`), checked where the
tune's settings are (orchestrator.tune._checked); the tune itself is orchestrator.front."""

from __future__ import annotations

from analysis.metrics import METRIC_NAMES
from orchestrator.cosim.errors import ConfigError
from orchestrator.objective import TERMS
from tuning.mogwo import MULTI_METHODS

OBJECTIVE_NAMES = (*TERMS, *(m for m in METRIC_NAMES if m not in TERMS))  # a J term first (itae is both)
KNEE = "knee"
DEFAULT_METHOD = "mogwo-cd"  # the published MOGWO stays as "mogwo"


def check_objectives(objectives: object, choose: object, optimizer: object) -> tuple[tuple[str, ...], str]:
    """The objectives (two or three distinct J terms or per-run metrics) as a tuple and the
    optimizer (default mogwo-cd); ConfigError naming the key otherwise. The rule `choose` is "knee"
    or one of the objectives."""
    names = tuple(objectives) if isinstance(objectives, (list, tuple)) else None
    if names is None or not 2 <= len(names) <= 3 or len(set(names)) != len(names):
        shown = list(names) if names is not None else objectives
        raise ConfigError(f"{shown!r} must be a list of two or three distinct names", "tune.objectives")
    for name in names:
        if name not in OBJECTIVE_NAMES:
            raise ConfigError(
                f"{list(names)!r}: unknown objective {name!r} (J terms and metrics: {', '.join(OBJECTIVE_NAMES)})",
                "tune.objectives",
            )
    method = DEFAULT_METHOD if optimizer == "" else optimizer  # only the default is replaced
    if not isinstance(method, str) or method not in MULTI_METHODS:
        raise ConfigError(
            f"{optimizer!r}: a tune with objectives takes one of {', '.join(MULTI_METHODS)}",
            "tune.optimizer",
        )
    if choose != KNEE and choose not in names:
        raise ConfigError(f"{choose!r} must be {KNEE!r} or one of the objectives ({', '.join(names)})", "tune.choose")
    return names, method


def rule_text(choose: str, objectives: tuple[str, ...]) -> str:
    """The chosen design's rule, as tune.json states it."""
    if choose == KNEE:
        return (
            "knee: the feasible front design nearest (Euclidean) to the ideal point, each objective scaled to [0, 1] "
            f"over the front ({', '.join(objectives)})"
        )
    return f"least {choose} on the front (the requirements are the limits on the others)"
