"""Isolated bad stamps: one corrupted timestamp costs its own line, named with what is wrong, and every
line after it is read; a real step back or a reset is judged as before."""

from __future__ import annotations

import numpy as np
import pytest
from allanflow.ingest import timebase
from allanflow.ingest.raw_logs import ingest
from hypothesis import given, settings
from hypothesis import strategies as st

MPU = {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}
MPU_HEADER = "sample,time_ms,dt_ms,ax_raw,ay_raw,az_raw,temp_raw,gx_raw,gy_raw,gz_raw"
CSV = {"format": "csv", "columns": {"t": "t", "ax": "ax", "ay": "ay", "az": "az"}, "accel_unit": "m/s^2"}
N_LINES = 18_000


def csv_text(stamps: list[str]) -> tuple[str, int]:
    """A CSV with a ``t`` column in seconds; the number of lines before the first data line."""
    rows = [f"{t},{i % 7 * 0.01},0.02,9.81" for i, t in enumerate(stamps)]
    return "\n".join(["t,ax,ay,az", *rows]) + "\n", 1


def numbers_text(stamps: list[str]) -> tuple[str, int]:
    return "\n".join(f"{t} {i % 7} 0 16384 0 0 0" for i, t in enumerate(stamps)) + "\n", 0


def mpu_text(stamps: list[str]) -> tuple[str, int]:
    rows = [f"{i},{t},10,{i % 7},-3,16384,-1000,1,2,131" for i, t in enumerate(stamps)]
    return "\n".join([MPU_HEADER, *rows]) + "\n", 1


FORMATS = {
    "csv": (csv_text, CSV, lambda i: f"{0.01 * i:.2f}", "99999.0"),
    "numbers": (numbers_text, MPU, lambda i: str(1000 + 10 * i), "99999000"),
    "mpu6050-serial": (mpu_text, MPU, lambda i: str(10 * i), "99999000"),
}


def read(tmp_path, name: str, text: str, sensor: dict):
    path = tmp_path / name
    path.write_text(text)
    return ingest(path, sensor)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("where", [0, 1, 9_000, N_LINES - 2])
def test_one_corrupted_stamp_in_18000_lines_costs_its_own_line(tmp_path, fmt, where):
    make, sensor, stamp, bad = FORMATS[fmt]
    stamps = [stamp(i) for i in range(N_LINES)]
    clean_text, head = make(stamps)
    clean = read(tmp_path, "clean.log", clean_text, sensor)
    stamps[where] = bad
    spiked = read(tmp_path, "spiked.log", make(stamps)[0], sensor)
    line = head + where + 1
    assert [r[0] for r in spiked.rejects] == [line]
    assert "isolated bad stamp" in spiked.rejects[0][1]
    expected = clean.samples.filter(clean.samples["line"] != line)
    if where == 0:  # the record's origin is now the second stamp
        expected = expected.with_columns(expected["t"] - expected["t"][0])
    assert spiked.samples.drop("t").equals(expected.drop("t"))
    np.testing.assert_allclose(spiked.samples["t"].to_numpy(), expected["t"].to_numpy(), rtol=0, atol=1e-9)
    assert spiked.meta["discontinuities"]["spikes"] == [line]


def test_a_spike_ahead_names_how_far_time_jumps(tmp_path):
    make, sensor, stamp, _ = FORMATS["csv"]
    stamps = [stamp(i) for i in range(100)]
    stamps[50] = "99999.0"
    result = read(tmp_path, "s.csv", make(stamps)[0], sensor)
    assert result.rejects == [
        (52, "time jumps ahead by 99,998.5 s and back: an isolated bad stamp", result.rejects[0][2])
    ]


def test_a_first_stamp_far_behind_the_rest_costs_its_line(tmp_path):
    stamps = ["0", *[str(100_000 + 10 * i) for i in range(1, 50)]]
    result = read(tmp_path, "b.log", numbers_text(stamps)[0], MPU)
    assert [(r[0], r[1]) for r in result.rejects] == [
        (1, "first stamps: 100.01 s behind the ones after, which agree: an isolated bad stamp")
    ]
    assert result.samples["t"][0] == 0.0 and result.samples.height == 49


