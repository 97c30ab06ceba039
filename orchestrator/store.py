"""The campaign results database: SQLite, one row per run, committed as runs finish.

One folder holds one campaign: the settings are stored with the first row, and a resume with
other settings is refused naming the first setting that differs. Rows are keyed by campaign,
controller and run index and inserted with INSERT OR IGNORE, so a run that is delivered twice
(a rescheduled batch) is still stored exactly once.
"""

from __future__ import annotations

import csv
import errno
import functools
import json
import sqlite3
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from analysis.metrics import METRIC_NAMES
from fmus.components.problem import CONTROLLER_KINDS
from fmus.files import atomic_path
from orchestrator.cosim.errors import ConfigError
from orchestrator.resume import check_resume

# The design columns: every kind's gains, then its settings (text), in CONTROLLER_KINDS' order.
GAIN_COLUMNS = tuple(
    dict.fromkeys(name for kind in CONTROLLER_KINDS.values() for name in (*kind.gains, *kind.settings))
)
COLUMNS = (
    "campaign",
    "controller",
    "run",
    "Da",
    "b",
    "gamma",
    "draws",
    "status",
    "reason",
    *METRIC_NAMES,
    "wall_time_s",
    "stepping_time_s",  # the steps alone, without reset, initialization and metrics
    "real_time_factor",  # simulated seconds per second of stepping
    *GAIN_COLUMNS,
)
STATUSES = ("ok", "failed")  # a run's status: finished, or failed (its reason says how)
COST_METRICS = ("wall_time_s", "stepping_time_s", "real_time_factor")  # what a run cost, not how it tracked
RUN_METRICS = (*METRIC_NAMES, *COST_METRICS)  # the numbers of a finished run, summarized per controller
_TYPES = {
    "campaign": "TEXT",
    "controller": "TEXT",
    "run": "INTEGER",
    "draws": "TEXT",
    "status": "TEXT",
    "reason": "TEXT",
    **{name: "TEXT" for kind in CONTROLLER_KINDS.values() for name in kind.settings},
}


@contextmanager
def _database_errors(path: Path) -> Iterator[None]:
    """SQLite's errors as the suite's: a full disk as the OSError it is (the command line says how
    to resume), a file that cannot be opened or read as a ConfigError naming it."""
    try:
        yield
    except sqlite3.OperationalError as error:
        if "full" in str(error):
            raise OSError(errno.ENOSPC, "No space left on device", str(path)) from None
        length = len(str(path.absolute()).encode())
        why = f" (its path is {length} bytes long; SQLite opens none over 512: choose a shorter --out)"
        raise ConfigError(f"{path}: cannot use the campaign database: {error}{why if length > 512 else ''}") from None
    except sqlite3.DatabaseError as error:
        raise ConfigError(f"{path}: not a readable campaign database: {error}") from None


_Method = TypeVar("_Method", bound=Callable)


def _guarded(method: _Method) -> _Method:
    """A ResultStore method whose SQLite errors are the suite's (_database_errors)."""

    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        with _database_errors(self.path):
            return method(self, *args, **kwargs)

    return guarded  # type: ignore[return-value]


_NUMBERS = [c for c in COLUMNS if _TYPES.get(c, "REAL") == "REAL"]


@dataclass(frozen=True)
class StoredRun:
    """One run as the store holds it (a row of runs.csv): which controller ran which draw, how it
    ended, its numbers and the design it ran."""

    campaign: str
    controller: str
    run: int
    plant: dict[str, Any]  # Da, b and gamma of the run: drawn, else nominal
    draws: str  # every drawn value, as JSON
    status: str  # one of STATUSES
    reason: str
    metrics: dict[str, Any]  # RUN_METRICS by name; None where a metric is undefined or the run failed
    design: dict[str, Any]  # GAIN_COLUMNS by name; None where the design has no such gain or setting

    @classmethod
    def from_columns(cls, values: dict[str, Any]) -> StoredRun:
        return cls(
            campaign=values["campaign"],
            controller=values["controller"],
            run=values["run"],
            plant={name: values[name] for name in ("Da", "b", "gamma")},
            draws=values["draws"],
            status=values["status"],
            reason=values["reason"],
            metrics={metric: values[metric] for metric in RUN_METRICS},
            design={name: values[name] for name in GAIN_COLUMNS},
        )

    def columns(self) -> dict[str, Any]:
        """The row by column, in COLUMNS' order."""
        return {
            "campaign": self.campaign,
            "controller": self.controller,
            "run": self.run,
            **self.plant,
            "draws": self.draws,
            "status": self.status,
            "reason": self.reason,
            **self.metrics,
            **self.design,
        }


