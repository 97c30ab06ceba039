"""Which uncertain parameter drives a metric: Sobol indices from a Saltelli design (SALib), or,
for any other sample, rank correlations labelled as the cheaper indicator they are.

Model-free: parameters are names with bounds, runs are rows of values; the campaign supplies both.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

SOBOL = "sobol"
RANK = "rank_correlation"
MIN_RANK_RUNS = 3  # a rank correlation of two points says nothing


def _problem(bounds: Mapping[str, Sequence[float]]) -> dict:
    return {"num_vars": len(bounds), "names": list(bounds), "bounds": [list(map(float, b)) for b in bounds.values()]}


def saltelli_points(bounds: Mapping[str, Sequence[float]], base: int, seed: int) -> np.ndarray:
    """The N(2k+2) points of Saltelli's scheme (SALib's scrambled Sobol' sampler, second-order
    indices included) for N = `base` samples over k = len(bounds) ranges, in SALib's order, which
    `sobol_indices` expects back."""
    from SALib.sample import sobol

    return sobol.sample(_problem(bounds), base, calc_second_order=True, scramble=True, seed=seed)


def saltelli_runs(k: int, base: int) -> int:
    """How many runs a Saltelli design of `base` samples over k ranges takes."""
    return base * (2 * k + 2)


def sobol_indices(bounds: Mapping[str, Sequence[float]], values: Sequence[float], confidence: float, seed: int) -> dict:
    """First-order (S1) and total (ST) Sobol indices of one metric over the Saltelli points, each
    with the half-width of its bootstrap interval at `confidence` (SALib's analyze.sobol), by
    parameter name. Refused (ValueError) unless every run gave a finite value: a missing run breaks
    the scheme's pairing."""
    from SALib.analyze import sobol

    y = np.asarray(values, dtype=float)
    if not np.isfinite(y).all():
        raise ValueError(f"{int((~np.isfinite(y)).sum())} of {y.size} runs gave no value")
    if np.ptp(y) == 0:  # a constant metric: no variance to share out
        zeros = dict.fromkeys(bounds, 0.0)
        return {"S1": zeros, "S1_conf": zeros, "ST": zeros, "ST_conf": zeros}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        found = sobol.analyze(_problem(bounds), y, calc_second_order=True, conf_level=confidence, seed=seed)
    names = list(bounds)
    return {key: dict(zip(names, map(float, found[key]), strict=True)) for key in ("S1", "S1_conf", "ST", "ST_conf")}


def rank_correlations(points: Mapping[str, Sequence[float]], values: Sequence[float]) -> dict:
    """Spearman's rank correlation of a metric with each parameter, and its p-value, over the
    runs with a finite value: an indicator of which parameter a metric follows, not a share of
    its variance. Refused (ValueError) with fewer than MIN_RANK_RUNS such runs."""
    from scipy.stats import spearmanr

    y = np.asarray(values, dtype=float)
    ok = np.isfinite(y)
    if ok.sum() < MIN_RANK_RUNS:
        raise ValueError(f"{int(ok.sum())} runs gave a value; rank correlations need {MIN_RANK_RUNS}")
    rho, p = {}, {}
    for name, column in points.items():
        x = np.asarray(column, dtype=float)[ok]
        if np.ptp(x) == 0 or np.ptp(y[ok]) == 0:
            rho[name], p[name] = math.nan, math.nan  # a constant column: no ranking
            continue
        found = spearmanr(x, y[ok])
        rho[name], p[name] = float(found.statistic), float(found.pvalue)
    return {"spearman": rho, "p_value": p, "runs": int(ok.sum())}