@pytest.mark.parametrize("run", [1, 3])
def test_a_spike_far_behind_costs_its_own_lines(tmp_path, run):
    stamps = [str(1000 + 10 * i) for i in range(200)]
    for k in range(run):
        stamps[100 + k] = str(5 + k)
    result = read(tmp_path, "b.log", numbers_text(stamps)[0], MPU)
    assert [(r[0], r[1]) for r in result.rejects] == [(101 + k, "time went backwards") for k in range(run)]
    assert result.samples.height == 200 - run


def test_a_few_bad_stamps_in_a_row_cost_their_lines(tmp_path):
    stamps = [str(1000 + 10 * i) for i in range(200)]
    stamps[100:103] = ["99999000", "5000000", "99999010"]
    result = read(tmp_path, "r.log", numbers_text(stamps)[0], MPU)
    assert [r[0] for r in result.rejects] == [101, 102, 103]
    assert np.all(np.diff(result.samples["t"].to_numpy()) > 0) and result.samples.height == 197


def test_a_real_step_back_is_still_judged_against_the_latest_stamp(tmp_path):
    """The clock steps back for good (no header, so no reset): every later stamp below the latest one is
    dropped as today, not taken for a bad stamp."""
    stamps = [str(1000 + 10 * i) for i in range(100)] + [str(500 + 10 * i) for i in range(100)]
    result = read(tmp_path, "back.log", numbers_text(stamps)[0], MPU)
    reasons = {r[1] for r in result.rejects}
    assert reasons == {"time went backwards"} and len(result.rejects) == 100  # all below the latest, 1990 ms
    assert result.meta["discontinuities"]["spikes"] == []


def test_a_reset_after_a_jump_is_a_reset(tmp_path):
    rows_a = [f"{i},{10 * i},10,1,-3,16384,-1000,1,2,131" for i in range(20)]
    rows_b = [f"{i},{10 * i},10,1,-3,16384,-1000,1,2,131" for i in range(20)]
    rows_a[-1] = "19,99999000,10,1,-3,16384,-1000,1,2,131"  # a jump just before the reset stays a sample
    result = read(tmp_path, "reset.log", "\n".join([MPU_HEADER, *rows_a, MPU_HEADER, *rows_b]) + "\n", MPU)
    assert result.samples.height == 40
    assert [(r[0], r[1]) for r in result.rejects] == [(22, "header repeated mid-file (device reset?)")]
    assert result.meta["discontinuities"]["resets"] == [{"line": 23}]


# --- the vectorised judgement against a plain one-stamp-at-a-time reference ------------------------


def reference_isolated(counts, nominal, reset_starts, last, started):
    """:func:`timebase.isolated_stamps` written for reading: every run start, every run length."""
    n, steps = len(counts), timebase.IN_LINE_STEPS * nominal
    spike, jump, at_start = [False] * n, [0.0] * n, [False] * n
    for m in range(1, timebase.MAX_SPIKE_RUN + 1):
        if started or n < m + 2 or any(k in reset_starts for k in range(m + 2)):
            break
        b, limit = counts[m], (m + 1) * steps
        if 0 < counts[m + 1] - b <= steps and all(abs(counts[k] - b) > limit for k in range(m)):
            for k in range(m):
                if not spike[k]:
                    jump[k], at_start[k] = counts[k] - b, True
                spike[k] = True
            break
    for m in range(1, timebase.MAX_SPIKE_RUN + 1):
        for i in range(n - m):
            if i == 0 and not started:
                continue
            a, b = (counts[i - 1] if i else last), counts[i + m]
            limit = (m + 1) * steps
            if any(k in reset_starts for k in range(i, i + m + 1)):
                continue
            if 0 < b - a <= limit and all(counts[k] - a > limit for k in range(i, i + m)):
                for k in range(i, i + m):
                    jump[k] = jump[k] if spike[k] else counts[k] - a
                    spike[k] = True
    return spike, jump, at_start


def spiked_stamps(draw_steps, spikes, start):
    counts = start + np.concatenate([[0.0], np.cumsum(draw_steps)])
    for where, run, size in spikes:
        at = min(where, counts.size)
        counts[at : at + run] += size
    return counts


