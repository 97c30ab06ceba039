"""The campaign results database: SQLite, one row per run, committed as runs finish.

One folder holds one campaign: the settings are stored with the first row, and a resume with
other settings is refused naming the first setting that differs. Rows are keyed by campaign,
controller and run index and inserted with INSERT OR IGNORE, so a run that is delivered twice
(a rescheduled batch) is still stored exactly once.
"""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

from orchestrator.cosim.errors import ConfigError

METRICS = (
    "rmse",
    "mae",
    "max_abs_e",
    "rmse_after_2s",
    "max_abs_e_after_2s",
    "iae",
    "ise",
    "itae",
    "overshoot",
    "settling_time",
    "control_energy",
    "peak_abs_u",
    "estimation_error",
)
GAIN_COLUMNS = ("epsilon", "L1", "L2", "k_e", "scaling", "Kp", "Ki", "Kd")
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
    *METRICS,
    "wall_time_s",
    *GAIN_COLUMNS,
)
_TYPES = {
    "campaign": "TEXT",
    "controller": "TEXT",
    "run": "INTEGER",
    "draws": "TEXT",
    "status": "TEXT",
    "reason": "TEXT",
    "scaling": "TEXT",
}


class ResultStore:
    """campaign.sqlite in a campaign folder."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.db = sqlite3.connect(self.path)
        columns = ", ".join(f"{c} {_TYPES.get(c, 'REAL')}" for c in COLUMNS)
        with self.db:
            self.db.execute("CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, value TEXT)")
            self.db.execute(f"CREATE TABLE IF NOT EXISTS runs ({columns}, PRIMARY KEY (campaign, controller, run))")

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
            old = json.loads(stored["settings"])
            for key in sorted(set(old) | set(settings)):
                if old.get(key) != settings.get(key):
                    raise ConfigError(
                        f"--resume: {self.path} holds a campaign with other settings: {key} was "
                        f"{old.get(key)!r}, now {settings.get(key)!r} (two campaigns never share "
                        f"a table)"
                    )
            raise ConfigError(f"--resume: {self.path} holds another campaign")

    def done(self, campaign_id: str) -> set[tuple[str, int]]:
        """(controller, run) pairs already stored."""
        return set(self.db.execute("SELECT controller, run FROM runs WHERE campaign = ?", (campaign_id,)))

    def add(self, rows: list[dict]) -> int:
        """Store finished runs in one transaction; return how many were new."""
        placeholders = ", ".join("?" for _ in COLUMNS)
        with self.db:
            before = self.db.total_changes
            self.db.executemany(
                f"INSERT OR IGNORE INTO runs VALUES ({placeholders})",
                [tuple(row.get(c) for c in COLUMNS) for row in rows],
            )
            return self.db.total_changes - before

    def rows(self, campaign_id: str) -> list[dict]:
        cursor = self.db.execute(
            f"SELECT {', '.join(COLUMNS)} FROM runs WHERE campaign = ? ORDER BY controller, run", (campaign_id,)
        )
        return [dict(zip(COLUMNS, values, strict=True)) for values in cursor]

    def export_csv(self, campaign_id: str, path: Path) -> Path:
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(self.rows(campaign_id))
        tmp.replace(path)
        return path

    def close(self) -> None:
        self.db.close()
