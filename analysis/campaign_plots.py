"""Figures of a Monte Carlo campaign, after the paper's Figs. 9-14 (matplotlib, Agg backend).

Every function takes plain data (dicts of numpy arrays keyed by controller name, in display
order), writes one PNG and returns its path; `analysis.report` decides what to draw.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import ScalarFormatter  # noqa: E402

from analysis.plots import _save  # noqa: E402  (tight layout, dpi, close: one convention for all figures)
from analysis.traces import Trace  # noqa: E402  (column name -> samples, as analysis.traces reads them)
from fmus.components.problem import TRANSIENT, Roles  # noqa: E402

LATE = TRANSIENT  # s: the "after the transient" window of the *_after_2s metrics
LABELS = {
    "rmse": "RMSE",
    "mae": "MAE",
    "max_abs_e": "max |e|",
    "rmse_after_2s": "RMSE (t ≥ 2 s)",
    "mae_after_2s": "MAE (t ≥ 2 s)",
    "max_abs_e_after_2s": "max |e| (t ≥ 2 s)",
    "iae": "IAE",
    "ise": "ISE",
    "itae": "ITAE",
    "overshoot": "overshoot",
    "settling_time": "settling time [s]",
    "control_energy": "∫u² dt",
    "peak_abs_u": "peak |u|",
    "estimation_error": "∫‖x − x̂‖ dt",
    "estimation_rmse": "RMS ‖x − x̂‖",
    "wall_time_s": "wall time per run [s]",
    "stepping_time_s": "stepping time per run [s]",
    "real_time_factor": "real-time factor (simulated s per s of stepping)",
    "failed_share": "failed share",
}


def label(metric: str) -> str:
    """Display name of a metric column."""
    return LABELS.get(metric, metric)


def colors(names: Sequence[str]) -> dict[str, tuple]:
    """One colour per controller, the same in every figure."""
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {name: cmap(i % cmap.N) for i, name in enumerate(names)}


def trace_roles(trace: Trace) -> Roles:
    """The roles of a campaign trace, from the order of its columns (orchestrator.runs.trace_columns:
    time, reference, output, input, the estimated states, their estimates)."""
    reference, output, control, *rest = list(trace)[1:]
    half = len(rest) // 2
    return Roles(reference, output, control, tuple(zip(rest[:half], rest[half:], strict=True)))


def _reference(trace: Trace) -> np.ndarray:
    return trace[trace_roles(trace).reference]


def _output(trace: Trace) -> np.ndarray:
    return trace[trace_roles(trace).output]


def _error(trace: Trace) -> np.ndarray:
    return _reference(trace) - _output(trace)


def _on_grid(grid: np.ndarray, traces: Sequence[Trace], signal) -> np.ndarray:
    """signal(trace) of every trace interpolated on grid (NaN outside a trace's time span)."""
    return np.array([np.interp(grid, tr["time"], signal(tr), left=np.nan, right=np.nan) for tr in traces])


def _envelope(curves: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise min and max over the runs (rows), ignoring NaN, on the masked samples."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns where no run reaches
        return np.nanmin(curves, 0)[mask], np.nanmax(curves, 0)[mask]


def _late_limits(t: np.ndarray, *curves: np.ndarray, pad: float = 0.08) -> tuple[float, float] | None:
    """y-limits covering the curves for t >= LATE (None when nothing is finite there)."""
    values = np.concatenate([c[..., t >= LATE].ravel() for c in curves])
    values = values[np.isfinite(values)]
    if not values.size:
        return None
    lo, hi = float(values.min()), float(values.max())
    margin = pad * (hi - lo) or 0.05 * max(abs(hi), 1.0)
    return lo - margin, hi + margin


def _finish_axes(axes) -> None:
    for ax in np.ravel(axes):
        ax.grid(True, alpha=0.3)
        formatter = ax.yaxis.get_major_formatter()
        if isinstance(formatter, ScalarFormatter):
            formatter.set_useOffset(False)  # no "1e-14+4.5e-2" offset on a metric that barely varies


def plot_tracking(name: str, median: Trace, traces: Sequence[Trace], color, path: Path) -> Path:
    """Fig. 9-11 of one controller: y vs yr and e = yr - y for the median run with the min/max
    envelope over all traces; left the whole horizon, right t >= 2 s."""
    t = median["time"]
    y = _on_grid(t, traces, _output)
    e = _on_grid(t, traces, _error)
    fig, axes = plt.subplots(2, 2, sharex="col", figsize=(11, 6), gridspec_kw={"height_ratios": [3, 2]})
    late = t >= LATE
    for col, mask in enumerate((np.ones_like(t, dtype=bool), late)):
        top, bottom = axes[0, col], axes[1, col]
        top.fill_between(
            t[mask], *_envelope(y, mask), color=color, alpha=0.25, lw=0, label=f"envelope of {len(traces)} runs"
        )
        bottom.fill_between(t[mask], *_envelope(e, mask), color=color, alpha=0.25, lw=0)
        top.plot(t[mask], _reference(median)[mask], "k--", lw=1.2, label="reference yr")
        top.plot(t[mask], _output(median)[mask], color=color, lw=1.5, label="median run y")
        bottom.plot(t[mask], _error(median)[mask], color=color, lw=1.2)
        bottom.axhline(0.0, color="k", lw=0.6)
        bottom.set_xlabel("time [s]")
    axes[0, 0].set_ylabel(f"y = {trace_roles(median).output}")
    axes[1, 0].set_ylabel("e = yr − y")
    axes[0, 0].set_title("whole horizon")
    axes[0, 1].set_title(f"after the transient (t ≥ {LATE:g} s)")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    for row, curves in ((0, (y, _reference(median))), (1, (e,))):
        limits = _late_limits(t, *curves)
        if limits:
            axes[row, 1].set_ylim(*limits)
    _finish_axes(axes)
    fig.suptitle(f"Tracking of {name}: median run and envelope over the draws")
    return _save(fig, path)


def plot_tracking_overlay(medians: Mapping[str, Trace], palette: Mapping[str, tuple], path: Path) -> Path:
    """All controllers' median runs on one figure: y vs yr, and e for t >= 2 s (Figs. 10-11)."""
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(10, 6.5))
    first = next(iter(medians.values()))
    axes[0].plot(first["time"], _reference(first), "k--", lw=1.2, label="reference yr")
    for name, tr in medians.items():
        axes[0].plot(tr["time"], _output(tr), color=palette[name], lw=1.3, label=name)
        late = tr["time"] >= LATE
        axes[1].plot(tr["time"][late], _error(tr)[late], color=palette[name], lw=1.2, label=name)
    axes[1].axhline(0.0, color="k", lw=0.6)
    axes[0].set_ylabel(f"y = {trace_roles(first).output}")
    axes[1].set_ylabel(f"e = yr − y (t ≥ {LATE:g} s)")
    axes[1].set_xlabel("time [s]")
    axes[0].legend(loc="lower right", fontsize=8, ncol=min(4, len(medians) + 1))
    _finish_axes(axes)
    fig.suptitle("Median run of each controller")
    return _save(fig, path)


def plot_error_statistics(
    stats: Mapping[str, Mapping[str, Mapping[str, float]]],
    palette: Mapping[str, tuple],
    path: Path,
    band: Mapping[str, tuple[float, float]],
    metrics: Sequence[str] = ("rmse", "mae", "max_abs_e", "rmse_after_2s", "max_abs_e_after_2s"),
) -> Path:
    """Fig. 12: per metric, the mean over the ok runs of each controller (error bars p5-p95),
    each on its own scale, against the paper's reported range (grey band; band[metric])."""
    names = list(stats)
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(2.2 * len(metrics) + 0.45 * len(metrics) * len(names), 4.2), squeeze=False
    )
    x = np.arange(len(names))
    for ax, metric in zip(axes[0], metrics, strict=True):
        s = [stats[n].get(metric, {}) for n in names]
        mean = np.array([v.get("mean", np.nan) for v in s])
        low = np.clip(mean - np.array([v.get("p5", np.nan) for v in s]), 0, None)
        high = np.clip(np.array([v.get("p95", np.nan) for v in s]) - mean, 0, None)
        ax.bar(x, mean, 0.7, yerr=[low, high], capsize=4, color=[palette[n] for n in names], error_kw={"lw": 1})
        if metric in band:
            ax.axhspan(*band[metric], color="0.3", alpha=0.18, lw=0, label="paper's reported range")
        ax.set_xticks(
            x, names, rotation=30 if len(names) > 2 else 0, ha="right" if len(names) > 2 else "center", fontsize=8
        )
        ax.set_title(label(metric), fontsize=10)
    axes[0, 0].set_ylabel("mean over the ok runs (bars: p5-p95)")
    axes[0, 0].legend(fontsize=8, loc="lower right")
    _finish_axes(axes)
    fig.suptitle("Error statistics per controller")
    return _save(fig, path)


