"""The fast paths of the per-session stages (ingest, checks, trim, allan, export) give the bytes of the
code they replace: each replaced function on its own, bit for bit, and the stages' files, byte for byte,
with every fast path switched off against all of them on."""

from __future__ import annotations

import hashlib
import sys
import warnings
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from allanflow import checks, io, timing
from allanflow.config import resolved, stage_settings
from allanflow.simulate import PROFILES, simulate_session, write_mpu6050_log
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_stages import curve_fit_settling, longest_run_by_changes, replaced  # noqa: E402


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
    """The code the fast paths replace (the benchmark's baseline)."""
    for module, name, value in replaced():
        monkeypatch.setattr(module, name, value)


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
        before = _run_stages(raw, tmp_path / "replaced", warmup)
    assert len(fast) == 8 and fast == before


def _outcome(fit, *args) -> bytes | str:
    try:
        return fit(*args).tobytes()
    except (RuntimeError, ValueError) as err:
        return type(err).__name__


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(12, 200),
    amplitude=st.floats(-1.0, 1.0),
    tau_share=st.floats(0.001, 2.0),
    noise=st.floats(0.0, 0.5),
    trend=st.floats(-1e-3, 1e-3),
    start=st.sampled_from([30.0, 10.0, 4.0, 0.5]),
    seed=st.integers(0, 2**16),
    bad=st.sampled_from([None, np.nan, np.inf]),
)
def test_settling_fit_is_curve_fits_bit_for_bit(n, amplitude, tau_share, noise, trend, start, seed, bad):
    """Settlings, no settling, noise only, starts outside the bounds (a ValueError), non-finite block
    means (a ValueError): the parameters' bits, or the same exception."""
    from allanflow.trim import fit_settling

    rng = np.random.default_rng(seed)
    block_s = 60.0
    centres = (np.arange(n) + 0.5) * block_s
    duration = float(n * block_s)
    means = 0.3 + trend * centres + amplitude * np.exp(-centres / (tau_share * duration)) + noise * rng.normal(size=n)
    if bad is not None:
        means[rng.integers(n)] = bad
    line = np.polyfit(centres, np.nan_to_num(means), 1)
    p0 = (line[1], line[0], float(means[0] - np.polyval(line, centres[0])), duration / start)
    args = (centres, means, p0, block_s / 2, duration)
    assert _outcome(fit_settling, *args) == _outcome(curve_fit_settling, *args)


@settings(max_examples=200, deadline=None)
@given(
    x=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=4),
    below=st.lists(st.sampled_from([np.inf, 0.0, 1e-12, 1e-9, 1e-6, 10.0]), min_size=4, max_size=4),
    above=st.lists(st.sampled_from([np.inf, 0.0, 1e-12, 1e-9, 1e-6, 10.0]), min_size=4, max_size=4),
)
def test_forward_difference_jacobian_is_scipys_approx_derivative(x, below, above):
    """Steps flipped at a near bound, shortened where neither direction fits, unbounded: the same bits
    and memory layout as scipy's own 2-point Jacobian."""
    from allanflow.trim import forward_difference_jacobian
    from scipy.optimize._numdiff import approx_derivative

    x0 = np.array(x)
    lower, upper = x0 - np.array(below[: x0.size]), x0 + np.array(above[: x0.size])
    if np.any(lower >= upper):
        return
    grid = np.linspace(0.0, 3.0, 17)

    def fun(p):
        return np.sin(grid * p.sum()) + grid**2 * p[0] - np.exp(-grid * p[-1] * 1e-3)

    f0 = fun(x0)
    ours = forward_difference_jacobian(fun, x0, f0, lower, upper)
    theirs = approx_derivative(fun, x0, method="2-point", f0=f0, bounds=(lower, upper))
    assert ours.tobytes(order="A") == theirs.tobytes(order="A") and ours.strides == theirs.strides


@settings(max_examples=400, deadline=None)
@given(
    values=st.lists(st.sampled_from([0.0, -0.0, 1.0, 2.0, float("nan"), float("inf")]), max_size=80),
    chunk=st.integers(1, 12),
)
def test_longest_run_is_the_replaced_codes(values, chunk):
    """Runs straddling chunk borders, ties (the first of equal runs), NaN ending runs, zeros of both signs."""
    y = np.array(values, dtype=np.float64)
    default, checks.STAT_CHUNK = checks.STAT_CHUNK, chunk
    try:
        found, replaced_found = checks.longest_run(y), longest_run_by_changes(y)
    finally:
        checks.STAT_CHUNK = default
    assert found == replaced_found
    assert checks.longest_run(y) == longest_run_by_changes(y)