class ResultStore:
    """campaign.sqlite in a campaign folder."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        with _database_errors(self.path):
            self.db = sqlite3.connect(self.path)
            self._create()

    def _create(self) -> None:
        columns = ", ".join(f"{c} {_TYPES.get(c, 'REAL')}" for c in COLUMNS)
        with self.db:
            self.db.execute("CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, value TEXT)")
            self.db.execute(f"CREATE TABLE IF NOT EXISTS runs ({columns}, PRIMARY KEY (campaign, controller, run))")
            present = {row[1] for row in self.db.execute("PRAGMA table_info(runs)")}
            for column in COLUMNS:  # a store written before a metric was added gains its column
                if column not in present:
                    self.db.execute(f"ALTER TABLE runs ADD COLUMN {column} {_TYPES.get(column, 'REAL')}")

    @_guarded
    def begin(self, campaign_id: str, settings: dict, resume: bool) -> None:
        """Record the campaign, or check that a resume continues the same one."""
        stored = dict(self.db.execute("SELECT key, value FROM campaign"))
        if stored and self.db.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 0:
            stored = {}  # a campaign that stored no run (it never started) blocks nothing
        if not stored:
            with self.db:
                self.db.execute("DELETE FROM campaign")
                self.db.executemany(
                    "INSERT INTO campaign VALUES (?, ?)",
                    [("campaign_id", campaign_id), ("settings", json.dumps(settings))],
                )
            return
        if not resume:
            raise ConfigError(
                f"{self.path} already holds a campaign; pass --resume to continue it or choose another --out"
            )
        if stored.get("campaign_id") != campaign_id:
            check_resume(json.loads(stored["settings"]), settings, self.path, "campaign")
            raise ConfigError(f"--resume: {self.path} holds another campaign")

    @_guarded
    def done(self, campaign_id: str) -> set[tuple[str, int]]:
        """(controller, run) pairs already stored."""
        return {(row.controller, row.run) for row in self.rows(campaign_id)}  # read back, so checked

    @_guarded
    def check_rows(self, campaign_id: str, controllers: Collection[str], runs: int) -> None:
        """Refuse (ConfigError naming the file and the row) stored rows that this campaign's
        settings cannot have given, so that a changed store never enters a summary: a controller
        it does not compare, a run index outside its `runs` draws, an unknown status, a metric
        that is not a number, or NULL in an ok row where the controller's other ok rows have a
        value. (A metric a run leaves undefined is NaN, stored as NULL, in every run alike: the
        after-2 s figures of a shorter horizon, the estimation figures of a loop without an
        observer, a column added to the store after its first runs.)"""
        rows = self.rows(campaign_id)
        valued = {(r.controller, m) for r in rows if r.status == "ok" for m, v in r.metrics.items() if v is not None}
        for row in rows:
            where = f"{self.path}: the row of controller {row.controller!r}, run {row.run!r}"
            if row.controller not in controllers:
                raise ConfigError(f"{where}: not a controller of this campaign ({', '.join(controllers)})")
            if isinstance(row.run, bool) or not isinstance(row.run, int) or not 0 <= row.run < runs:
                raise ConfigError(f"{where}: run must be a whole number from 0 to {runs - 1} (the campaign's draws)")
            if row.status not in STATUSES:
                raise ConfigError(f"{where}: status = {row.status!r} must be one of {', '.join(STATUSES)}")
            for metric, value in row.metrics.items():
                if value is None and not (row.status == "ok" and (row.controller, metric) in valued):
                    continue
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(
                        f"{where}: {metric} = {value!r} must be a number (the row is marked {row.status}"
                        + (", and the controller's other finished runs have one)" if value is None else ")")
                    )

    @_guarded
    def add(self, rows: list[StoredRun]) -> int:
        """Store finished runs in one transaction; return how many were new."""
        placeholders = ", ".join("?" for _ in COLUMNS)
        with self.db:
            before = self.db.total_changes
            self.db.executemany(
                f"INSERT OR IGNORE INTO runs ({', '.join(COLUMNS)}) VALUES ({placeholders})",
                [tuple(values[c] for c in COLUMNS) for values in (row.columns() for row in rows)],
            )
            return self.db.total_changes - before

    @_guarded
    def rows(self, campaign_id: str) -> list[StoredRun]:
        """The campaign's stored runs by controller and run; ConfigError for text in a number's column."""
        cursor = self.db.execute(
            f"SELECT {', '.join(COLUMNS)} FROM runs WHERE campaign = ? ORDER BY controller, run", (campaign_id,)
        )
        rows = [dict(zip(COLUMNS, values, strict=True)) for values in cursor]
        for row in rows:  # REAL columns hold what SQLite was given: text written into the file stays text
            bad = next((c for c in _NUMBERS if isinstance(row[c], (str, bytes))), None)
            if bad is not None:
                raise ConfigError(
                    f"{self.path}: the row of controller {row['controller']!r}, run {row['run']!r}: "
                    f"{bad} = {row[bad]!r} must be a number"
                )
        return [StoredRun.from_columns(row) for row in rows]

    def export_csv(self, campaign_id: str, path: Path) -> Path:
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(row.columns() for row in self.rows(campaign_id))
        return path

    def close(self) -> None:
        self.db.close()
