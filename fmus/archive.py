"""Zip archives (FMUs, SSPs): entry names that stay inside the archive's folder, and
deterministic writing (the same entries give byte-identical files)."""
from __future__ import annotations

import zipfile
from pathlib import Path

ZIP_TIME = (2020, 1, 1, 0, 0, 0)


def escaping_entry(names: list[str]) -> str | None:
    """The first entry name that is absolute or climbs out with '..' (zip-slip), or None."""
    for entry in names:
        parts = entry.replace("\\", "/").split("/")
        if entry.startswith(("/", "\\")) or ".." in parts or (len(parts[0]) == 2 and parts[0][1] == ":"):
            return entry
    return None


def write_zip(target: Path, entries: dict[str, bytes]) -> Path:
    """Write entries (name -> bytes) sorted, with a fixed time stamp, then move into place,
    so a reader never sees a half-written archive."""
    tmp = target.with_name(target.name + ".part")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as out:
        for filename in sorted(entries):
            info = zipfile.ZipInfo(filename, date_time=ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            out.writestr(info, entries[filename])
    tmp.replace(target)
    return target