def _boxes(ax, values: Mapping[str, np.ndarray], palette: Mapping[str, tuple]) -> None:
    """Box plot per controller with the runs jittered on top (empty controllers are skipped)."""
    rng = np.random.default_rng(0)
    names = [n for n, v in values.items() if np.size(v)]
    positions = np.arange(1, len(names) + 1)
    if names:
        ax.boxplot(
            [values[n] for n in names], positions=positions, widths=0.6, showfliers=False, medianprops={"color": "k"}
        )
        for p, n in zip(positions, names, strict=True):
            ax.plot(
                p + rng.uniform(-0.18, 0.18, np.size(values[n])), values[n], "o", ms=3.5, color=palette[n], alpha=0.75
            )
    ax.set_xticks(positions, names, rotation=20 if len(names) > 3 else 0, ha="right" if len(names) > 3 else "center")
    ax.set_xlim(0.4, max(len(names), 1) + 0.6)
    every = np.concatenate([np.ravel(values[n]) for n in names]) if names else np.array([])
    every = every[np.isfinite(every)]
    if every.size and np.ptp(every) <= 1e-9 * max(np.max(np.abs(every)), 1e-300):  # flat: no rounding-noise axis
        centre = float(every[0])
        half = 0.05 * abs(centre) or 0.05
        ax.set_ylim(centre - half, centre + half)


