"""Zip archives (FMUs, SSPs): checked unpacking and deterministic writing.

Every FMU or SSP the suite unpacks goes through `check_archive` first and then `extract` or
`read_entries`, so that an archive from elsewhere is refused, with one line naming the archive,
the entry and the limit, when an entry name escapes its folder (zip-slip), when it has too many
entries or declares more uncompressed bytes than the limit (a zip bomb), or when an entry unpacks
to more than its header declares (a lying header). Nothing is left behind by a refused archive.

Limits: a keyword argument, else the environment variables CSTR_COSIM_ARCHIVE_MAX_BYTES and
CSTR_COSIM_ARCHIVE_MAX_ENTRIES (read by every command and every Dask worker), else 1 GiB and
10,000 entries, generous for real FMUs (ours unpack to 0.7 MB in 18 entries).
"""

from __future__ import annotations

import copy
import io
import os
import shutil
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from fmus.files import atomic_path

ZIP_TIME = (2020, 1, 1, 0, 0, 0)
MAX_BYTES_VARIABLE = "CSTR_COSIM_ARCHIVE_MAX_BYTES"
MAX_ENTRIES_VARIABLE = "CSTR_COSIM_ARCHIVE_MAX_ENTRIES"
DEFAULT_MAX_BYTES = 1 << 30
DEFAULT_MAX_ENTRIES = 10_000
_CHUNK = 1 << 20


class ArchiveError(ValueError):
    """An archive refused before or while unpacking it; the message names archive, entry and limit."""


def escaping_entry(names: list[str]) -> str | None:
    """The first entry name that is absolute or climbs out with '..' (zip-slip), or None."""
    for entry in names:
        parts = entry.replace("\\", "/").split("/")
        if entry.startswith(("/", "\\")) or ".." in parts or (len(parts[0]) == 2 and parts[0][1] == ":"):
            return entry
    return None


def _limit(value: int | None, variable: str, default: int) -> int:
    """A limit: the argument, else the environment variable, else the default."""
    if value is not None:
        if value <= 0:
            raise ArchiveError(f"an archive limit must be positive, not {value}")
        return value
    text = os.environ.get(variable)
    if text is None:
        return default
    if not text.strip().isdigit() or int(text) == 0:
        raise ArchiveError(f"{variable}={text!r} must be a positive whole number")
    return int(text)


def check_archive(
    archive: zipfile.ZipFile, label: str, max_bytes: int | None = None, max_entries: int | None = None
) -> list[zipfile.ZipInfo]:
    """Refuse, from the central directory alone, an archive whose entries escape its folder, are
    more than max_entries or declare more than max_bytes uncompressed; return its entries."""
    max_bytes = _limit(max_bytes, MAX_BYTES_VARIABLE, DEFAULT_MAX_BYTES)
    max_entries = _limit(max_entries, MAX_ENTRIES_VARIABLE, DEFAULT_MAX_ENTRIES)
    infos = archive.infolist()
    if len(infos) > max_entries:
        raise ArchiveError(
            f"{label}: {len(infos)} entries, more than the limit of {max_entries} (entry "
            f"{infos[max_entries].filename!r} is one too many; {MAX_ENTRIES_VARIABLE} raises it); "
            f"refused"
        )
    entry = escaping_entry([info.filename for info in infos])
    if entry is not None:
        raise ArchiveError(f"{label}: holds the path {entry!r}, which escapes the archive's folder; refused")
    total = 0
    for info in infos:
        total += info.file_size
        if total > max_bytes:
            raise ArchiveError(
                f"{label}: entry {info.filename!r} ({info.file_size} bytes uncompressed) takes the "
                f"archive to {total} bytes, over the limit of {max_bytes} bytes ({MAX_BYTES_VARIABLE} "
                f"raises it); refused"
            )
    return infos


def _copy_entry(archive: zipfile.ZipFile, info: zipfile.ZipInfo, label: str, out: BinaryIO) -> None:
    """Copy one entry's data to out, never more than its declared size.

    zipfile itself stops at the declared size and then fails the CRC check; it reads here with
    that size lifted, so that data going on past the header's size is seen and refused by name.
    As check_archive bounded the declared sizes, the total written stays within its limit too.
    """
    lifted = copy.copy(info)
    lifted.file_size = 1 << 62
    written = 0
    try:
        with archive.open(lifted) as source:
            while chunk := source.read(_CHUNK):
                written += len(chunk)
                if written > info.file_size:
                    raise ArchiveError(
                        f"{label}: entry {info.filename!r} unpacks to more than the {info.file_size} "
                        f"bytes its header declares (a lying header); refused"
                    )
                out.write(chunk)
    except (zipfile.BadZipFile, EOFError, zlib.error) as error:  # a CRC that fails, data cut short or corrupt
        raise ArchiveError(f"{label}: entry {info.filename!r} cannot be unpacked: {error}; refused") from None


def extract(
    path: Path | str,
    folder: Path | str,
    max_bytes: int | None = None,
    max_entries: int | None = None,
    keep: Callable[[str], bool] | None = None,
) -> Path:
    """Unpack the archive at path into folder (made here; removed again when refused), as
    fmpy.extract does, but checked (see the module); return the folder. With `keep`, only the
    entries whose names it accepts are unpacked; the limits still hold for the whole archive."""
    path, folder = Path(path), Path(folder)
    with _open(path) as archive:
        infos = check_archive(archive, str(path), max_bytes, max_entries)
        folder.mkdir(parents=True)
        try:
            for info in infos if keep is None else [i for i in infos if keep(i.filename)]:
                target = folder / info.filename
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with open(target, "wb") as out:
                    _copy_entry(archive, info, str(path), out)
        except BaseException:
            shutil.rmtree(folder, ignore_errors=True)
            raise
    return folder


def read_entries(
    source: Path | str | bytes, label: str | None = None, max_bytes: int | None = None, max_entries: int | None = None
) -> dict[str, bytes]:
    """The files of an archive (a path or its bytes) by name, read into memory, checked (see the
    module); directories are left out. label names the archive in errors (default: the path)."""
    label = label or str(source)
    with _open(source, label) as archive:
        entries = {}
        for info in check_archive(archive, label, max_bytes, max_entries):
            if not info.is_dir():
                buffer = io.BytesIO()
                _copy_entry(archive, info, label, buffer)
                entries[info.filename] = buffer.getvalue()
    return entries


def _open(source: Path | str | bytes, label: str | None = None) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(io.BytesIO(source) if isinstance(source, bytes) else source)
    except zipfile.BadZipFile:
        raise ArchiveError(f"{label or '<bytes>'}: not a zip archive") from None


def write_zip(target: Path, entries: dict[str, bytes]) -> Path:
    """Write entries (name -> bytes) sorted, with a fixed time stamp, then move into place,
    so a reader never sees a half-written archive."""
    with atomic_path(target) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as out:
        for filename in sorted(entries):
            info = zipfile.ZipInfo(filename, date_time=ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            out.writestr(info, entries[filename])
    return target
