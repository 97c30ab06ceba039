"""Draw the README's two figures into docs/: the loop (loop.png) and a run of it (result.png).

    .venv/bin/orchestrator build --native && .venv/bin/python docs/figures.py

The result is the paper's scenario with Table 2's design, co-simulated by the suite's own master
on the native FMUs (the pythonfmu ones give the same samples); the figures are kept small (a few
tens of kB) because they are the repository's only binary files.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

from orchestrator.cosim import load_system, simulate  # noqa: E402

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
DPI = 80

# (x, y) of each box's centre, in the diagram's axes units.
TUNER = "orchestrator tune,\norchestrator campaign"
BOXES = {
    "Signals": (0.9, 2.4),
    "FLController": (3.4, 2.4),
    "CSTRPlant": (5.9, 2.4),
    "HighGainObserver": (4.6, 0.8),
    TUNER: (1.3, 0.8),
}
HALF = (0.8, 0.3)  # half the width and height of a box

# (from, to, label, bend, label offset): the connections of orchestrator/systems/paper_loop.toml,
# and what the tuner and the campaigns set.
ARROWS = [
    ("Signals", "FLController", "yr, dyr", 0.0, (0.0, 0.1)),
    ("Signals", "CSTRPlant", "d", -0.2, (0.0, 0.1)),  # over the top
    ("FLController", "CSTRPlant", "u", 0.0, (0.0, 0.1)),
    ("CSTRPlant", "HighGainObserver", "y", 0.0, (0.15, 0.0)),
    ("FLController", "HighGainObserver", "u", 0.3, (-0.1, -0.05)),
    ("HighGainObserver", "FLController", "xhat1, xhat2", 0.3, (0.45, 0.05)),
    (TUNER, "FLController", "gains, plant draws", 0.0, (-0.7, 0.05)),
]


def draw_loop(path: Path) -> Path:
    """The closed loop as four FMUs and their connections, with the tuner that drives it."""
    fig, ax = plt.subplots(figsize=(6.4, 3.1), dpi=DPI)
    for name, (x, y) in BOXES.items():
        tuner = name == TUNER
        ax.add_patch(
            FancyBboxPatch(
                (x - HALF[0], y - HALF[1]),
                2 * HALF[0],
                2 * HALF[1],
                boxstyle="round,pad=0.05",
                facecolor="#f2f2f2" if tuner else "#dce9f5",
                edgecolor="#555555",
                linestyle="--" if tuner else "-",
            )
        )
        ax.text(x, y, name, ha="center", va="center", fontsize=8)
    for start, end, label, bend, (ox, oy) in ARROWS:
        (x0, y0), (x1, y1) = _edge(BOXES[start], BOXES[end]), _edge(BOXES[end], BOXES[start])
        if label == "d":  # from the top of Signals to the top of the plant, over the controller
            (x0, y0), (x1, y1) = (x0 - HALF[0], y0 + HALF[1] + 0.05), (x1 + HALF[0], y1 + HALF[1] + 0.05)
        ax.add_patch(
            FancyArrowPatch(
                (x0, y0),
                (x1, y1),
                connectionstyle=f"arc3,rad={bend}",
                arrowstyle="-|>",
                mutation_scale=10,
                shrinkA=3,
                shrinkB=3,
                color="#333333",
            )
        )
        # The middle of the arc: the chord's midpoint moved half the bend across the chord.
        x, y = (x0 + x1) / 2 + bend * (y1 - y0) / 2, (y0 + y1) / 2 - bend * (x1 - x0) / 2
        ax.text(x + ox, y + oy, label, ha="center", va="center", fontsize=7, color="#1f4e79")
    ax.text(3.4, 0.0, "each blue box is an FMI co-simulation FMU; the master steps them", ha="center", fontsize=7)
    ax.set_xlim(0, 6.8)
    ax.set_ylim(-0.2, 3.5)
    ax.set_aspect("equal")
    ax.axis("off")
    return _save(fig, path)


def _edge(centre: tuple[float, float], towards: tuple[float, float]) -> tuple[float, float]:
    """Where the line from a box's centre towards another point leaves the box (+ its padding)."""
    (x, y), (dx, dy) = centre, (towards[0] - centre[0], towards[1] - centre[1])
    scale = min(
        (HALF[0] + 0.05) / abs(dx) if dx else float("inf"),
        (HALF[1] + 0.05) / abs(dy) if dy else float("inf"),
    )
    return x + scale * dx, y + scale * dy


def draw_result(fmu_dir: Path, path: Path) -> Path:
    """The paper's scenario (Table 2's design): y tracking yr under d, the estimate and u."""
    system = load_system(ROOT / "orchestrator" / "systems" / "paper_loop.toml", fmu_dir=fmu_dir)
    samples = simulate(system).samples
    t = samples["time"]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 3.4), dpi=DPI, sharex=True)
    top.plot(t, samples["signals.yr"], "k--", lw=1, label="yr")
    top.plot(t, samples["plant.y"], lw=1, label="y (plant)")
    top.plot(t, samples["observer.xhat2"], lw=0.8, alpha=0.8, label="xhat2 (observer)")
    top.set_ylabel("temperature")
    top.legend(fontsize=7, ncol=3, loc="lower right")
    bottom.plot(t, samples["controller.u"], lw=0.8, color="#8c2d04")
    bottom.set_ylabel("u")
    bottom.set_xlabel("t")
    top.set_title("HGO-FL, Table 2 design, yr = 4 + 0.5 sin(0.5 t), d = 0.5 sin(2 t)", fontsize=8)
    for ax in (top, bottom):
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu-dir", type=Path, default=ROOT / "build" / "native", help="the built FMUs")
    args = parser.parse_args()
    for path in (draw_loop(DOCS / "loop.png"), draw_result(args.fmu_dir, DOCS / "result.png")):
        print(f"{path.relative_to(ROOT)}: {path.stat().st_size // 1024} kB")


if __name__ == "__main__":
    main()