def plot_wall_time(costs: Mapping[str, Mapping[str, np.ndarray]], palette: Mapping[str, tuple], path: Path) -> Path:
    """Fig. 13: what each run cost per controller (box and runs), a panel per cost metric
    (costs: metric -> controller -> values): wall time, and where recorded stepping time and
    real-time factor."""
    shown = {m: v for m, v in costs.items() if any(len(x) for x in v.values())} or dict(list(costs.items())[:1])
    width = max(6, 1.4 * max(len(v) for v in shown.values()) + 3)
    fig, axes = plt.subplots(1, len(shown), figsize=(width * len(shown) * 0.75, 4), squeeze=False)
    for ax, (metric, values) in zip(axes.ravel(), shown.items(), strict=True):
        _boxes(ax, values, palette)
        ax.set_ylabel(label(metric), fontsize=9)
    _finish_axes(axes)
    fig.suptitle("Computational cost of each run")
    return _save(fig, path)


def plot_metric_boxes(
    values: Mapping[str, Mapping[str, np.ndarray]],
    palette: Mapping[str, tuple],
    path: Path,
    ncols: int = 4,
    limits: Mapping[str, float] | None = None,
) -> Path:
    """Spread of each metric over the draws: one box plot per metric, one box per controller,
    and a requirement's limit as a dashed line on its metric's panel.

    values: metric -> controller -> values of the ok runs; limits: metric -> upper limit."""
    metrics = list(values)
    nrows = max(1, -(-len(metrics) // ncols))
    n_ctrl = max((len(v) for v in values.values()), default=1)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols + 0.3 * n_ctrl, 2.9 * nrows), squeeze=False)
    for ax, metric in zip(axes.ravel(), metrics, strict=False):
        _boxes(ax, values[metric], palette)
        _limit_line(ax, (limits or {}).get(metric), "h")
        ax.set_title(label(metric), fontsize=10)
        ax.tick_params(labelsize=8)
    for ax in axes.ravel()[len(metrics) :]:
        ax.set_visible(False)
    _finish_axes(axes)
    fig.suptitle("Spread of each metric over the draws (ok runs)")
    return _save(fig, path)


