"""Files a run leaves for the user: result.csv, metrics.json and the figures."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from analysis.metrics import TrackingMetrics, tracking_metrics
from analysis.plots import plot_run
from orchestrator.cosim.result import SimulationResult
from orchestrator.cosim.system import SystemDescription


def write_json(path: Path, data: dict) -> Path:
    """Write JSON atomically (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    tmp.replace(path)
    return path


def write_run(out_dir: Path, result: SimulationResult, system: SystemDescription,
              extra: dict | None = None) -> tuple[dict, TrackingMetrics | None, list[Path]]:
    """Write result.csv, metrics.json and (for a finished run) the figures into out_dir.

    Returns the summary written to metrics.json, the metrics (None for a run that did not
    finish) and the paths written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [result.to_csv(out_dir / "result.csv")]
    summary = {"status": result.status, "message": result.message, "failure_time": result.failure_time,
               "failure_component": result.failure_component, "wall_time_s": result.wall_time_s,
               "experiment": asdict(result.experiment), "parameters": system.parameters,
               "system": system.source, "fmu_guids": result.guids, **(extra or {})}
    metrics = None
    if result.ok:
        metrics = tracking_metrics(result.samples)
        summary["metrics"] = metrics.as_dict()
        written += plot_run(result.samples, out_dir)
    written.insert(1, write_json(out_dir / "metrics.json", summary))
    return summary, metrics, written
