"""Files a run leaves for the user: result.csv, metrics.json and the figures."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from analysis.metrics import TrackingMetrics, tracking_metrics
from fmus.files import atomic_path
from orchestrator.cosim.result import SimulationResult
from orchestrator.cosim.system import SystemDescription

_TAG = "$float"  # how write_json(..., exact=True) spells a non-finite number: {"$float": "inf"}


def strict_json(data, exact: bool = False):
    """`data` with every non-finite float made valid JSON: null, or with `exact` a tagged
    {"$float": "inf" | "-inf" | "nan"} that read_json turns back into the float."""
    if isinstance(data, float):
        return data if math.isfinite(data) else ({_TAG: repr(data)} if exact else None)
    if isinstance(data, dict):
        return {str(k): strict_json(v, exact) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict_json(v, exact) for v in data]
    if isinstance(data, np.generic):
        return strict_json(data.item(), exact)
    if isinstance(data, np.ndarray):
        return strict_json(data.tolist(), exact)
    return data


def dumps(data, exact: bool = False, **options) -> str:
    """Strict JSON text (no NaN or Infinity tokens, which JSON does not have)."""
    return json.dumps(strict_json(data, exact), allow_nan=False, default=str, **options)


def write_json(path: Path, data: dict, exact: bool = False) -> Path:
    """Write strict JSON atomically (a reader never sees half a file). Non-finite numbers are
    null, or with `exact` tagged so that read_json restores them (checkpoints)."""
    with atomic_path(path) as tmp:
        tmp.write_text(dumps(data, exact, indent=2) + "\n")
    return path


def loads(text: str):
    """Parse JSON written by dumps, restoring tagged non-finite numbers."""

    def restore(obj: dict):
        return float(obj[_TAG]) if len(obj) == 1 and _TAG in obj else obj

    return json.loads(text, object_hook=restore)


def read_json(path: Path):
    """Read a JSON file written by write_json, restoring tagged non-finite numbers."""
    return loads(Path(path).read_text())


def write_run(
    out_dir: Path,
    result: SimulationResult,
    system: SystemDescription,
    extra: dict | None = None,
    figures: bool = True,
) -> tuple[dict, TrackingMetrics | None, list[Path]]:
    """Write result.csv, metrics.json and (for a finished run, unless figures is False) the
    figures into out_dir.

    Returns the summary written to metrics.json, the metrics (None for a run that did not
    finish) and the paths written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [result.to_csv(out_dir / "result.csv")]
    summary = {
        "status": result.status,
        "message": result.message,
        "failure_time": result.failure_time,
        "failure_component": result.failure_component,
        "wall_time_s": result.wall_time_s,
        "experiment": asdict(result.experiment),
        "parameters": system.parameters,
        "system": system.source,
        "fmu_guids": result.guids,
        **(extra or {}),
    }
    metrics = None
    if result.ok and system.roles is not None:
        metrics = tracking_metrics(result.samples, system.roles)
        summary["metrics"] = metrics.as_dict()
        if figures:
            from analysis.plots import plot_run  # matplotlib: imported by the runs that draw, not by every worker

            written += plot_run(result.samples, out_dir, system.roles)
    written.insert(1, write_json(out_dir / "metrics.json", summary))
    return summary, metrics, written
