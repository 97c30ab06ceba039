"""Design requirements: upper limits on per-run metrics, and the one score that ranks designs by them.

A requirement is `NAME <= LIMIT` on a metric of analysis.metrics.TrackingMetrics (`peak_abs_u <=
60`). Over a tune's scenarios a design's value of a metric is its worst (robust "worst", and
"nominal": its one scenario) or its mean ("mean"); the design is feasible when every value is
within its limit. Deb's feasibility rules (feasible beats infeasible; two feasible designs by J;
two infeasible ones by their total normalized violation) become one scalar the optimizers
compare, so GWO, PSO and GA rank designs by the rules without a change:

    score = J                            for a feasible design
          = INFEASIBLE * (1 + violation) for an infeasible one, violation = sum max(0, (value - limit) / |limit|)
          = inf                          for a failed run

INFEASIBLE (1e100) is far above any J. Some metrics only grow as a run goes on (running maxima
and integrals of non-negative quantities: MONOTONE); their value on the samples recorded so far
bounds the final value from below, which lets a tuning run be pruned exactly (orchestrator.objective).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from analysis.metrics import METRIC_NAMES, tracking_metrics
from fmus.components.problem import Roles
from orchestrator.cosim.errors import ConfigError

INFEASIBLE = 1e100
# Metrics whose value on a run's first samples is a lower bound of the whole run's value.
MONOTONE = frozenset(
    {"peak_abs_u", "max_abs_e", "max_abs_e_after_2s", "control_energy", "iae", "ise", "itae", "overshoot"}
)
_FLAG = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*<=\s*(\S+)\s*$")


@dataclass(frozen=True)
class Requirement:
    """`metric <= limit` on one per-run metric."""

    metric: str
    limit: float

    def excess(self, value: float) -> float:
        """The normalized violation max(0, (value - limit) / |limit|) (|limit| = 1 for a zero
        limit); inf for a value that is not a number (the metric is undefined for this run)."""
        if math.isnan(value):
            return math.inf
        return max(0.0, (value - self.limit) / (abs(self.limit) or 1.0))

    def __str__(self) -> str:
        return f"{self.metric} <= {self.limit:g}"


def requirements_from_table(table: object, where: str) -> tuple[Requirement, ...]:
    """Requirements from a {metric: limit} table (`[tune.requirements]`); ConfigError naming
    `where.metric` for an unknown metric or a limit that is not a finite number."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table of metric = limit (metrics: {', '.join(METRIC_NAMES)})")
    requirements = []
    for metric, limit in table.items():
        if metric not in METRIC_NAMES:
            raise ConfigError(f"{where}.{metric}: unknown metric (metrics: {', '.join(METRIC_NAMES)})")
        if isinstance(limit, bool) or not isinstance(limit, numbers.Real) or not math.isfinite(limit):
            raise ConfigError(f"{where}.{metric} = {limit!r} must be a finite number (the metric's upper limit)")
        requirements.append(Requirement(metric, float(limit)))
    return tuple(requirements)


def parse_require(text: str) -> tuple[str, float]:
    """(metric, limit) of a `--require NAME<=VALUE` flag; ConfigError naming the flag otherwise."""
    match = _FLAG.match(text)
    if not match:
        raise ConfigError(f"--require {text!r} must read NAME<=VALUE, e.g. peak_abs_u<=60")
    metric, value = match.groups()
    if metric not in METRIC_NAMES:
        raise ConfigError(f"--require {text!r}: unknown metric {metric!r} (metrics: {', '.join(METRIC_NAMES)})")
    try:
        limit = float(value)
    except ValueError:
        raise ConfigError(f"--require {text!r}: the limit {value!r} is not a number") from None
    if not math.isfinite(limit):
        raise ConfigError(f"--require {text!r}: the limit {value!r} must be a finite number")
    return metric, limit


def violation(values: Mapping[str, float], requirements: Iterable[Requirement]) -> float:
    """The total normalized violation of the requirements by the metric values (0: all met)."""
    return sum(r.excess(values[r.metric]) for r in requirements)


def score(J: float, total_violation: float) -> float:
    """The scalar that orders designs by Deb's rules (module docstring)."""
    if not math.isfinite(J):
        return math.inf
    return J if total_violation == 0.0 else INFEASIBLE * (1.0 + total_violation)


def aggregate(per_scenario: Sequence[Mapping[str, float]], metrics: Iterable[str], how: str) -> dict[str, float]:
    """Each metric's worst (largest) or mean value over the scenarios."""
    result = {}
    for m in metrics:
        column = [float(values[m]) for values in per_scenario]
        if any(math.isnan(v) for v in column):
            result[m] = math.nan
        else:
            result[m] = max(column) if how == "worst" else sum(column) / len(column)
    return result


def lower_bounds(samples, metrics: Iterable[str], roles: Roles) -> dict[str, float]:
    """For each MONOTONE metric among `metrics`, its value on the samples recorded so far: a lower
    bound of the whole run's value (0 where it is not defined yet, e.g. an after-2-s figure
    before 2 s; every monotone metric is >= 0). Other metrics are left out (no bound)."""
    wanted = [m for m in metrics if m in MONOTONE]
    if not wanted or len(samples) == 0:
        return dict.fromkeys(wanted, 0.0)
    values = tracking_metrics(samples, roles).as_dict()
    return {m: 0.0 if math.isnan(values[m]) else values[m] for m in wanted}
