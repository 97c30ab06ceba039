"""A campaign's traces in one Parquet file, traces.parquet, written as the runs come back.

Layout: one row per sample: `controller`, `run`, then every variable of any controller's trace
(float64; null in a column another controller's loop has and this one's has not). The file's
metadata names each controller's columns in their order (time, reference, output, input, the
estimated states, their estimates: analysis.campaign_plots.trace_roles reads the roles from it).

While a campaign runs, each flush of finished runs writes one part file, traces.parts/NNNNNN.parquet,
complete (written, fsynced, then renamed into place) before the runs' rows are committed to
campaign.sqlite in one transaction. A kill therefore leaves only complete parts, and at most the
last one holds runs whose rows were not committed; a TraceWriter opened on resume deletes it (its
runs run again). At the end the parts are compacted into traces.parquet (renamed into place),
then removed; a kill in between leaves parts that traces.parquet already holds, also deleted when
the next TraceWriter opens. Every stored run has its trace exactly once.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRACES = "traces.parquet"
PARTS = "traces.parts"
_META = b"trace_columns"  # the schema metadata: JSON {controller: [columns in order]}
Trace = dict[str, np.ndarray]  # column name -> samples
# zstd, and no dictionary for the float columns: a third of the time of pyarrow's defaults, and smaller
_WRITE = {"compression": "zstd", "use_dictionary": ["controller"]}


@dataclass(frozen=True)
class RunTrace:
    """The trace of one run: its samples (rows) of the named columns."""

    controller: str
    run: int
    columns: tuple[str, ...]
    values: np.ndarray  # shape (samples, len(columns))


def _array(values: np.ndarray, missing: np.ndarray | None = None):
    """An arrow array over a numpy array's buffer, null where `missing`. pa.array would do, but its
    first call imports pandas (3-4 s on a loaded machine, which held up a campaign's first flush)."""
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    validity = None if missing is None else pa.py_buffer(np.packbits(~missing, bitorder="little"))
    nulls = 0 if missing is None else int(missing.sum())
    return pa.Array.from_buffers(
        pa.from_numpy_dtype(values.dtype), len(values), [validity, pa.py_buffer(values)], nulls
    )


def _strings(names: list[str]):
    """An arrow string array of `names`, built from its buffers as _array's (no pandas import)."""
    import pyarrow as pa

    encoded = [name.encode() for name in names]
    offsets = np.cumsum([0, *map(len, encoded)]).astype(np.int32)
    return pa.Array.from_buffers(
        pa.string(), len(names), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))]
    )


def _table(traces: list[RunTrace]):
    """One table of these traces (the layout in the module's docstring), built a column at a time."""
    import pyarrow as pa

    names = list(dict.fromkeys(t.controller for t in traces))
    columns = {t.controller: list(t.columns) for t in traces}
    variables = list(dict.fromkeys(c for t in traces for c in t.columns))
    lengths = np.array([len(t.values) for t in traces])
    data = {
        "controller": pa.DictionaryArray.from_arrays(
            _array(np.repeat([names.index(t.controller) for t in traces], lengths).astype(np.int32)),
            _strings(names),
        ),
        "run": _array(np.repeat([t.run for t in traces], lengths).astype(np.int64)),
    }
    for variable in variables:  # null where a trace has no such column
        parts = [t.values[:, t.columns.index(variable)] if variable in t.columns else None for t in traces]
        values = np.concatenate([np.zeros(n) if p is None else p for p, n in zip(parts, lengths, strict=True)])
        missing = np.repeat([p is None for p in parts], lengths)
        data[variable] = _array(values.astype(np.float64), missing if missing.any() else None)
    return pa.table(data).replace_schema_metadata({_META: json.dumps(columns)})


