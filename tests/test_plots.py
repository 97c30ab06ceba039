"""The run and tune figures say what they show: units, the paper's figure names, a readable
steady error, the search bounds and whole iterations."""

import numpy as np
import pytest

import analysis.plots as plots
from orchestrator.study import builtin_study


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions draw, captured before they are saved and closed."""
    drawn = []
    save = plots._save

    def capture(fig, path):
        drawn.append(
            (
                path.name,
                [(ax.get_xlabel(), ax.get_ylabel(), ax.get_title(), ax.get_ylim(), ax) for ax in fig.axes],
                fig._suptitle.get_text() if fig._suptitle else "",
            )
        )
        return save(fig, path)

    monkeypatch.setattr(plots, "_save", capture)
    return drawn


def test_run_figures_have_units_names_and_a_zoom_after_the_transient(figures, tmp_path):
    t = np.linspace(0.0, 20.0, 2001)
    yr = 4.0 + 0.5 * np.sin(0.5 * t)
    y = yr - 4.0 * np.exp(-3.0 * t) - 0.03 * np.sin(2.0 * t)  # start-up error 4, steady error 0.03
    columns = {
        "time": t,
        "plant.x1": 0.5 + 0 * t,
        "plant.x2": y,
        "plant.y": y,
        "observer.xhat1": 0.5 + 0 * t,
        "observer.xhat2": y,
        "controller.u": 30 + 0 * t,
        "signals.yr": yr,
    }
    samples = np.zeros(t.size, dtype=[(k, float) for k in columns])
    for k, v in columns.items():
        samples[k] = v
    plots.plot_run(samples, tmp_path, builtin_study("fl").roles)
    by_name = {name: (axes, title) for name, axes, title in figures}
    for name, fig_number in (("states.png", "Fig. 7"), ("control.png", "Fig. 8"), ("tracking.png", "Fig. 9")):
        axes, title = by_name[name]
        assert fig_number in title or any(fig_number in a[2] for a in axes), name
        assert axes[-1][0] == "time t [s]" and all(a[1] for a in axes), (name, axes)
    assert [a[1] for a in by_name["states.png"][0]] == ["plant.x1", "plant.x2"]  # the roles' names
    assert by_name["control.png"][0][0][1] == "u = controller.u"
    zoom = by_name["tracking.png"][0][-1]
    assert "t >= 2 s" in zoom[1] and zoom[3][1] - zoom[3][0] < 0.2  # the steady error's own scale


def test_tune_figures_show_the_search_bounds_on_whole_iterations(figures, tmp_path):
    rows = ["iteration,best_J,epsilon,k_e"] + [f"{i},{10.0 / i},{0.1 + 0.01 * i},{5.0 + i}" for i in range(1, 4)]
    (tmp_path / "convergence.csv").write_text("\n".join(rows) + "\n")
    plots.plot_convergence(
        tmp_path / "convergence.csv", tmp_path, ["epsilon", "k_e"], bounds={"epsilon": (0.02, 0.5), "k_e": (0.5, 30.0)}
    )
    by_name = {name: axes for name, axes, _ in figures}
    for axes in by_name.values():
        for *_, ax in axes:
            ticks = ax.get_xticks()
            assert np.allclose(ticks, np.round(ticks)), ticks
    epsilon_axis = by_name["gains.png"][0][-1]
    assert sorted(line.get_ydata()[0] for line in epsilon_axis.get_lines()[1:]) == [0.02, 0.5]


def test_a_figure_is_written_at_the_fastest_png_compression_with_the_same_pixels(tmp_path):
    """Encoding a PNG at Pillow's default level was a fifth of a report's time in savefig; the
    figures are written at zlib's fastest level, and the pixels are the default level's."""
    import matplotlib.image as mpimg

    def figure():
        fig, ax = plots.plt.subplots(figsize=(6, 3))
        ax.plot(np.linspace(0.0, 10.0, 500), np.sin(np.linspace(0.0, 10.0, 500)), label="y")
        ax.set_title("a run")
        ax.legend()
        return fig

    fast = plots._save(figure(), tmp_path / "fast.png")
    default = figure()
    default.tight_layout()
    default.savefig(tmp_path / "default.png", dpi=110)
    plots.plt.close(default)
    assert np.array_equal(mpimg.imread(fast), mpimg.imread(tmp_path / "default.png"))
    data = fast.read_bytes()
    assert data[data.index(b"IDAT") + 4] == 0x78 and data[data.index(b"IDAT") + 5] >> 6 == 0  # zlib FLEVEL 0: fastest
