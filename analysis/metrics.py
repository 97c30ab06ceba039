"""Tracking metrics a control engineer checks, from recorded samples.

e = yr - y on the measured output (docs/model.md); integrals by the trapezoidal rule over the
recorded samples, so they are as accurate as the output interval allows.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from functools import reduce

import numpy as np

from fmus.components.problem import Roles

SETTLING_BAND = 0.02  # 2 % of the reference level


@dataclass(frozen=True)
class TrackingMetrics:
    """Tracking, effort and estimation figures of one run."""

    rmse: float
    mae: float
    max_abs_e: float
    rmse_after_2s: float
    mae_after_2s: float
    max_abs_e_after_2s: float
    iae: float
    ise: float
    itae: float
    overshoot: float  # largest excursion of y above yr after y first reaches yr
    settling_time: float  # from when |e| stays within 2 % of |yr| to the end (the horizon if never)
    control_energy: float
    peak_abs_u: float
    estimation_error: float  # integral of ||x - xhat|| dt
    estimation_rmse: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def table(self) -> str:
        """Aligned 'name  value' lines for the terminal."""
        return "\n".join(f"  {name:<20} {value:.6g}" for name, value in self.as_dict().items())


METRIC_NAMES = tuple(f.name for f in fields(TrackingMetrics))  # the per-run metrics, in one place
# The metrics that read the estimates role: a study without estimates has none of them.
ESTIMATION_METRICS = ("estimation_error", "estimation_rmse")


def metric_names(roles: Roles) -> tuple[str, ...]:
    """The metrics a loop with these roles has (no estimation metrics without estimates)."""
    return tuple(m for m in METRIC_NAMES if roles.estimates or m not in ESTIMATION_METRICS)


def estimation_distance(samples, roles: Roles) -> np.ndarray | None:
    """||x - xhat|| over the estimates' pairs at every sample, None without estimates."""
    if not roles.estimates:
        return None
    errors = [samples[state] - samples[estimate] for state, estimate in roles.estimates]
    return np.abs(errors[0]) if len(errors) == 1 else reduce(np.hypot, errors)


def tracking_metrics(samples, roles: Roles) -> TrackingMetrics:
    """Metrics from samples with a time column and the columns the roles name (the estimation
    metrics NaN without estimates)."""
    t = samples["time"]
    yr, y = samples[roles.reference], samples[roles.output]
    e = yr - y
    u = samples[roles.input]
    late = t >= roles.transient
    distance = estimation_distance(samples, roles)
    if distance is None:
        distance = np.full_like(t, np.nan)
    return TrackingMetrics(
        rmse=float(np.sqrt(np.mean(e**2))),
        mae=float(np.mean(np.abs(e))),
        max_abs_e=float(np.max(np.abs(e))),
        rmse_after_2s=float(np.sqrt(np.mean(e[late] ** 2))) if late.any() else float("nan"),
        mae_after_2s=float(np.mean(np.abs(e[late]))) if late.any() else float("nan"),
        max_abs_e_after_2s=float(np.max(np.abs(e[late]))) if late.any() else float("nan"),
        iae=float(np.trapezoid(np.abs(e), t)),
        ise=float(np.trapezoid(e**2, t)),
        itae=float(np.trapezoid(t * np.abs(e), t)),
        overshoot=overshoot(t, yr, y),
        settling_time=settling_time(t, yr, y),
        control_energy=float(np.trapezoid(u**2, t)),
        peak_abs_u=float(np.max(np.abs(u))),
        estimation_error=float(np.trapezoid(distance, t)),
        estimation_rmse=float(np.sqrt(np.mean(distance**2))),
    )


def overshoot(t: np.ndarray, yr: np.ndarray, y: np.ndarray) -> float:
    """max(y - yr) after y first reaches yr (0 if it never does or never exceeds it)."""
    reached = np.flatnonzero(y >= yr)
    if reached.size == 0:
        return 0.0
    return float(max(0.0, np.max((y - yr)[reached[0] :])))


def settling_time(t: np.ndarray, yr: np.ndarray, y: np.ndarray, band: float = SETTLING_BAND) -> float:
    """The time after which |yr - y| stays within band*|yr|; the last sample's time if it never
    settles, the first one's if it never leaves the band."""
    outside = np.flatnonzero(np.abs(yr - y) > band * np.abs(yr))
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[min(last + 1, len(t) - 1)])


def sample_std(values: np.ndarray) -> float:
    """The sample standard deviation (ddof=1), 0 where the values differ only by rounding
    (a spread below 1e-12 of their size: e.g. peak |u| set by the same actuator limit in every
    run, whose std would otherwise print as 1.557e-14). NaN for fewer than two values."""
    if values.size < 2:
        return float("nan")
    std = float(values.std(ddof=1))
    return 0.0 if std <= 1e-12 * float(np.max(np.abs(values))) else std


STATISTICS = ("mean", "std", "min", "max", "p5", "p50", "p95")


def metric_statistics(values: Iterable[float]) -> dict[str, float]:
    """mean, std (sample, ddof=1), min, max, p5, p50, p95 (numpy's linear percentiles) and n of
    the finite values; NaN statistics when there are none (std needs two)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if not v.size:
        return dict.fromkeys(STATISTICS, math.nan) | {"n": 0}
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return {
        "mean": float(v.mean()),
        "std": sample_std(v),
        "min": float(v.min()),
        "max": float(v.max()),
        "p5": float(p5),
        "p50": float(p50),
        "p95": float(p95),
        "n": int(v.size),
    }


def count_within(values: Iterable[float | None], limit: float) -> tuple[int, int]:
    """(runs whose metric is <= limit, runs): a requirement met; a run without a value (a failed
    run: None or NaN) does not meet it."""
    v = list(values)
    return sum(x is not None and x <= limit for x in v), len(v)


def share_within(values: Iterable[float | None], limit: float) -> float:
    """The share of runs whose metric is <= limit (count_within); NaN for no runs."""
    met, n = count_within(values, limit)
    return met / n if n else math.nan


DEFAULT_CONFIDENCE = 0.95


def share_interval(successes: int, n: int, confidence: float = DEFAULT_CONFIDENCE) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval, at the given confidence level, of the share behind
    `successes` of `n` runs: what a share of a campaign's runs says about all plants of the box.
    (NaN, NaN) for no runs."""
    if n == 0:
        return math.nan, math.nan
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def interval_text(low: float, high: float, decimals: int = 0) -> str:
    """A share's interval as the CLI and the report write it, e.g. "78-99%"; n/a when undefined."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "n/a"
    return f"{low:.{decimals}%}-{high:.{decimals}%}".replace("%-", "-")