def _limit_line(ax, limit: float | None, orientation: str) -> None:
    """A requirement's upper limit on a metric's panel: a dashed red line, labelled."""
    if limit is None:
        return
    line = ax.axhline if orientation == "h" else ax.axvline
    line(limit, color="tab:red", ls="--", lw=1.2, zorder=3)
    ax.annotate(
        f"limit {limit:g}",
        (1.0, limit) if orientation == "h" else (limit, 1.0),
        xycoords=("axes fraction", "data") if orientation == "h" else ("data", "axes fraction"),
        xytext=(-2, 2),
        textcoords="offset points",
        ha="right",
        va="bottom",
        fontsize=7,
        color="tab:red",
    )


def plot_sensitivity(
    metric: str,
    parameters: Sequence[str],
    draws: Mapping[str, Mapping[str, np.ndarray]],
    values: Mapping[str, np.ndarray],
    palette: Mapping[str, tuple],
    path: Path,
) -> Path:
    """metric against each drawn parameter, one dot per ok run, coloured by controller.

    draws: controller -> parameter -> drawn values (aligned with values[controller])."""
    fig, axes = plt.subplots(1, len(parameters), figsize=(3.6 * len(parameters) + 1, 3.6), squeeze=False, sharey=True)
    for ax, p in zip(axes[0], parameters, strict=True):
        for name, v in values.items():
            ax.plot(draws[name][p], v, "o", ms=4, alpha=0.75, color=palette[name], label=name)
        ax.set_xlabel(p)
    axes[0, 0].set_ylabel(label(metric))
    axes[0, -1].legend(fontsize=8)
    _finish_axes(axes)
    fig.suptitle(f"{label(metric)} against the drawn parameters")
    return _save(fig, path)


def unique_lowest(values: np.ndarray, rtol: float = 1e-9) -> int | None:
    """Index of the value lower than every other (beyond rtol), or None for a tie or no values."""
    finite = np.flatnonzero(np.isfinite(values))
    if not finite.size:
        return None
    best = finite[np.argmin(values[finite])]
    ties = np.isclose(values[finite], values[best], rtol=rtol, atol=0.0)
    return int(best) if ties.sum() == 1 else None


def _share_error_bars(ax, shares: np.ndarray, intervals: Sequence[tuple[float, float]]) -> None:
    """Horizontal error bars from each share (bar k of a barh chart) to its interval's ends; none
    where there is no run."""
    low = np.array([lo for lo, _ in intervals], dtype=float)
    high = np.array([hi for _, hi in intervals], dtype=float)
    known = np.isfinite(shares) & np.isfinite(low) & np.isfinite(high)
    if known.any():
        at = np.flatnonzero(known)
        ax.errorbar(
            shares[known],
            at,
            xerr=[shares[known] - low[known], high[known] - shares[known]],
            fmt="none",
            ecolor="k",
            capsize=3,
            lw=1,
            zorder=4,
        )


