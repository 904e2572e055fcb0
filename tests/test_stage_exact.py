"""The fast paths of the per-session stages (ingest, checks, trim, allan, export) give the bytes of the
code they replace: each replaced function on its own, bit for bit, and the stages' files, byte for byte,
with every fast path switched off against all of them on."""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import polars as pl
import pytest
from allanflow import checks, io, timing
from allanflow.config import resolved, stage_settings
from allanflow.simulate import PROFILES, simulate_session, write_mpu6050_log
from hypothesis import given, settings
from hypothesis import strategies as st


def bits(value: float) -> int:
    return int(np.float64(value).view(np.int64))


@settings(max_examples=400, deadline=None)
@given(
    values=st.lists(
        st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, 1e308, -1e308]),
            st.integers(-3, 3).map(lambda k: k * 0.1),
        ),
        min_size=1,
        max_size=300,
    )
)
def test_median_is_numpys_bit_for_bit(values):
    """Ties, zeros of both signs, NaN, infinities and overflowing middles included."""
    y = np.array(values, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = float(np.median(y))
        assert bits(timing.median(y)) == bits(expected)
        assert bits(timing.median(y[::2])) == bits(float(np.median(y[::2])))  # a strided view


@pytest.mark.parametrize("n", [3, 4, 719_999, 720_000])
def test_median_of_long_quantized_series_is_numpys(n):
    rng = np.random.default_rng(n)
    y = np.round(rng.normal(size=n) * 40) * 0.0006  # counts times a scale, as ingest writes them
    for series in (y, np.diff(y), np.abs(y - np.median(y)), 0.01 + 1e-17 * rng.integers(-2, 3, n)):
        assert bits(timing.median(series)) == bits(float(np.median(series)))


def test_held_table_reads_what_the_column_table_reads(tmp_path):
    from allanflow.io import ColumnTable, HeldTable

    frame = pl.DataFrame({"t": np.arange(2500) / 7.0, "ax": np.sin(np.arange(2500.0)), "line": np.arange(1, 2501)})
    io.write_table(tmp_path / "s.parquet", frame, {"status": "pass"})
    column, held = ColumnTable(tmp_path / "s.parquet"), HeldTable(ColumnTable(tmp_path / "s.parquet"))
    assert (held.columns, held.height, held.meta) == (column.columns, column.height, column.meta)
    for name in frame.columns:
        assert held[name].equals(column[name])
    for offset, length in ((0, 0), (0, 2500), (17, 1000), (2400, 500)):
        assert held.rows(offset, length).equals(column.rows(offset, length))
    assert all(a.equals(b) for a, b in zip(held.batches(), column.batches(), strict=True))


def _config(raw: str, warmup) -> dict:
    return resolved(
        {
            "sensors": {"mpu": {"model": "MPU6050", "format": "mpu6050-serial", "accel_range_g": 2}},
            "sessions": {"s": {"sensor": "mpu", "raw": raw, "warmup": warmup}},
            "allan": {"taus": 5, "kinds": ["modified", "hadamard"]},
            "qc": {"min_kept_s": 300},
        }
    )


def _run_stages(raw: str, out, warmup) -> dict[str, str]:
    """ingest, checks, trim and allan of one session into ``out``: the SHA-256 of every file written."""
    from allanflow import allan, ingest, trim

    config = _config(raw, warmup)

    def given(stage):
        return stage_settings(config, "s", stage)

    out.mkdir()
    p = {name: str(out / name) for name in ("samples.parquet", "rejects.csv", "checks.json", "trimmed.parquet",
                                            "qc.json", "allan.parquet")}  # fmt: skip
    kinds = [str(out / f"allan_{kind}.parquet") for kind in config["allan"]["kinds"]]
    ingest.run(raw, given("ingest"), p["samples.parquet"], p["rejects.csv"])
    checks.run(p["samples.parquet"], given("checks"), p["checks.json"])
    trim.run(p["samples.parquet"], p["checks.json"], given("trim"), p["trimmed.parquet"], p["qc.json"])
    allan.run(p["trimmed.parquet"], p["qc.json"], given("allan"), p["allan.parquet"], kinds_out=kinds)
    return {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted(out.iterdir())}


def _without_fast_paths(monkeypatch) -> None:
    """The code the fast paths replace: every table read a column at a time, np.median."""
    monkeypatch.setattr(io, "BATCH_ROWS", -1)
    for module in (checks, timing):
        monkeypatch.setattr(module, "median", lambda values: float(np.median(values)))


@pytest.mark.parametrize(("warmup", "gaps"), [(120, False), ("auto", True)])
def test_stage_files_are_the_bytes_of_the_replaced_code(tmp_path, monkeypatch, warmup, gaps):
    """A session with a temperature, a fixed or automatic warm-up and (second case) short gaps that the
    trim fills: every file of the four stages is the same with and without the fast paths."""
    session = simulate_session(PROFILES["mpu6050"], 1800, 20.0, seed=7)
    if gaps:
        session = session.filter(~pl.int_range(pl.len()).is_in([500, 501, 9000, 20000, 20001, 20002]))
    raw = str(write_mpu6050_log(tmp_path / "s.log", session, seed=7))
    fast = _run_stages(raw, tmp_path / "fast", warmup)
    with monkeypatch.context() as patched:
        _without_fast_paths(patched)
        replaced = _run_stages(raw, tmp_path / "replaced", warmup)
    assert len(fast) == 8 and fast == replaced