@settings(max_examples=400, deadline=None)
@given(
    steps=st.lists(st.sampled_from([10, 10, 10, 9, 11, 0, -3, 150, 5000]), max_size=120),
    spikes=st.lists(
        st.tuples(
            st.one_of(st.integers(0, 3), st.integers(0, 120), st.integers(115, 121)),
            st.integers(1, 6),
            st.sampled_from([1e6, -1e6, 300.0, -300.0, 2e5, -5e4]),
        ),
        max_size=4,
    ),
    start=st.sampled_from([0.0, 1e5]),
    resets=st.lists(st.integers(-1, 120), max_size=3),
    started=st.booleans(),
)
def test_isolated_stamps_are_judged_vectorised_as_one_at_a_time(steps, spikes, start, resets, started):
    counts = spiked_stamps(steps, spikes, start)
    local = np.array(sorted({r for r in resets if r < counts.size}), dtype=np.int64)
    last = start - 10.0
    spike, jump, at_start = timebase.isolated_stamps(counts, 10.0, local, last, started)
    want_spike, want_jump, want_start = reference_isolated(
        counts.tolist(), 10.0, {int(r) + 1 for r in local}, last, started
    )
    assert spike.tolist() == want_spike and at_start.tolist() == want_start
    assert jump.tolist() == want_jump


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(st.sampled_from([10, 10, 10, 9, 11, 0, -3]), min_size=2, max_size=120),
    spikes=st.lists(st.tuples(st.integers(0, 120), st.integers(1, 3), st.sampled_from([1e6, -1e6, 2e5])), max_size=3),
    split=st.integers(0, 120),
)
def test_time_base_in_two_chunks_keeps_every_stamp_but_the_bad_ones_in_order(steps, spikes, split):
    """Fed in two chunks, the kept times only go forward, and no stamp but the flagged ones is lost to a
    spike: a chunk's kept stamps are those the time base kept without the spikes, or more."""
    counts = spiked_stamps(steps, spikes, 1000.0)
    clock = timebase.TimeBase(1e-3, None)
    cut = min(split, counts.size)
    times, kept = [], []
    for lo, hi in ((0, cut), (cut, counts.size)):
        t, keep, events = clock.feed(counts[lo:hi], hi - lo, [])
        times += t[keep].tolist()
        kept += keep.tolist()
        assert all(not keep[i] for i, _ in events["spikes"])
        assert all("isolated bad stamp" in reason for _, reason in events["spikes"])
    assert np.all(np.diff(times) > 0)
    assert len(kept) == counts.size


def test_a_bad_stamp_closing_a_chunk_is_bridged_when_the_next_chunk_comes_back():
    clock = timebase.TimeBase(1e-3, None)
    t1, keep1, _ = clock.feed(np.array([0.0, 10, 20, 30, 99_999_000]), 5, [])
    t2, keep2, events = clock.feed(np.array([50.0, 60, 70]), 3, [])
    assert keep1.all() and keep2.all()
    assert events["bridged"] == [(0, pytest.approx(99_998.97))] and events["resets"] == [0]
    assert t2.tolist() == pytest.approx([99_999.01, 99_999.02, 99_999.03])


def test_a_gap_closing_a_chunk_is_a_gap():
    clock = timebase.TimeBase(1e-3, None)
    clock.feed(np.array([0.0, 10, 20, 30, 5_000_000]), 5, [])
    t2, keep2, events = clock.feed(np.array([5_000_010.0, 5_000_020]), 2, [])
    assert keep2.all() and "bridged" not in events and events["resets"] == []
    assert t2.tolist() == pytest.approx([5_000.01, 5_000.02])


@pytest.mark.parametrize(("past_its_end", "bridged"), [(-20, False), (0, True), (10, True), (25, False)])
def test_every_line_after_a_bad_stamp_is_read_whatever_the_chunking(tmp_path, monkeypatch, past_its_end, bridged):
    """A piece of the file (CHUNK_BYTES) ending at the bad stamp's line: it was given out before the next
    line could judge it, so it stays a sample, named in a warning, and the count is bridged after it."""
    stamps = [str(1000 + 10 * i) for i in range(300)]
    stamps[40] = "99999000"
    text = numbers_text(stamps)[0]
    monkeypatch.setattr("allanflow.ingest.lines.CHUNK_BYTES", len("\n".join(text.split("\n")[:41])) + 1 + past_its_end)
    result = read(tmp_path, "c.log", text, MPU)
    assert np.all(np.diff(result.samples["t"].to_numpy()) > 0)
    if bridged:
        assert result.samples.height == 300 and not result.rejects
        assert result.meta["warnings"][0].startswith("line 41: time jumps ahead by 99,997.6 s at the end of a piece")
        assert result.meta["discontinuities"]["resets"] == [{"line": 42}]
    else:
        assert result.samples.height == 299 and [r[0] for r in result.rejects] == [41]