def plot_requirement_shares(
    limits: Mapping[str, float],
    counts: Mapping[str, Mapping[str, tuple[int, int]]],
    confidence: float,
    palette: Mapping[str, tuple],
    path: Path,
) -> Path:
    """One panel per requirement: the share of each controller's runs meeting it (counts: metric
    -> name -> (met, runs)) as a bar with its exact interval at `confidence` as an error bar."""
    from analysis.metrics import share_interval

    fig, axes = plt.subplots(1, len(limits), figsize=(4.2 * len(limits) + 0.8, 0.4 * len(palette) + 1.8), squeeze=False)
    for ax, (metric, limit) in zip(axes.ravel(), limits.items(), strict=True):
        names = list(counts[metric])
        shares = np.array([met / n if n else np.nan for met, n in counts[metric].values()], dtype=float)
        ax.barh(names, np.nan_to_num(shares), color=[palette[n] for n in names])
        _share_error_bars(ax, shares, [share_interval(met, n, confidence) for met, n in counts[metric].values()])
        ax.set_xlim(0.0, 1.05)
        ax.set_title(f"{label(metric)} <= {limit:g}", fontsize=10)
        ax.set_xlabel(f"share of runs meeting it ({confidence:.0%} interval)", fontsize=8)
        ax.invert_yaxis()
        ax.tick_params(labelsize=8)
    _finish_axes(axes)
    fig.suptitle("Requirements: the share of runs meeting each, with its exact (Clopper-Pearson) interval")
    return _save(fig, path)


def plot_sobol(found: Mapping, metrics: Sequence[str], path: Path) -> Path:
    """One panel per controller of a campaign's sensitivity.json: for each metric, a bar per
    drawn parameter, the total Sobol index (first-order hatched beside it, both with their
    bootstrap half-widths) or, without a Saltelli design, Spearman's rank correlation."""
    sobol = found["method"] == "sobol"
    names = list(found["parameters"])
    controllers = list(found["controllers"])
    fig, axes = plt.subplots(
        1,
        len(controllers),
        figsize=(4.6 * len(controllers) + 0.6, 0.5 * len(metrics) * len(names) + 1.8),
        squeeze=False,
    )
    height = 0.8 / len(names)
    shades = plt.get_cmap("tab10")
    for ax, controller in zip(axes.ravel(), controllers, strict=True):
        for j, name in enumerate(names):
            at = np.arange(len(metrics)) + (j - (len(names) - 1) / 2) * height
            entries = [found["controllers"][controller].get(m, {}) for m in metrics]
            if sobol:
                for key, hatch, shift in (("ST", None, 0.0), ("S1", "//", height / 2)):
                    v = np.array([e.get(key, {}).get(name, np.nan) for e in entries], dtype=float)
                    err = np.array([e.get(key + "_conf", {}).get(name, np.nan) for e in entries], dtype=float)
                    ax.barh(
                        at + shift - height / 4,
                        np.nan_to_num(v),
                        height / 2,
                        xerr=np.nan_to_num(err),
                        color=shades(j),
                        hatch=hatch,
                        alpha=1.0 if hatch is None else 0.5,
                        label=f"{name} {key}",
                        error_kw={"lw": 0.8, "capsize": 2},
                    )
            else:
                v = np.array([e.get("spearman", {}).get(name, np.nan) for e in entries], dtype=float)
                ax.barh(at, np.nan_to_num(v), height, color=shades(j), label=name)
        ax.set_yticks(np.arange(len(metrics)), [label(m) for m in metrics], fontsize=8)
        if not sobol:
            ax.set_xlim(-1.05, 1.05)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_title(controller, fontsize=10)
        ax.set_xlabel("Sobol index (ST solid, S1 hatched)" if sobol else "Spearman rank correlation", fontsize=8)
        ax.invert_yaxis()
        ax.tick_params(labelsize=8)
    axes.ravel()[-1].legend(fontsize=7, loc="lower right")
    _finish_axes(axes)
    fig.suptitle(
        "Which drawn parameter drives each metric: Sobol indices"
        if sobol
        else "Which drawn parameter each metric follows: rank correlations (an indicator, not Sobol indices)"
    )
    return _save(fig, path)


