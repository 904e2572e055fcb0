"""Checks: each fault planted where the test knows it is; a clean recording of the same length passes."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from allanflow.qc import checks
from allanflow.qc.checks import Policy, apply_policy, longest_run, run_checks
from allanflow.units import STANDARD_GRAVITY
from hypothesis import given, settings
from hypothesis import strategies as st

RATE = 50.0
N = 30_000
SENSOR = {"format": "csv", "accel_range_g": 2, "rate_hz": RATE}


def clean(seed: int = 0) -> pl.DataFrame:
    rng = np.random.default_rng(seed)
    t = np.arange(N) / RATE
    return pl.DataFrame(
        {
            "t": t,
            "ax": 0.01 * rng.standard_normal(N),
            "ay": 0.01 * rng.standard_normal(N),
            "az": STANDARD_GRAVITY + 0.01 * rng.standard_normal(N),
            "line": np.arange(1, N + 1),
        }
    )


def meta_for(samples: pl.DataFrame) -> dict:
    return {"n_samples": samples.height, "n_rejects": 0, "discontinuities": {}}


def by_name(result: dict) -> dict:
    return {c["name"]: c for c in result["checks"]}


def test_clean_recording_passes_every_check():
    samples = clean()
    result = run_checks(samples, meta_for(samples), SENSOR, Policy.defaults())
    failing = [c for c in result["checks"] if c["status"] != "pass"]
    assert failing == []
    assert result["status"] == "pass" and len(result["segments"]) == 1


def test_gap_is_found_with_position_and_splits_record():
    samples = clean()
    samples = samples.filter((pl.col("t") < 200.0) | (pl.col("t") >= 210.0))
    result = run_checks(samples, meta_for(samples), SENSOR, Policy.defaults())
    gaps = by_name(result)["gaps"]
    assert gaps["status"] == "warn" and gaps["value"] == 1
    assert "500 missing samples" in gaps["detail"] and "199.980 s" in gaps["detail"]
    assert [s["n"] for s in result["segments"]] == [10_000, N - 10_500]


def test_short_gap_is_not_a_split():
    samples = clean().filter(~pl.col("line").is_in([101, 102]))
    result = run_checks(samples, meta_for(samples), SENSOR, Policy.defaults())
    assert by_name(result)["gaps"]["value"] == 1 and len(result["segments"]) == 1


def test_saturation_counts_samples_at_full_scale():
    samples = clean().with_columns(
        pl.when(pl.col("line").is_between(1000, 1009)).then(2 * STANDARD_GRAVITY).otherwise(pl.col("ax")).alias("ax")
    )
    check = by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["saturation:ax"]
    assert check["status"] == "warn" and check["value"] == 10


def test_stuck_output_is_found_with_its_start():
    samples = clean().with_columns(
        pl.when(pl.col("line").is_between(5001, 6000)).then(0.0).otherwise(pl.col("ay")).alias("ay")
    )
    check = by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["stuck:ay"]
    assert check["status"] == "warn" and check["value"] == 1000 and "t = 100.000 s" in check["detail"]


def test_spikes_found_by_robust_rule():
    y = clean()["az"].to_numpy().copy()
    y[[1234, 20000]] += 1.0
    samples = clean().with_columns(pl.Series("az", y))
    check = by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["spikes:az"]
    assert check["value"] == 2 and "24.680 s" in check["detail"]


def test_print_quantization_warns():
    samples = clean().with_columns(pl.col("ax").round(1))
    assert (
        by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["resolution:ax"]["status"] == "warn"
    )


def test_wrong_units_fail_the_gravity_check():
    samples = clean().with_columns([pl.col(a) / STANDARD_GRAVITY for a in ("ax", "ay", "az")])
    result = run_checks(samples, meta_for(samples), SENSOR, Policy.defaults())
    assert by_name(result)["gravity"]["status"] == "fail" and result["status"] == "fail"


def test_tilt_from_nearest_axis():
    angle = np.radians(5.0)
    samples = clean().with_columns(
        pl.lit(STANDARD_GRAVITY * np.sin(angle)).alias("ax"), pl.lit(STANDARD_GRAVITY * np.cos(angle)).alias("az")
    )
    assert by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["tilt"]["value"] == pytest.approx(
        5.0
    )


def test_motion_event_is_found():
    y = clean()["ax"].to_numpy().copy()
    y[9000:9500] += np.sin(np.arange(500)) * 0.5
    samples = clean().with_columns(pl.Series("ax", y))
    check = by_name(run_checks(samples, meta_for(samples), SENSOR, Policy.defaults()))["motion"]
    assert check["status"] == "warn" and check["value"] >= 1 and "180 s" in check["detail"]


def test_schema_violation_is_a_failed_session_not_a_traceback():
    samples = clean().with_columns(pl.when(pl.col("line") == 7).then(float("nan")).otherwise(pl.col("ax")).alias("ax"))
    result = run_checks(samples, meta_for(samples), SENSOR, Policy.defaults())
    assert result["status"] == "fail" and "row 6" in by_name(result)["schema"]["detail"]


def test_policy_overrides_triggered_checks():
    checks = [
        {"name": "gaps", "status": "warn", "value": 1, "detail": "x"},
        {"name": "spikes:ax", "status": "warn", "value": 2, "detail": "y"},
    ]
    out = apply_policy(checks, Policy.defaults(policy={"gaps": "fail", "spikes": "pass"}))
    assert [c["status"] for c in out] == ["fail", "pass"]


def test_failed_ingest_is_reported():
    result = run_checks(
        pl.DataFrame(), {"status": "fail", "reason": "raw/x.log: file is empty"}, SENSOR, Policy.defaults()
    )
    assert result["status"] == "fail" and result["checks"][0]["detail"] == "raw/x.log: file is empty"


def test_longest_run():
    assert longest_run(np.array([1, 1, 2, 2, 2, 3])) == (3, 2)


def _longest_run_by_definition(values: list[float]) -> tuple[int, int]:
    best, best_start = (0, 0) if not values else (1, 0)
    for start in range(len(values)):
        end = start + 1
        while end < len(values) and values[end] == values[start]:
            end += 1
        if end - start > best:
            best, best_start = end - start, start
    return best, best_start


@settings(max_examples=300, deadline=None)
@given(
    values=st.lists(st.sampled_from([0.0, 1.0, 2.0, float("nan")]), max_size=60),
    chunk=st.integers(1, 9),
)
def test_chunked_signal_statistics_do_not_depend_on_the_chunk(values, chunk):
    """Runs, white sigma, distinct values and block medians computed chunk by chunk equal their
    definitions whatever the chunk size, runs and NaNs straddling chunk borders included."""
    y = np.array(values)
    finite = np.nan_to_num(y, nan=5.0) * 0.1 + np.arange(y.size) ** 1.5
    default, checks.STAT_CHUNK = checks.STAT_CHUNK, chunk
    try:
        run, sigma, levels = longest_run(y), checks.white_sigma(finite), checks.distinct_values(y)
        level = checks.local_median(finite, block=3)
    finally:
        checks.STAT_CHUNK = default
    assert run == _longest_run_by_definition(values)
    assert np.array_equal(levels, np.unique(y), equal_nan=True)
    whole = y.size // 3 * 3
    expected = [
        np.median(finite[i - i % 3 : i - i % 3 + 3]) if i < whole else np.median(finite[whole:]) for i in range(y.size)
    ]
    assert np.array_equal(level, np.array(expected, dtype=float))
    if y.size > 1:
        assert sigma == pytest.approx(np.std(np.diff(finite)) / np.sqrt(2), rel=1e-9, abs=1e-12)
    else:
        assert np.isnan(sigma)


def test_schema_is_checked_batch_by_batch_and_across_batch_borders(tmp_path, monkeypatch):
    from allanflow.files import ColumnTable, write_table
    from allanflow.schemas import Samples, violations

    good = pl.DataFrame({"t": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0], "ax": [0.0] * 6, "line": [1, 2, 3, 4, 5, 6]})
    back = good.with_columns(pl.Series("t", [0.0, 1.0, 2.0, 1.5, 4.0, 5.0]))  # t goes back at a border
    batches = ColumnTable.batches
    monkeypatch.setattr(ColumnTable, "batches", lambda self, rows=3: batches(self, 3))
    for name, table in (("good", good), ("back", back)):
        write_table(tmp_path / f"{name}.parquet", table, {})
    assert violations(Samples, ColumnTable(tmp_path / "good.parquet")) == []
    problems = violations(Samples, ColumnTable(tmp_path / "back.parquet"))
    assert problems == ["t_strictly_increasing on t: 1.5 after 2.0 (row 3)"]
    assert violations(Samples, back) != []  # the same table whole fails inside pandera's own check


@settings(max_examples=60, deadline=None)
@given(
    block=st.integers(1, 40),
    values=st.lists(
        st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.integers(-3, 3).map(float)), min_size=1, max_size=600
    ),
)
def test_local_median_is_each_blocks_sorted_middle(block, values):
    """The spike check's local level: each block's median (tests/reference.py, sorted lists) repeated over
    the block, the tail one block; ties, odd and even blocks, and NaN (the block's median is NaN) included,
    to 1e-12 relative."""
    import reference

    y = np.array(values)
    whole = y.size // block * block
    pieces = [values[lo : lo + block] for lo in range(0, whole, block)] + ([values[whole:]] if whole < y.size else [])
    expected = np.concatenate([np.full(len(p), reference.median(p)) for p in pieces])
    np.testing.assert_allclose(checks.local_median(y, block=block), expected, rtol=1e-12, atol=0, equal_nan=True)


def test_spike_threshold_is_in_normal_robust_sigmas():
    """spike_mads is in standard deviations of normal noise (the MAD times 1.4826): a 6-sigma spike on
    unit white noise is found, a 4-sigma one is not (at the default spike_mads of 5)."""
    rng = np.random.default_rng(7)
    y = rng.standard_normal(20_000)
    y[5000], y[12000] = 8.0, 4.0  # one far beyond 5 sigma, one within it
    t = np.arange(y.size) / 100.0
    found = checks.spike_check("ax", y, t, Policy.defaults(spike_mads=5.0))
    assert found["value"] >= 1 and "t = 50.000 s" in found["detail"] and "120.000" not in found["detail"]


@pytest.mark.parametrize(("interval_s", "status"), [(0.01, "pass"), (0.5, "pass"), (10.0, "warn")])
def test_a_rate_slower_than_any_imu_logs_asks_whether_the_times_are_milliseconds(interval_s, status):
    # a phone's "Timestamp (ms)" column read as seconds gives 0.1 Hz for a 100 Hz record
    from allanflow.qc.sampling import rate_checks

    rate = rate_checks(interval_s, None, None, None, checks.check)[0]  # no declared rate: no policy read
    assert rate["name"] == "sampling_rate" and rate["status"] == status
    assert ("is the time column in milliseconds?" in rate["detail"]) == (status == "warn")
