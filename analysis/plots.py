"""Figures of a closed-loop run, after the paper's Figs. 7-9, and of a tune (Figs. 5-6).

The variables drawn are the ones a study's roles name (fmus.components.problem.Roles); time
is in seconds, as the FMUs declare it. The tracking figure adds the error after the start-up transient on a scale of
its own: the start-up transient (in the paper's loop e(0) = 4) would hide a steady error of a few 0.01."""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path

import matplotlib
import numpy as np

from fmus.components.problem import Roles

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

TIME = "time t [s]"


def plot_run(samples, out_dir: Path | str, roles: Roles, title: str = "") -> list[Path]:
    """Write states.png (each estimated state and its estimate, Fig. 7; none without
    estimates), control.png (Fig. 8) and tracking.png (Fig. 9) of the variables the roles name
    into out_dir; return their paths."""
    out_dir = Path(out_dir)
    t = samples["time"]
    written = []

    if roles.estimates:
        fig, axes = plt.subplots(len(roles.estimates), 1, sharex=True, figsize=(8, 3 * len(roles.estimates)))
        for ax, (state, estimate) in zip(np.atleast_1d(axes), roles.estimates, strict=True):
            ax.plot(t, samples[state], label=state)
            ax.plot(t, samples[estimate], "--", label=f"estimate {estimate}")
            ax.set_ylabel(state)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best")
        np.atleast_1d(axes)[-1].set_xlabel(TIME)
        fig.suptitle(f"Fig. 7: states and their observer estimates {title}".strip())
        written.append(_save(fig, out_dir / "states.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, samples[roles.input], color="tab:red")
    ax.set_xlabel(TIME)
    ax.set_ylabel(f"u = {roles.input}")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"Fig. 8: control input {title}".strip())
    written.append(_save(fig, out_dir / "control.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), gridspec_kw={"height_ratios": [2, 1, 1]})
    e = samples[roles.reference] - samples[roles.output]
    axes[0].plot(t, samples[roles.reference], "k--", label=f"reference {roles.reference}")
    axes[0].plot(t, samples[roles.output], label=f"output {roles.output}")
    axes[0].set_ylabel(f"y = {roles.output}")
    axes[0].legend(loc="best")
    axes[1].plot(t, e, color="tab:purple")
    axes[1].set_ylabel("e = yr - y")
    late = t >= roles.transient
    axes[2].plot(t[late], e[late], color="tab:purple")
    axes[2].set_ylabel(f"e for t >= {roles.transient:g} s")
    axes[1].sharex(axes[0])
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlabel(TIME)
    fig.suptitle(f"Fig. 9: reference tracking, and the error after the start-up transient {title}".strip())
    written.append(_save(fig, out_dir / "tracking.png"))
    return written


PNG_COMPRESSION = 1  # zlib's fastest level: the same pixels as Pillow's default 6, files about 15% larger


def _save(fig, path: Path) -> Path:
    """Lay out, write and close a figure (every figure of the package goes through here). The PNG
    is compressed at PNG_COMPRESSION: encoding at the default level was a fifth of a report's
    time in savefig, for files the report links and nobody stores by the thousand."""
    fig.tight_layout()
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": PNG_COMPRESSION})
    plt.close(fig)
    return path


def plot_convergence(
    convergence_csv: Path | str,
    out_dir: Path | str,
    names: list[str],
    bounds: dict | None = None,
    log: Collection[str] = (),
) -> list[Path]:
    """convergence.png (best J per iteration, Fig. 5; with requirements, the iterations whose best
    design is still infeasible marked) and gains.png (each gain, Fig. 6, with its search bounds
    when given: name -> (low, high); the names in `log` on a log axis, as they were searched);
    iterations on integer ticks."""
    out_dir = Path(convergence_csv).parent if out_dir is None else Path(out_dir)
    # deletechars="": the columns keep their names, "controller.Kp" among them (a study's gains)
    data = np.genfromtxt(convergence_csv, delimiter=",", names=True, deletechars="")
    data = np.atleast_1d(data)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.semilogy(data["iteration"], data["best_J"], marker=".")
    if "best_violation" in (data.dtype.names or ()):
        infeasible = data["best_violation"] > 0
        if infeasible.any():
            ax.plot(
                data["iteration"][infeasible],
                data["best_J"][infeasible],
                "x",
                color="tab:red",
                label="best design infeasible (a requirement violated)",
            )
            ax.legend(fontsize=8)
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("best J")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title("Fig. 5: convergence of the objective")
    written = [_save(fig, out_dir / "convergence.png")]
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 1.8 * len(names) + 1))
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        ax.plot(data["iteration"], data[name], marker=".")
        if name in log:
            ax.set_yscale("log")
        if bounds and name in bounds:
            for bound in bounds[name]:
                ax.axhline(bound, color="0.4", ls=":", lw=1)
            ax.set_title(f"search bounds [{bounds[name][0]:g}, {bounds[name][1]:g}] (dotted)", fontsize=8, loc="right")
        ax.set_ylabel(name)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("iteration")
    fig.suptitle("Fig. 6: the gains of the best design per iteration")
    written.append(_save(fig, out_dir / "gains.png"))
    return written