def plot_dashboard(
    stats: Mapping[str, Mapping[str, Mapping[str, float]]],
    failed_share: Mapping[str, float],
    metrics: Sequence[str],
    palette: Mapping[str, tuple],
    path: Path,
    limits: Mapping[str, float] | None = None,
    failed_intervals: Mapping[str, tuple[float, float]] | None = None,
) -> Path:
    """Fig. 14: one horizontal bar chart per key metric (mean over the ok runs) plus the failed
    share (with its interval, failed_intervals: name -> (low, high), as an error bar); lower is
    better everywhere; a bar lower than every other is outlined, a tie is not; a requirement's
    limit (limits: metric -> upper limit) is a dashed line on its panel."""
    panels = [(m, {n: stats[n].get(m, {}).get("mean", np.nan) for n in stats}) for m in metrics]
    panels.append(("failed_share", dict(failed_share)))
    ncols = 4
    nrows = -(-len(panels) // ncols)
    names = list(stats)
    fig, axes = plt.subplots(nrows, ncols, figsize=(15, (0.35 * len(names) + 1.6) * nrows + 0.6), squeeze=False)
    for ax, (metric, by_name) in zip(axes.ravel(), panels, strict=False):
        v = np.array([by_name[n] for n in names], dtype=float)
        bars = ax.barh(names, np.nan_to_num(v), color=[palette[n] for n in names])
        best = unique_lowest(v)
        if best is not None:
            bars[best].set(edgecolor="k", linewidth=2)
        if metric == "failed_share" and failed_intervals:
            _share_error_bars(ax, v, [failed_intervals[n] for n in names])
        if not np.nan_to_num(v).any():  # all zero (nothing failed): a fixed axis, not a degenerate one
            ax.set_xlim(0.0, 1.0)
        for bar, value in zip(bars, v, strict=True):
            text = f"{value:.3g}" if np.isfinite(value) else "n/a"
            ax.annotate(
                text,
                (bar.get_width(), bar.get_y() + bar.get_height() / 2),
                xytext=(3, 0),
                textcoords="offset points",
                va="center",
                fontsize=8,
            )
        _limit_line(ax, (limits or {}).get(metric), "v")
        ax.set_title(label(metric), fontsize=10)
        ax.invert_yaxis()
        ax.margins(x=0.25)
        ax.tick_params(labelsize=8)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    _finish_axes(axes)
    fig.suptitle("Summary dashboard: mean over the ok runs (outlined: lower than every other)")
    return _save(fig, path)


def plot_run_detail(trace: Trace, title: str, color, path: Path) -> Path:
    """One run in four panels: y vs yr, e, u, and the states with the observer's estimates."""
    t = trace["time"]
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(11, 6))
    roles = trace_roles(trace)
    axes[0, 0].plot(t, trace[roles.reference], "k--", lw=1.2, label=f"reference {roles.reference}")
    axes[0, 0].plot(t, trace[roles.output], color=color, label=f"output {roles.output}")
    axes[0, 0].set_ylabel("y")
    axes[0, 0].legend(fontsize=8, loc="lower right")
    axes[1, 0].plot(t, _error(trace), color=color)
    axes[1, 0].axhline(0.0, color="k", lw=0.6)
    axes[1, 0].set_ylabel("e = yr − y")
    limits = _late_limits(t, _error(trace)[None, :])
    if limits:  # the transient error (about 4 at t = 0) would flatten the rest
        lo, hi = limits
        axes[1, 0].set_ylim(min(lo, -0.1), max(hi, 0.1))
        axes[1, 0].set_title(f"zoomed on t ≥ {LATE:g} s", fontsize=9)
    axes[0, 1].plot(t, trace[roles.input], color="tab:red")
    axes[0, 1].set_ylabel("u")
    for k, (state, estimate) in enumerate(roles.estimates):
        style = f"C{k}"
        axes[1, 1].plot(t, trace[state], color=style, label=state)
        axes[1, 1].plot(t, trace[estimate], "--", color=style, label=estimate)
    axes[1, 1].set_ylabel("states, estimates")
    axes[1, 1].legend(fontsize=8, loc="best")
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    _finish_axes(axes)
    fig.suptitle(title)
    return _save(fig, path)