def _durable_write(table, path: Path) -> None:
    """Write `table` to path whole or not at all: a temporary file, fsynced, renamed into place."""
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.tmp")
    try:
        pq.write_table(table, tmp, **_WRITE)
        _fsync(tmp)
        tmp.replace(path)
        _fsync(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class TraceFileError(ValueError):
    """A trace file that cannot be read as one (damaged, or not written by TraceWriter)."""


def _read(path: Path, columns: list[str] | None = None):
    """A trace file's table, its controllers' dictionaries unified, in one chunk per column, and
    each controller's columns; TraceFileError naming the file if it is not a readable trace file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, columns=columns, read_dictionary=["controller"])
        return table.unify_dictionaries().combine_chunks(), json.loads(table.schema.metadata[_META])
    except (pa.ArrowException, KeyError, TypeError, ValueError) as error:
        raise TraceFileError(f"{path}: not a readable trace file ({type(error).__name__}: {error})") from None


def _segments(table) -> Iterator[tuple[str, int, int, int]]:
    """(controller, run, first row, end row) of each run's samples in a trace table (a run's
    samples are contiguous)."""
    if not len(table):
        return
    controller = table["controller"].chunk(0)
    which, names = controller.indices.to_numpy(), controller.dictionary.to_pylist()
    runs = table["run"].to_numpy()
    starts = np.flatnonzero(np.diff(which.astype(np.int64) * (int(runs.max()) + 1) + runs)) + 1
    for start, end in zip(np.r_[0, starts], np.r_[starts, len(table)], strict=True):
        yield names[which[start]], int(runs[start]), int(start), int(end)


def _keys(path: Path) -> set[tuple[str, int]]:
    """The (controller, run) pairs a trace file holds."""
    return {(controller, run) for controller, run, _, _ in _segments(_read(path, ["controller", "run"])[0])}


def _parts(folder: Path) -> list[Path]:
    return sorted((folder / PARTS).glob("[0-9]*.parquet"))


class TraceWriter:
    """The traces of a campaign folder as its runs come back (see the module's docstring)."""

    def __init__(self, folder: Path, stored: Collection[tuple[str, int]]):
        """Open the folder's traces, `stored` being the (controller, run) pairs campaign.sqlite
        holds: a part with runs it does not hold (written, then killed before the commit) or that
        traces.parquet already holds (killed while compacting) is deleted."""
        self.folder = Path(folder)
        self.parts = self.folder / PARTS
        self.parts.mkdir(parents=True, exist_ok=True)
        compacted = _keys(self.folder / TRACES) if (self.folder / TRACES).exists() else set()
        for stray in self.parts.glob(".*.tmp"):
            stray.unlink()
        self.next = 0
        for part in _parts(self.folder):
            keys = _keys(part)
            if not keys <= set(stored) or keys <= compacted:
                part.unlink()
            else:
                self.next = max(self.next, int(part.stem) + 1)

    def write(self, traces: list[RunTrace]) -> None:
        """One durable part file of these traces (call before their rows are committed)."""
        if traces:
            _durable_write(_table(traces), self.parts / f"{self.next:06d}.parquet")
            self.next += 1

    def compact(self) -> Path:
        """Merge traces.parquet and the parts into traces.parquet, one part at a time; remove the parts."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        target = self.folder / TRACES
        sources = ([target] if target.exists() else []) + _parts(self.folder)
        if sources and sources != [target]:
            schemas = [pq.read_schema(path) for path in sources]
            columns = {}
            for schema in schemas:
                columns.update(json.loads(schema.metadata[_META]))
            merged = pa.unify_schemas([s.remove_metadata() for s in schemas])
            merged = merged.with_metadata({_META: json.dumps(columns)})
            tmp = target.with_name(f".{target.name}.tmp")
            try:
                with pq.ParquetWriter(tmp, merged, **_WRITE) as writer:
                    for path in sources:
                        table = pq.read_table(path, read_dictionary=["controller"])
                        missing = [f for f in merged if f.name not in table.column_names]
                        for f in missing:
                            table = table.append_column(f, pa.nulls(len(table), f.type))
                        writer.write_table(table.select(merged.names).cast(merged))
                _fsync(tmp)
                tmp.replace(target)
                _fsync(self.folder)
            finally:
                tmp.unlink(missing_ok=True)
        shutil.rmtree(self.parts, ignore_errors=True)
        return target


def _stored(folder: Path) -> Iterator[tuple[str, int, list[str], dict[str, np.ndarray]]]:
    """(controller, run, its columns in order, name -> samples) of every trace in a campaign
    folder: traces.parquet, then any parts a stopped campaign left."""
    folder = Path(folder)
    for path in ([folder / TRACES] if (folder / TRACES).exists() else []) + _parts(folder):
        table, columns = _read(path)
        arrays = {c: table[c].to_numpy() for c in table.column_names[2:]}
        for name, run, start, end in _segments(table):
            yield name, run, columns[name], {c: arrays[c][start:end] for c in columns[name]}


def read_traces(folder: Path) -> dict[tuple[str, int], Trace]:
    """Every trace in a campaign folder by (controller, run); {} when there are none."""
    return {(controller, run): trace for controller, run, _, trace in _stored(folder)}


def trace_folder(controller: str) -> str:
    """The traces/ folder name of a controller in the CSV export: non-alphanumerics replaced by _."""
    return re.sub(r"[^0-9A-Za-z]", "_", controller)


def export_csv(folder: Path) -> int:
    """Write every trace of a campaign folder as traces/<controller>/run<k>.csv (a header row of
    column names, then %.8g numbers, as campaigns wrote them before traces.parquet); return how many."""
    count = 0
    for controller, run, columns, trace in _stored(folder):
        target = Path(folder) / "traces" / trace_folder(controller)
        target.mkdir(parents=True, exist_ok=True)
        np.savetxt(
            target / f"run{run}.csv",
            np.column_stack([trace[c] for c in columns]),
            delimiter=",",
            fmt="%.8g",
            header=",".join(columns),
            comments="",
        )
        count += 1
    return count
