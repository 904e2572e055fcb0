"""The Parquet table writer: row groups gathered from frames of any size, and no file left by a failure."""

from __future__ import annotations

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from allanflow import files
from allanflow.files import TableWriter, read_table


def frames_of(sizes: list[int]) -> list[pl.DataFrame]:
    starts = np.cumsum([0, *sizes])
    return [
        pl.DataFrame({"t": np.arange(a, b, dtype=np.float64), "line": np.arange(a, b)})
        for a, b in zip(starts, starts[1:])
    ]


def group_sizes(path) -> list[int]:
    metadata = pq.read_metadata(path)
    return [metadata.row_group(i).num_rows for i in range(metadata.num_row_groups)]


@pytest.mark.parametrize(
    "sizes",
    [[10] * 12, [10] * 12 + [300, 7], [49, 49, 49], [101], [250], [0, 10, 45], [100, 100, 100, 1]],
)
def test_frames_are_gathered_into_row_groups_of_the_minimum_to_the_maximum(tmp_path, monkeypatch, sizes):
    monkeypatch.setattr(files, "ROW_GROUP_ROWS", 100)
    monkeypatch.setattr(files, "MIN_GROUP_ROWS", 50)
    writer = TableWriter(tmp_path / "t.parquet")
    for frame in frames_of(sizes):
        writer.write(frame)
    writer.close({"kind": "test"})
    table, meta = read_table(tmp_path / "t.parquet")
    assert table.equals(pl.concat(frames_of(sizes))) and meta == {"kind": "test"}
    *whole, last = group_sizes(tmp_path / "t.parquet")
    assert all(50 <= n <= 100 for n in whole) and 0 <= last <= 100


def test_an_empty_table_is_written(tmp_path):
    writer = TableWriter(tmp_path / "t.parquet")
    writer.write(frames_of([0])[0])
    writer.close({})
    assert read_table(tmp_path / "t.parquet")[0].height == 0


class FailingWriter:
    """A ParquetWriter on a full disk: it opens, then every write fails."""

    def __init__(self, path, schema, **options) -> None:
        self.path = path
        open(path, "wb").close()

    def write_table(self, table, row_group_size=None) -> None:
        raise OSError(28, "No space left on device")

    def close(self) -> None:
        pass


@pytest.mark.parametrize("sizes", [[10], [60, 60, 10]])
def test_a_failed_write_leaves_no_file(tmp_path, monkeypatch, sizes):
    monkeypatch.setattr(files, "MIN_GROUP_ROWS", 50)
    monkeypatch.setattr(files.pq, "ParquetWriter", FailingWriter)
    writer = TableWriter(tmp_path / "t.parquet")
    with pytest.raises(OSError, match="No space left"):
        for frame in frames_of(sizes):
            writer.write(frame)
        writer.close({})
    writer.abort()  # as a caller's clean-up does: harmless after the writer's own
    assert not list(tmp_path.iterdir())
