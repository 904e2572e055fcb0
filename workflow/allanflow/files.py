"""Deterministic writers and readers for the files that travel between stages.

Parquet tables carry their stage metadata as JSON under the key ``allanflow`` of the file's key-value
metadata; JSON files are written with sorted keys and a trailing newline so equal inputs give
byte-identical outputs.
"""

from __future__ import annotations

import json
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from allanflow.contracts import clean as _clean
from allanflow.contracts import read_json, write_json  # noqa: F401 - the stages' JSON files

META_KEY = b"allanflow"
ROW_GROUP_ROWS = 1_000_000
MIN_GROUP_ROWS = ROW_GROUP_ROWS // 4  # a table's frames are gathered into row groups of at least this
GROUPS_PER_READ = 8  # row groups decoded together when a column is read into one array
BATCH_ROWS = 4 * ROW_GROUP_ROWS  # rows per frame of ColumnTable.batches (a schema check holds one)
PARQUET_OPTIONS = {"compression": "zstd", "compression_level": 1}  # as small as level 3 here, faster


def write_table(path: str | Path, table: pl.DataFrame, meta: dict) -> None:
    """Write a Parquet table with ``meta`` embedded as JSON metadata (zstd, row groups of at most 1M rows)."""
    writer = TableWriter(path)
    writer.write(table)
    writer.close(meta)


def read_table(path: str | Path) -> tuple[pl.DataFrame, dict]:
    """Read a table written by :func:`write_table`: the frame and its metadata dict."""
    with pq.ParquetFile(str(path)) as file:  # not pq.read_table: it imports pyarrow.dataset (and pandas)
        return pl.from_arrow(file.read()), _meta_of(file.metadata)


def read_meta(path: str | Path) -> dict:
    """The ``allanflow`` metadata of a Parquet table, from the file's key-value metadata (where
    :class:`TableWriter` puts it)."""
    return _meta_of(pq.read_metadata(str(path)))


def _meta_of(footer: pq.FileMetaData) -> dict:
    return json.loads((footer.metadata or {}).get(META_KEY, b"{}"))


class TableWriter:
    """A Parquet table written frame by frame, so a table larger than memory can be produced; the
    metadata is added at :meth:`close`, and the file only appears then (written next to it and renamed),
    so a crash never leaves a half table under the final name, and a failed write leaves no file at all.

    Frames are gathered into row groups of MIN_GROUP_ROWS to ROW_GROUP_ROWS rows (the last may be
    shorter), so the row groups do not shrink with the frames the writer is fed (ingest hands
    over each piece of the file as it is read): a dictionary-encoded column holds a dictionary in each,
    and small ones make a larger file. Each group is encoded on a background thread (pyarrow releases
    the GIL) while the caller prepares the next; at most one group waits, so memory stays at two groups.
    """

    def __init__(self, path: str | Path, options=None) -> None:
        """``options``: a function of the first frames gathered (a DataFrame of at least MIN_GROUP_ROWS
        rows, or the whole table when shorter) giving writer options that differ from PARQUET_OPTIONS (a
        column's encoding), for a writer that knows its columns."""
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.options = options
        self.writer: pq.ParquetWriter | None = None
        self.schema = None
        self.pool = ThreadPoolExecutor(max_workers=1)
        self.pending: Future | None = None
        self.gathered: list[pl.DataFrame] = []

    def write(self, frame: pl.DataFrame) -> None:
        self.gathered.append(frame)
        if sum(f.height for f in self.gathered) >= MIN_GROUP_ROWS:
            self._failing_aborts(self._write_gathered)

    def _write_gathered(self) -> None:
        frames, self.gathered = self.gathered, []
        tables = [_as_arrow(frame) for frame in frames]
        if self.writer is None:
            self.schema = tables[0].schema
            self.path.parent.mkdir(parents=True, exist_ok=True)
            options = dict(PARQUET_OPTIONS)
            if self.options:
                options |= self.options(pl.concat(frames, how="diagonal_relaxed", rechunk=False))
            self.writer = pq.ParquetWriter(str(self.partial), self.schema, **options)
        # a cast only where needed: it imports pyarrow.compute
        tables = [t if t.schema.equals(self.schema) else t.cast(self.schema) for t in tables]
        arrow = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
        self._wait()
        groups = max(-(-arrow.num_rows // ROW_GROUP_ROWS), 1)  # of equal size: none under MIN_GROUP_ROWS
        self.pending = self.pool.submit(self.writer.write_table, arrow, max(-(-arrow.num_rows // groups), 1))

    def _wait(self) -> None:
        if self.pending is not None:
            pending, self.pending = self.pending, None
            pending.result()

    def close(self, meta: dict) -> None:
        self._failing_aborts(self._close, meta)

    def _close(self, meta: dict) -> None:
        if self.gathered:
            self._write_gathered()
        if self.writer is None:
            raise ValueError(f"{self.path}: no rows were written")
        self._wait()
        self.pool.shutdown()
        payload = json.dumps(_clean(meta), sort_keys=True, ensure_ascii=False)
        self.writer.add_key_value_metadata({META_KEY.decode(): payload})
        self.writer.close()
        self.partial.replace(self.path)

    def _failing_aborts(self, step, *args) -> None:
        """``step``, after which a failure (a full disk, a cast) leaves no partial file behind."""
        try:
            step(*args)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Drop the table: nothing is left of it on disk (it may be called again)."""
        self.gathered, self.pending = [], None
        self.pool.shutdown(cancel_futures=True)
        writer, self.writer = self.writer, None
        try:
            if writer is not None:
                writer.close()
        finally:
            self.partial.unlink(missing_ok=True)


def _as_arrow(frame: pl.DataFrame) -> pa.Table:
    """``frame`` as an Arrow table. Numeric columns go over one at a time, each in its own chunks: the
    frame's ``to_arrow`` first copies every column into chunks aligned across columns (a parsed column
    comes in one chunk per block polars parsed), which the Parquet writer does not need."""
    if frame.width and all(dtype.is_numeric() or dtype == pl.Boolean for dtype in frame.dtypes):
        return pa.table({name: pa.chunked_array(frame.get_column(name)) for name in frame.columns})
    return frame.to_arrow()


class CsvWriter:
    """A CSV file written frame by frame (header once), renamed into place at :meth:`close`."""

    def __init__(self, path: str | Path, schema: dict) -> None:
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.handle = open(self.partial, "wb")  # noqa: SIM115 - closed in close() or abort()
        pl.DataFrame(schema=schema).write_csv(self.handle)

    def write(self, frame: pl.DataFrame) -> None:
        frame.write_csv(self.handle, include_header=False)

    def close(self) -> None:
        self.handle.close()
        self.partial.replace(self.path)

    def abort(self) -> None:
        self.handle.close()
        self.partial.unlink(missing_ok=True)


class ColumnTable:
    """A Parquet table read one column at a time, for records too long to hold whole (a day at 1 kHz
    is 86 million rows, 6 GB as a table): ``table[name]`` reads that column as a polars Series, and
    ``columns``, ``height`` and ``meta`` come from the file's footer. Stages use it where they would use
    a DataFrame; nothing is cached, so a stage holds only the columns it is working on."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.file = pq.ParquetFile(str(path))
        self.columns: list[str] = self.file.schema_arrow.names
        self.height: int = self.file.metadata.num_rows
        self.meta = _meta_of(self.file.metadata)  # the footer is read once

    def __getitem__(self, name: str) -> pl.Series:
        """Column ``name``. A numeric column without nulls is decoded a few row groups at a time into one
        numpy array that the Series wraps without a copy: it takes its size in memory once, where reading
        it whole would hold the decoded Arrow buffers and their contiguous copy."""
        groups = range(self.file.num_row_groups)
        kind = self.file.schema_arrow.field(name).type
        if len(groups) <= GROUPS_PER_READ or not (pa.types.is_floating(kind) or pa.types.is_integer(kind)):
            return pl.Series(name, self.file.read(columns=[name]).column(0))
        out = np.empty(self.height, dtype=kind.to_pandas_dtype())
        position = 0
        for first in groups[::GROUPS_PER_READ]:
            part = self.file.read_row_groups(groups[first : first + GROUPS_PER_READ], columns=[name]).column(0)
            if part.null_count:
                return pl.Series(name, self.file.read(columns=[name]).column(0))
            out[position : position + len(part)] = part.to_numpy()
            position += len(part)
        return pl.Series(name, out)

    def rows(self, offset: int, length: int) -> pl.DataFrame:
        """Rows [offset, offset + length) of every column (only the row groups they lie in are read)."""
        return pl.scan_parquet(self.path).slice(offset, length).collect()

    def batches(self, rows: int = BATCH_ROWS):
        """The whole table as DataFrames of about ``rows`` rows, in order."""
        for batch in self.file.iter_batches(batch_size=rows):
            yield pl.from_arrow(batch)


class HeldTable:
    """A :class:`ColumnTable` read once and held: the same ``columns``, ``height``, ``meta``,
    ``table[name]``, ``rows()`` and ``batches()`` (the very frames ``ColumnTable.batches`` gives, so a
    schema check sees what it would see there), each from that one read instead of a read per column
    or row range. For a record of at most BATCH_ROWS rows, which the schema check holds whole anyway."""

    def __init__(self, table: ColumnTable) -> None:
        self.path, self.columns, self.height, self.meta = table.path, table.columns, table.height, table.meta
        self._batches = list(table.batches())
        if len(self._batches) == 1:
            self.frame = self._batches[0]
        elif self._batches:
            self.frame = pl.concat(self._batches)
        else:
            self.frame = pl.from_arrow(table.file.schema_arrow.empty_table())

    def __getitem__(self, name: str) -> pl.Series:
        return self.frame[name]

    def rows(self, offset: int, length: int) -> pl.DataFrame:
        return self.frame.slice(offset, length)

    def batches(self):
        yield from self._batches


def stage_table(path: str | Path) -> ColumnTable | HeldTable:
    """The Parquet table a stage reads: held whole when it has at most BATCH_ROWS rows (a schema check
    holds that much at once anyway: at most a few hundred MB), else read a column at a time
    (:class:`ColumnTable`), so a day-long record never sits in memory whole."""
    table = ColumnTable(path)
    return table if table.height > BATCH_ROWS else HeldTable(table)
