"""Ingest: every dialect and fault on small files made here; line accounting as a property."""

from __future__ import annotations

import gzip
import zlib
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from allanflow.ingest.raw_logs import IngestError, ingest
from allanflow.stats.simulate import PROFILES, simulate_session
from allanflow.study.recordings import write_mpu6050_log
from allanflow.units import STANDARD_GRAVITY
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

MPU = {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}
HEADER = "sample,time_ms,dt_ms,ax_raw,ay_raw,az_raw,temp_raw,gx_raw,gy_raw,gz_raw"


def mpu_rows(n: int, start_ms: int = 0, step_ms: int = 10) -> list[str]:
    return [f"{i},{start_ms + i * step_ms},{step_ms},{i % 7},{-3},{16384},{-1000},{1},{2},{131}" for i in range(n)]


def write(tmp_path, name: str, text: str, encoding: str = "utf-8", newline: str = "\n", gz: bool = False):
    data = text.replace("\n", newline).encode(encoding)
    path = tmp_path / name
    path.write_bytes(gzip.compress(data, mtime=0) if gz else data)
    return path


def accounted(result) -> bool:
    meta = result.meta
    lines = set(result.samples["line"].to_list()) | {r[0] for r in result.rejects}
    return meta["n_lines"] == meta["n_recognised"] + meta["n_samples"] + meta["n_rejects"] and len(lines) == (
        meta["n_samples"] + meta["n_rejects"]
    )


def test_csv_header_dialect_scales_counts_to_si(tmp_path):
    path = write(tmp_path, "a.log", "\n".join(["# accel_range_g=2", HEADER, *mpu_rows(50)]) + "\n")
    result = ingest(path, MPU)
    assert result.meta["dialect"] == "csv-header"
    assert result.samples.height == 50 and not result.rejects
    assert result.samples["az"][0] == pytest.approx(STANDARD_GRAVITY)
    assert result.samples["gz"][0] == pytest.approx(np.radians(1.0))
    assert result.samples["temp_c"][0] == pytest.approx(-1000 / 340 + 36.53)
    assert result.samples["t"][1] == pytest.approx(0.01)
    assert result.samples["line"][0] == 3
    assert accounted(result)


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
@pytest.mark.parametrize("gz", [False, True])
def test_line_ends_gzip_and_bom(tmp_path, newline, gz):
    text = "\ufeff" + "\n".join([HEADER, *mpu_rows(20)]) + "\n"
    result = ingest(write(tmp_path, "b.log.gz" if gz else "b.log", text, newline=newline, gz=gz), MPU)
    assert result.samples.height == 20 and accounted(result)


def test_a_crlf_log_reads_as_its_lf_copy_rejects_and_their_texts_included(tmp_path):
    """A Windows log keeps its bytes (polars reads CRLF as it is): every sample, reject, reject text and
    count is that of the same log with LF line ends."""
    rows = mpu_rows(40)
    rows[5], rows[9], rows[12], rows[20] = "FIFO overflow! \x13", "", "# debug", rows[20] + ",7"
    rows[30] = rows[30].rsplit(",", 2)[0]
    text = "\n".join([HEADER, *rows]) + "\n"
    lf = ingest(write(tmp_path, "lf.log", text), MPU)
    crlf = ingest(write(tmp_path, "crlf.log", text, newline="\r\n"), MPU)
    assert crlf.samples.equals(lf.samples) and crlf.rejects == lf.rejects
    assert [r[0] for r in lf.rejects] == [7, 14, 22, 32] and "FIFO overflow! \\x13" in lf.rejects[0][2]
    assert {k: crlf.meta[k] for k in ("n_lines", "n_recognised", "n_samples", "n_rejects")} == {
        k: lf.meta[k] for k in ("n_lines", "n_recognised", "n_samples", "n_rejects")
    }


def test_i2cdevlib_dialect_uses_config_rate(tmp_path):
    banner = ["Initializing I2C devices...", "Testing device connections...", "MPU6050 connection successful"]
    rows = [f"a/g:\t{i}\t-4\t16384\t0\t1\t-131" for i in range(30)]
    result = ingest(write(tmp_path, "c.log", "\n".join(banner + rows) + "\n"), {**MPU, "rate_hz": 100})
    assert result.meta["dialect"] == "i2cdevlib"
    assert result.samples.height == 30 and result.samples["t"][2] == pytest.approx(0.02)
    assert result.meta["n_recognised"] == 3 and accounted(result)


def test_numbers_dialect_with_millis_timestamp(tmp_path):
    rows = [f"{1000 + 10 * i} {i} 0 16384 0 0 0" for i in range(25)]
    result = ingest(write(tmp_path, "d.log", "\n".join(rows) + "\n"), MPU)
    assert result.meta["dialect"] == "numbers"
    assert result.samples["t"][-1] == pytest.approx(0.24)


def test_values_already_in_g(tmp_path):
    rows = [f"{10 * i},0.001,-0.002,1.0,0.5,0.0,-0.5" for i in range(20)]
    result = ingest(write(tmp_path, "e.log", "\n".join(rows) + "\n"), {**MPU, "accel_unit": "g", "gyro_unit": "deg/s"})
    assert result.samples["az"][0] == pytest.approx(STANDARD_GRAVITY)
    assert result.samples["gx"][0] == pytest.approx(np.radians(0.5))


def test_faults_are_rejected_with_reasons_and_nothing_lost(tmp_path):
    rows = mpu_rows(40)
    faults = ["FIFO overflow!", "# ERROR: I2C retry", rows[9], rows[10][:8]]
    lines = ["# fw=1.0", HEADER, *rows[:10], *faults, *rows[10:20], "abc,def", HEADER, *rows[20:]]
    path = write(tmp_path, "f.log", "\n".join(lines) + "\n")
    raw = path.read_bytes().replace(b"abc,def", b"\x00\xff\x13garbage")
    path.write_bytes(raw)
    result = ingest(path, MPU)
    reasons = {r[1] for r in result.rejects}
    assert "duplicate of the previous line" in reasons
    assert any("fields, expected 10" in r for r in reasons)
    assert "comment or debug message inside data" in reasons
    assert "header repeated mid-file (device reset?)" in reasons
    assert any("undecodable" in r for r in reasons)
    assert result.samples.height == 40
    assert accounted(result)


@pytest.mark.parametrize(("bits", "unit"), [(16, "ms"), (32, "us"), (8, "ms")])
def test_counter_wraparound_is_unwrapped(tmp_path, bits, unit):
    step = 5 if bits == 8 else 10
    counts = [
        (250 - 5 * step + i * step) % (2**bits) if bits == 8 else (2**bits - 50 + i * step) % (2**bits)
        for i in range(20)
    ]
    rows = [f"{c} 0 0 16384 0 0 0" for c in counts]
    result = ingest(write(tmp_path, "w.log", "\n".join(rows) + "\n"), {**MPU, "time_unit": unit})
    t = result.samples["t"].to_numpy()
    assert np.allclose(np.diff(t), step * (1e-3 if unit == "ms" else 1e-6))
    assert result.meta["discontinuities"]["wraps"][0]["bits"] == bits


def test_time_going_backwards_and_repeated_are_rejected(tmp_path):
    rows = [f"{t} {i} 0 16384 0 0 0" for i, t in enumerate((0, 10, 20, 15, 30, 30, 40))]
    result = ingest(write(tmp_path, "n.log", "\n".join(rows) + "\n"), MPU)
    assert [r[1] for r in result.rejects] == ["time went backwards", "repeated timestamp"]
    assert result.samples["t"].to_list() == pytest.approx([0, 0.01, 0.02, 0.03, 0.04])


def test_reset_restarts_clock_and_is_recorded(tmp_path):
    lines = [HEADER, *mpu_rows(10, 0), HEADER, *mpu_rows(10, 0)]
    result = ingest(write(tmp_path, "r.log", "\n".join(lines) + "\n"), MPU)
    assert result.samples.height == 20
    assert np.all(np.diff(result.samples["t"].to_numpy()) > 0)
    assert result.meta["discontinuities"]["resets"] == [{"line": 13}]


def test_a_reset_is_known_by_its_verdict_not_by_the_wording_of_its_reason(tmp_path, monkeypatch):
    monkeypatch.setattr("allanflow.ingest.lines.HEADER_REPEAT", "the header again: the device restarted")
    lines = [HEADER, *mpu_rows(10, 0), HEADER, *mpu_rows(10, 0), "# header repeated mid-file (device reset?)"]
    result = ingest(write(tmp_path, "r.log", "\n".join(lines) + "\n"), MPU)
    assert result.meta["discontinuities"]["resets"] == [{"line": 13}]
    assert [r[1] for r in result.rejects][0] == "the header again: the device restarted"
    assert np.all(np.diff(result.samples["t"].to_numpy()) > 0)


BEE_ZH = """设备型号: A302EX
节点编号: 7
采样频率: 100 Hz
通道: X轴,Y轴,Z轴
单位: mg
开始时间: 2024-03-18 09:00:00
时间(s),X轴加速度,Y轴加速度,Z轴加速度
"""
BEE_EN = """Device: A302EX
Sampling Rate: 100 Hz
Unit: m/s^2
Time(s),X-axis,Y-axis,Z-axis
"""


@pytest.mark.parametrize("encoding", ["utf-8", "gb18030", "gbk"])
def test_beedata_chinese_header_in_any_encoding(tmp_path, encoding):
    rows = [f"{i * 0.01:.2f},1.0,-2.0,1000.0" for i in range(30)]
    result = ingest(
        write(tmp_path, "z.txt", BEE_ZH + "\n".join(rows) + "\n", encoding=encoding, newline="\r\n"),
        {"format": "beedata"},
    )
    assert result.meta["accel_unit_in"] == "mg" and result.meta["rate_hz_header"] == 100
    assert result.samples["az"][0] == pytest.approx(STANDARD_GRAVITY)
    assert result.meta["n_recognised"] == 7 and accounted(result)


def test_the_pieces_after_the_first_are_read_in_the_encoding_found_in_it(tmp_path, monkeypatch):
    monkeypatch.setattr("allanflow.ingest.lines.CHUNK_BYTES", 1000)  # pieces of about 40 lines
    rows = [f"{i * 0.01:.2f},1.0,-2.0,1000.0" for i in range(300)]
    rows[250] = "传感器错误"  # a message of the logger's, in the file's encoding, pieces after the first
    path = write(tmp_path, "z.txt", BEE_ZH + "\n".join(rows) + "\n", encoding="gbk", newline="\r\n")
    result = ingest(path, {"format": "beedata"})
    assert [(text, reason.startswith("undecodable")) for _, reason, text in result.rejects] == [("传感器错误", False)]
    assert result.meta["n_samples"] == 299 and accounted(result)


def test_beedata_english_header_in_si(tmp_path):
    rows = [f"{i * 0.01:.2f},0.01,-0.02,9.80" for i in range(30)]
    result = ingest(
        write(tmp_path, "en.txt", BEE_EN + "\n".join(rows) + "\n", encoding="utf-8-sig"), {"format": "beedata"}
    )
    assert result.samples["az"][0] == pytest.approx(9.80)


def test_beedata_unit_inferred_from_gravity_with_warning(tmp_path):
    text = (
        "Device: A302EX\nTime(s),X-axis,Y-axis,Z-axis\n"
        + "\n".join(f"{i * 0.01:.2f},0.001,0.0,0.999" for i in range(30))
        + "\n"
    )
    result = ingest(write(tmp_path, "u.txt", text), {"format": "beedata"})
    assert result.meta["accel_unit_in"] == "g"
    assert "inferred g" in result.meta["warnings"][0]


def test_generic_csv_with_column_mapping_and_rate(tmp_path):
    text = "ax;ay;az\n" + "\n".join("0.1;0.2;9.8" for _ in range(10)) + "\n"
    sensor = {"format": "csv", "columns": {"ax": "ax", "ay": "ay", "az": "az"}, "rate_hz": 50}
    result = ingest(write(tmp_path, "g.csv", text), sensor)
    assert result.samples["t"][-1] == pytest.approx(9 / 50)
    # without a timestamp identical lines are legitimate (a quantized sensor at rest)
    assert result.samples.height == 10 and not result.rejects


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"", "empty"), (b"\x00\x01\x02" * 500, "binary"), (b"hello\nworld\n", "no MPU6050 data")],
)
def test_unreadable_files_give_one_line_error(tmp_path, content, message):
    path = tmp_path / "bad.log"
    path.write_bytes(content)
    with pytest.raises(IngestError, match=message) as err:
        ingest(path, MPU)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_wrong_format_for_sensor(tmp_path):
    path = write(tmp_path, "x.txt", BEE_EN + "0.00,1,2,3\n")
    with pytest.raises(IngestError, match="is this the sensor's format"):
        ingest(path, MPU)


line_text = st.one_of(
    st.sampled_from(mpu_rows(5)),
    st.text(alphabet=st.characters(min_codepoint=0, max_codepoint=0x2FF), max_size=40),
    st.sampled_from(["", "# note", HEADER, "FIFO overflow!", "1,2,3"]),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.lists(line_text, min_size=0, max_size=60), newline=st.sampled_from(["\n", "\r\n", "\r"]))
def test_every_line_is_accounted_for(tmp_path, body, newline):
    text = newline.join([HEADER, *mpu_rows(3), *body])
    path = tmp_path / "prop.log"
    path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
    try:
        result = ingest(path, MPU)
    except IngestError as err:
        assert "\n" not in str(err)
        return
    assert accounted(result)


noise_line = st.one_of(
    st.text(alphabet=st.characters(min_codepoint=0, max_codepoint=0x2FF), max_size=40),
    st.sampled_from(["", "# note", HEADER, "FIFO overflow!", "1,2,3", "again"]),
)


@settings(max_examples=100, deadline=None)
@given(
    body=st.lists(st.one_of(st.just("row"), noise_line), max_size=80),
    chunk_bytes=st.integers(1, 400),
    newline=st.sampled_from(["\n", "\r\n", "\r"]),
)
def test_chunked_reading_gives_the_same_table(tmp_path_factory, body, chunk_bytes, newline, monkeypatch_module):
    rows, k = [], 3
    for item in body:  # increasing time, so the nominal step is the same in every chunking
        if item == "row":
            rows.append(mpu_rows(1, start_ms=10 * k)[0])
            k += 1
        elif item == "again" and rows:
            rows.append(rows[-1])
        else:
            rows.append(item)
    path = tmp_path_factory.mktemp("chunks") / "c.log"
    path.write_bytes(newline.join([HEADER, *mpu_rows(3), *rows]).encode("utf-8", errors="surrogatepass"))
    try:
        whole = ingest(path, MPU)
    except IngestError:
        return
    with monkeypatch_module.context() as patch:
        patch.setattr("allanflow.ingest.lines.CHUNK_BYTES", chunk_bytes)
        chunked = ingest(path, MPU)
    assert chunked.samples.equals(whole.samples)
    assert chunked.rejects == whole.rejects
    for key in ("n_lines", "n_recognised", "n_samples", "n_rejects", "discontinuities"):
        assert chunked.meta[key] == whole.meta[key], key
    for key in ("rate_hz", "duration_s"):
        assert chunked.meta[key] == pytest.approx(whole.meta[key], rel=1e-12), key


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


DEMO = {
    "mpu6050_a.log.gz": MPU,
    "a302ex_a.txt.gz": {"format": "beedata"},
    "a302ex_b.txt.gz": {"format": "beedata"},
}


@pytest.fixture(scope="module")
def demo_heads(repo):
    return {name: gzip.decompress((repo / "raw" / name).read_bytes())[:20000] for name in DEMO}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    name=st.sampled_from(sorted(DEMO)),
    edits=st.lists(
        st.tuples(
            st.sampled_from(["replace", "cut", "duplicate"]), st.integers(0, 19999), st.binary(min_size=1, max_size=8)
        ),
        max_size=12,
    ),
)
def test_mutated_demo_files_never_crash(tmp_path, demo_heads, name, edits):
    data = bytearray(demo_heads[name])
    for op, pos, blob in edits:
        pos %= max(1, len(data))
        if op == "replace":
            data[pos : pos + len(blob)] = blob
        elif op == "cut":
            del data[pos : pos + 40]
        else:
            end = data.find(b"\n", pos) + 1 or len(data)
            start = data.rfind(b"\n", 0, pos) + 1
            data[end:end] = data[start:end]
    path = tmp_path / "mutated.txt"
    path.write_bytes(bytes(data))
    try:
        result = ingest(path, DEMO[name])
    except IngestError as err:
        assert "\n" not in str(err)
        return
    assert accounted(result)


@settings(max_examples=150, deadline=None)
@given(body=st.lists(line_text, min_size=0, max_size=60))
def test_fast_path_agrees_with_line_by_line(body):
    from allanflow.ingest.lines import Layout, LineStore, parse_lines, parse_table

    names = HEADER.split(",")
    roles = {
        n: (n.replace("_raw", "").replace("time_ms", "t").replace("temp", "temp_c"), 1.0)
        for n in names
        if n not in ("sample", "dt_ms")
    }
    layout = Layout(names, roles, ",", time_unit_s=1e-3, header=HEADER)
    store = LineStore("\n".join([HEADER, *mpu_rows(3), *body]).encode("utf-8", errors="surrogatepass"))
    fast, slow = parse_table(store, 1, layout), parse_lines(store, range(1, len(store)), layout)
    assert fast.lines.tolist() == slow.lines.tolist()
    assert [(r[0], r[1]) for r in fast.rejects] == [(r[0], r[1]) for r in slow.rejects]
    assert fast.recognised == slow.recognised
    assert fast.resets == slow.resets
    for q in slow.cols:
        assert np.array_equal(fast.cols[q], slow.cols[q])


def test_host_iso_timestamps_are_the_time_base_without_a_device_clock(tmp_path):
    rows = [f"2024-03-18T09:00:{i * 0.5:06.3f} -> {i},0,16384,0,0,131" for i in range(20)]
    rows.insert(7, "garbage without a stamp")
    result = ingest(write(tmp_path, "h.log", "\n".join(rows) + "\n"), MPU)
    assert result.meta["dialect"] == "numbers with host timestamps"
    assert result.meta["clock"].startswith("host timestamps")
    assert result.samples["t"].to_list() == pytest.approx([0.5 * i for i in range(20)])
    assert result.rejects == [(8, "no host timestamp at the start", "garbage without a stamp")]
    assert accounted(result)


def test_host_time_of_day_stamps_cross_midnight(tmp_path):
    stamps = ["23:59:59.000", "23:59:59.500", "00:00:00.000", "00:00:00.500"] * 1
    rows = [f"[{s}] {k} 0 16384 0 0 131" for k, s in enumerate(stamps)]
    result = ingest(write(tmp_path, "m.log", "\n".join(rows) + "\n"), MPU)
    assert result.samples["t"].to_list() == pytest.approx([0.0, 0.5, 1.0, 1.5])


def test_host_stamps_in_front_of_a_csv_header_log_keep_the_device_clock(tmp_path):
    lines = [
        f"10:00:00.000 -> {HEADER}",
        *[f"10:00:{i // 100:02d}.{i % 100:02d}0 -> {r}" for i, r in enumerate(mpu_rows(30))],
    ]
    result = ingest(write(tmp_path, "c.log", "\n".join(lines) + "\n"), MPU)
    assert result.meta["dialect"] == "csv-header with host timestamps"
    assert result.samples.height == 30 and result.meta["clock"] == "log timestamps"
    assert accounted(result)


def test_stage_streams_row_groups_with_the_metadata(tmp_path, monkeypatch):
    import pyarrow.parquet as pq
    from allanflow.files import read_table
    from allanflow.ingest.raw_logs import run

    rows = mpu_rows(400)
    rows[123] = "FIFO overflow!"
    path = write(tmp_path, "s.log", "\n".join([HEADER, *rows]) + "\n")
    whole = ingest(path, MPU)
    monkeypatch.setattr("allanflow.ingest.lines.CHUNK_BYTES", 1000)
    monkeypatch.setattr("allanflow.files.MIN_GROUP_ROWS", 10)
    meta = run(str(path), {"sensor": MPU, "session": "s"}, str(tmp_path / "s.parquet"), str(tmp_path / "r.csv"))
    table, stored = read_table(tmp_path / "s.parquet")
    assert pq.ParquetFile(tmp_path / "s.parquet").num_row_groups > 10
    assert table.equals(whole.samples)
    assert stored == json_roundtrip(meta) and stored["n_rejects"] == 1
    assert (tmp_path / "r.csv").read_text().splitlines() == [
        "line,reason,text",
        '125,"1 fields, expected 10",FIFO overflow!',
    ]
    assert not list(tmp_path.glob("*.partial"))


@pytest.mark.parametrize("chunk_bytes", [1000, None])
def test_a_failed_parquet_write_leaves_no_partial_file(tmp_path, monkeypatch, chunk_bytes):
    """A full disk under the writer: the stage fails loud, and neither output is left half written (a log
    smaller than a row group is only encoded when the stage closes its writer)."""
    import pyarrow.parquet as pq
    from allanflow.ingest.raw_logs import run

    path = write(tmp_path, "s.log", "\n".join([HEADER, *mpu_rows(400)]) + "\n")
    if chunk_bytes:
        monkeypatch.setattr("allanflow.ingest.lines.CHUNK_BYTES", chunk_bytes)
        monkeypatch.setattr("allanflow.files.MIN_GROUP_ROWS", 100)

    def full_disk(self, table, row_group_size=None):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq.ParquetWriter, "write_table", full_disk)
    with pytest.raises(OSError, match="No space left"):
        run(str(path), {"sensor": MPU, "session": "s"}, str(tmp_path / "s.parquet"), str(tmp_path / "r.csv"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.log"]


@pytest.mark.parametrize("dictionary_values", [5, 1 << 15])
def test_samples_parquet_has_a_dictionary_only_for_the_columns_whose_values_repeat(
    tmp_path, monkeypatch, dictionary_values
):
    import pyarrow.parquet as pq
    from allanflow.files import read_table
    from allanflow.ingest.raw_logs import run

    path = write(tmp_path, "s.log", "\n".join([HEADER, *mpu_rows(400)]) + "\n")  # ax: 7 values, ay: 1
    monkeypatch.setattr("allanflow.ingest.raw_logs.DICTIONARY_VALUES", dictionary_values)
    run(str(path), {"sensor": MPU, "session": "s"}, str(tmp_path / "s.parquet"), str(tmp_path / "r.csv"))
    table, _ = read_table(tmp_path / "s.parquet")
    assert table.equals(ingest(path, MPU).samples)
    group = pq.ParquetFile(tmp_path / "s.parquet").metadata.row_group(0)
    encodings = {group.column(i).path_in_schema: group.column(i).encodings for i in range(group.num_columns)}
    assert "BYTE_STREAM_SPLIT" in encodings["t"] and "DELTA_BINARY_PACKED" in encodings["line"]  # 400 values
    assert "RLE_DICTIONARY" not in encodings["t"] + encodings["line"]
    assert "RLE_DICTIONARY" in encodings["ay"]
    assert ("RLE_DICTIONARY" in encodings["ax"]) is (dictionary_values >= 7)
    assert ("BYTE_STREAM_SPLIT" in encodings["ax"]) is (dictionary_values < 7)


def test_sample_encodings_split_floats_and_delta_integers_and_leave_other_types_plain():
    from allanflow.ingest.raw_logs import sample_encodings

    frame = pl.DataFrame(
        {"t": [0.0, 0.01, 0.02], "ax": [1.0, 1.0, 1.0], "flag": [True, False, True], "line": [1, 2, 3]}
    )
    assert sample_encodings(frame) == {
        "use_dictionary": ["ax"],
        "column_encoding": {"t": "BYTE_STREAM_SPLIT", "line": "DELTA_BINARY_PACKED"},
    }


def json_roundtrip(data: dict) -> dict:
    import json

    return json.loads(json.dumps(data))


# --- hostile input: bounded memory and clear reasons -----------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    long_at=st.lists(st.integers(0, 60), max_size=4),
    long_len=st.integers(1025, 6000),
    chunk=st.integers(64, 5000),
    nul_tail=st.booleans(),
)
def test_long_lines_are_one_reject_each_whatever_the_chunking(tmp_path_factory, long_at, long_len, chunk, nul_tail):
    from allanflow.ingest import lines

    rows = mpu_rows(60)
    for k in sorted(set(long_at), reverse=True):
        rows.insert(k, "9" * long_len)
    text = "\n".join([HEADER, *rows]) + "\n"
    data = text.encode() + (b"\x00" * 3000 if nul_tail else b"")  # a NUL run without a line end
    path = tmp_path_factory.mktemp("long") / "l.log"
    path.write_bytes(data)
    limits = {"max_line_bytes": 1024}
    whole = ingest(path, MPU, limits)
    original = lines.CHUNK_BYTES
    lines.CHUNK_BYTES = chunk
    try:
        chunked = ingest(path, MPU, limits)
    finally:
        lines.CHUNK_BYTES = original
    assert chunked.rejects == whole.rejects and accounted(whole)
    too_long = [r for r in whole.rejects if r[1].startswith("line too long")]
    assert len(too_long) == len(set(long_at)) + nul_tail
    assert all(
        f"({long_len:,} bytes" in r[1] and r[2].startswith("999") for r in too_long if not r[2].startswith("\\x00")
    )
    assert whole.meta["n_lines"] == len(rows) + 1 + nul_tail  # the NUL run is one line, not thousands
    assert whole.samples.height == 60


def test_a_record_past_the_sample_cap_is_refused_with_the_figures(tmp_path):
    path = write(tmp_path, "big.log", "\n".join([HEADER, *mpu_rows(500)]) + "\n")
    with pytest.raises(IngestError, match=r"record too large: more than 100 samples .*limits.max_samples"):
        ingest(path, MPU, {"max_samples": 100})


def test_mostly_rejected_lines_stop_ingest_early(tmp_path):
    path = write(tmp_path, "junk.log", "\n".join([HEADER, *mpu_rows(20), *["x"] * 5000]) + "\n")
    with pytest.raises(IngestError, match=r"5,000 of the first .* lines rejected .*limits.max_rejects = 1,000"):
        ingest(path, MPU, {"max_rejects": 1000})


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("\n".join([HEADER, mpu_rows(1)[0]]) + "\n", "only 1 usable sample(s)"),
        (
            "\n".join([HEADER, *[f"{i},0,10,{i},1,16384,0,1,2,3" for i in range(40)]]) + "\n",
            "only 1 usable sample(s)",
        ),  # time never advances
        (BEE_EN.replace("100 Hz", "1.2.3 Hz") + "0.00,1,2,3\n0.01,1,2,3\n", "sampling rate '1.2.3 Hz' is not a rate"),
    ],
)
def test_degenerate_records_fail_with_a_clear_reason(tmp_path, text, message):
    path = write(tmp_path, "d.log", text)
    sensor = MPU if text.startswith(HEADER) else {"format": "beedata"}
    with pytest.raises(IngestError) as err:
        ingest(path, sensor)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_out_of_range_fields_are_rejected(tmp_path):
    rows = mpu_rows(30)
    rows[5] = rows[5].replace(",16384,", ",1e400,")
    result = ingest(write(tmp_path, "r.log", "\n".join([HEADER, *rows]) + "\n"), MPU)
    assert [r[1] for r in result.rejects] == ["field 'az_raw' is out of range"]
    assert np.isfinite(result.samples["az"].to_numpy()).all()


def test_an_over_long_line_is_a_reject_and_a_warning(tmp_path):
    """One line past limits.max_line_bytes can hold most of a file's bytes: it is never a silent pass."""
    session = simulate_session(PROFILES["mpu6050"], 600, 5.0, seed=1)
    write_mpu6050_log(tmp_path / "m.log", session, seed=1)
    lines = (tmp_path / "m.log").read_bytes().split(b"\n")
    (tmp_path / "x.log").write_bytes(b"\n".join([*lines[:500], b"7" * (2 << 20), *lines[500:]]))
    result = ingest(tmp_path / "x.log", {"format": "mpu6050-serial", "accel_range_g": 2})
    assert any(r[1].startswith("line too long") for r in result.rejects)
    assert any("limits.max_line_bytes" in w for w in result.meta["warnings"])


def test_decimal_accelerations_given_an_mpu6050_in_raw_counts_are_refused_at_their_line(tmp_path):
    rows = [f"{i * 0.01:.2f},0.0384,-0.0121,9.8066,0.001,0.002,0.003" for i in range(60)]
    path = write(tmp_path, "phone.csv", "t,ax,ay,az,gx,gy,gz\n" + "\n".join(rows) + "\n")
    with pytest.raises(IngestError) as err:
        ingest(path, MPU)
    assert str(err.value).startswith(f"{path}:2: acceleration 0.0384 is not a whole count")
    # the same values are read where the sensor says they are in m/s^2
    assert ingest(path, MPU | {"accel_unit": "m/s^2", "gyro_unit": "rad/s"}).samples.height == 60


def _cut_gzip(text: bytes, keep: float) -> bytes:
    """A gzip of ``text`` cut short after the share ``keep`` of its bytes, as a capture stopped mid-write
    leaves it."""
    packed = gzip.compress(text, mtime=0)
    return packed[: int(len(packed) * keep)]


@pytest.mark.parametrize("keep", [0.3, 0.77, 0.999])
def test_a_truncated_gzip_keeps_the_lines_before_its_break_and_says_so(tmp_path, keep):
    session = simulate_session(PROFILES["mpu6050"], 600, 5.0, seed=1)
    write_mpu6050_log(tmp_path / "m.log", session, seed=1, faults=False)
    text = (tmp_path / "m.log").read_bytes()
    (tmp_path / "cut.log.gz").write_bytes(_cut_gzip(text, keep))
    (tmp_path / "whole.log").write_bytes(text)
    result, whole = ingest(tmp_path / "cut.log.gz", MPU), ingest(tmp_path / "whole.log", MPU)
    n = result.samples.height
    assert 0 < n < whole.samples.height
    # every sample read is the whole log's, and the line the stream broke off in is the last reject
    assert result.samples.equals(whole.samples.head(n))
    line, reason, _ = result.rejects[-1]
    assert reason.startswith("the gzip stream breaks off here") and line == result.meta["n_lines"]
    assert [w for w in result.meta["warnings"] if f"breaks off at line {line:,}" in w]
    assert accounted(result)


def test_a_gzip_broken_in_its_header_lines_says_so_in_its_error(tmp_path):
    text = ("# logger=bench\n" * 40 + HEADER + "\n" + "\n".join(mpu_rows(100)) + "\n").encode()
    packed = gzip.compress(text, mtime=0)
    cut = next(k for k in range(12, len(packed)) if len(zlib.decompressobj(31).decompress(packed[:k])) > 300)
    (tmp_path / "cut.log.gz").write_bytes(packed[:cut])
    with pytest.raises(IngestError, match=r"no MPU6050 data found .*; the gzip stream breaks off at line \d+,"):
        ingest(tmp_path / "cut.log.gz", MPU)


def test_a_cut_short_gzip_of_several_members_keeps_the_whole_members(tmp_path):
    """The serial capture writes a gzip member a second: a file cut right after one keeps its lines."""
    first = (HEADER + "\n" + "\n".join(mpu_rows(60)) + "\n").encode()
    second = ("\n".join(mpu_rows(30, start_ms=600)) + "\n").encode()
    for extra in (b"", b"\x1f", gzip.compress(second, mtime=0)[:15]):
        (tmp_path / "m.log.gz").write_bytes(gzip.compress(first, mtime=0) + extra)
        result = ingest(tmp_path / "m.log.gz", MPU)
        assert result.samples.height == 60 and accounted(result)
        assert bool(extra) == any(r[1].startswith("the gzip stream breaks off") for r in result.rejects)


def test_a_gzip_broken_before_any_text_is_a_broken_file(tmp_path):
    (tmp_path / "cut.log.gz").write_bytes(_cut_gzip(b"sample,time_ms\n" * 1000, 0.5)[:12])
    with pytest.raises(IngestError, match="broken gzip stream"):
        ingest(tmp_path / "cut.log.gz", MPU)


@given(delays=st.lists(st.sampled_from([0.0, 0.001, 0.003]), max_size=12), workers=st.integers(1, 3))
@settings(max_examples=40, deadline=None)
def test_pieces_mapped_ahead_come_in_their_order_whichever_call_ends_first(delays, workers):
    import threading
    import time

    from allanflow.ingest.lines import mapped_ahead

    def slow_square(k: int) -> int:
        time.sleep(delays[k])  # a later call may end before an earlier one
        return k * k

    before = threading.active_count()
    with mapped_ahead(slow_square, iter(range(len(delays))), workers) as mapped:
        assert list(mapped) == [(k, k * k) for k in range(len(delays))]
    assert threading.active_count() == before


def test_a_call_mapped_ahead_that_raises_raises_in_its_place_and_stops_the_threads():
    import threading

    from allanflow.ingest.lines import mapped_ahead

    def refusing_three(k: int) -> int:
        if k == 3:
            raise IngestError("piece 3 refused")
        return k

    before, got = threading.active_count(), []
    with pytest.raises(IngestError, match="piece 3 refused"):
        with mapped_ahead(refusing_three, iter(range(100))) as mapped:
            got.extend(item for item, _ in mapped)
    assert got == [0, 1, 2] and threading.active_count() == before


def test_a_failure_of_the_items_mapped_ahead_comes_after_the_items_before_it():
    from allanflow.ingest.lines import mapped_ahead

    def pieces():
        yield from range(3)
        raise IngestError("the file breaks off here")

    got = []
    with pytest.raises(IngestError, match="breaks off"):
        with mapped_ahead(lambda k: k * k, pieces()) as mapped:
            got.extend(mapped)
    assert got == [(0, 0), (1, 1), (2, 4)]


def _gzip_broken_after(text: str, tmp_path) -> Path:
    """A gzip log whose first member holds ``text`` and whose bytes after it are no gzip member."""
    path = tmp_path / "broken.log.gz"
    path.write_bytes(gzip.compress(text.encode(), mtime=0) + b"\x1f\x8b\x08\x00" + b"\xff" * 64)
    return path


def test_a_broken_gzip_member_costs_the_rejects_of_no_piece_parsed_before_it(tmp_path, monkeypatch):
    # the pieces are parsed ahead of their assembly, on two threads: the reader's failure must come after
    # every piece it read, as it does when they are parsed one at a time
    import functools

    from allanflow.ingest import lines, raw_logs

    monkeypatch.setattr(lines, "CHUNK_BYTES", 1000)  # pieces of about 40 lines
    rows = mpu_rows(400)
    for i in range(5, 400, 10):
        rows[i] = "FIFO overflow!"
    path = _gzip_broken_after("\n".join([HEADER, *rows]) + "\n", tmp_path)
    rejected = {}
    for workers in (1, 2):
        monkeypatch.setattr(raw_logs, "mapped_ahead", functools.partial(lines.mapped_ahead, workers=workers))
        out = tmp_path / str(workers)
        settings = {"sensor": MPU, "session": "s"}
        meta = raw_logs.run(str(path), settings, str(out / "s.parquet"), str(out / "r.csv"))
        assert meta["status"] == "fail" and "broken gzip stream" in meta["reason"]
        rejected[workers] = pl.read_csv(out / "r.csv")["line"].to_list()
    # the text of the last piece, still being read when the member broke, is the only one lost
    assert rejected[2] == rejected[1] == [i + 2 for i in range(5, 400, 10)][: len(rejected[1])]
    assert len(rejected[1]) >= 36


def test_the_first_piece_is_let_go_of_once_assembled(tmp_path, monkeypatch):
    import weakref

    from allanflow.ingest import lines, raw_logs

    monkeypatch.setattr(lines, "CHUNK_BYTES", 1000)
    stores = []
    made = lines.LineStore.__init__

    def remembered(self, *args, **kwargs):
        made(self, *args, **kwargs)
        stores.append(weakref.ref(self))

    monkeypatch.setattr(lines.LineStore, "__init__", remembered)
    alive_at_the_tenth = []

    def on_samples(frame):
        if len(alive_at_the_tenth) < 10:
            alive_at_the_tenth.append(stores[0]() is not None)

    path = write(tmp_path, "m.log", "\n".join([HEADER, *mpu_rows(1000)]) + "\n")
    raw_logs.ingest_stream(path, MPU, on_samples, lambda rejects: None)
    assert alive_at_the_tenth[0] and not alive_at_the_tenth[-1]


def test_a_quoted_csv_cut_short_after_a_quote_rejects_its_last_line(tmp_path):
    # polars 2.2 panics on a lone quote at the very end of its data (docs/development/upstream-polars-csv.md)
    text = '"time","acc x","acc y","acc z"\n' + "".join(f'"{i / 50}","{0.1 * i}",0.2,"9.8"\n' for i in range(200))
    sensor = {"format": "csv", "columns": {"t": "time", "ax": "acc x", "ay": "acc y", "az": "acc z"}}
    result = ingest(write(tmp_path, "q.csv", text + '"4.0","0.5",0.2,"'), sensor)
    assert result.samples.height == 200 and [line for line, *_ in result.rejects] == [202] and accounted(result)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.lists(st.sampled_from([b"12,3", b"x", b"\n", b"\r", b"\r\n", b"\x00", b",,"]), max_size=300).map(b"".join),
    chunk_bytes=st.integers(1, 64),
    read_bytes=st.integers(1, 16),
)
def test_pieces_end_at_line_ends_and_carry_the_offsets_of_their_lf(
    tmp_path, monkeypatch, data, chunk_bytes, read_bytes
):
    from allanflow.ingest import lines

    monkeypatch.setattr(lines, "READ_BYTES", read_bytes)
    path = tmp_path / "p.log"
    path.write_bytes(data)
    with lines.read_ahead(lines.read_pieces(path, chunk_bytes=chunk_bytes)) as produced:
        pieces = list(produced)
    assert b"".join(piece for piece, _ in pieces) == data
    for (piece, lf), (after, _) in zip(pieces, pieces[1:] + [(b"", None)]):
        assert lf.tolist() == [i for i, byte in enumerate(piece) if byte == ord("\n")]
        assert piece.endswith(b"\n") or (piece.endswith(b"\r") and not after.startswith(b"\n")) or not after


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.lists(st.sampled_from([b"12,3", b"x", b"\n", b"\r", b"\r\n", b",,"]), min_size=1, max_size=300).map(
        b"".join
    ),
    keep=st.floats(0.0, 1.0),
    chunk_bytes=st.integers(1, 64),
    read_bytes=st.integers(1, 16),
)
def test_a_cut_short_gzip_reads_as_its_whole_lines_then_the_marker_of_the_line_it_broke_off_in(
    tmp_path, monkeypatch, data, keep, chunk_bytes, read_bytes
):
    from allanflow.ingest import lines

    monkeypatch.setattr(lines, "READ_BYTES", read_bytes)
    packed = gzip.compress(data, mtime=0)
    cut = packed[: max(2, int(keep * (len(packed) - 1)))]  # the gzip magic at least, never the whole file
    (tmp_path / "p.log.gz").write_bytes(cut)
    text = zlib.decompressobj(31).decompress(cut)  # what the cut file holds
    if not text:
        with pytest.raises(IngestError, match="broken gzip stream"):
            list(lines.read_pieces(tmp_path / "p.log.gz", chunk_bytes=chunk_bytes))
        return
    whole = max(text.rfind(b"\n"), text.rfind(b"\r")) + 1  # the text's whole lines (a last CR ends one)
    with lines.read_ahead(lines.read_pieces(tmp_path / "p.log.gz", chunk_bytes=chunk_bytes)) as produced:
        pieces = list(produced)
    assert b"".join(piece for piece, _ in pieces) == text[:whole] + lines.TRUNCATED + text[whole:]
    for piece, lf in pieces:
        assert lf.tolist() == [i for i, byte in enumerate(piece) if byte == ord("\n")]


@settings(max_examples=300, deadline=None)
@given(
    data=st.lists(
        st.sampled_from([b"12,3", b"x", b"\n", b"\r", b"\r\n", b"\xef\xbb\xbf", b"\xe4\xb8\xad", b""]), max_size=60
    ).map(b"".join),
    n_lookups=st.integers(0, 5),
)
def test_a_line_store_given_the_readers_lf_offsets_holds_the_lines_of_plain_splitting(data, n_lookups):
    """The offsets a piece comes with (CRLF files made LF by deleting their CRs, lone CRs by replacing
    them) give the lines, count and bulk lookups of splitting the text by hand."""
    from allanflow.ingest.lines import LineStore

    text = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    expected = text.replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n")
    expected = expected[:-1] if expected[-1] == b"" else expected
    offsets = np.asarray([i for i, byte in enumerate(data) if byte == ord("\n")], dtype=np.int64)
    for store in (LineStore(data, line_ends=offsets), LineStore(data)):
        assert len(store) == len(expected)
        assert [store.raw(i) for i in range(len(store))] == expected
        rows = np.arange(len(store))[::-1][:n_lookups]
        assert store.raws(rows) == [expected[i] for i in rows]


def _stamps(steps: list[int], start: int, bits: int) -> np.ndarray:
    """Counter stamps of a wrapping ``bits``-wide counter from ``start``, advanced by ``steps``."""
    return (start + np.concatenate([[0], np.cumsum(steps)])) % (2**bits) * 1.0


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(st.one_of(st.integers(-30, 40), st.sampled_from([0, 10, 10, 10, -200, 5000])), max_size=300),
    start=st.integers(0, 2**16),
    bits=st.sampled_from([8, 16, 32]),
    resets=st.lists(st.integers(-1, 300), max_size=4),
    split=st.integers(0, 300),
)
def test_time_base_unwrap_follows_the_one_sample_at_a_time_reference(steps, start, bits, resets, split):
    """Wraps of every counter width, steps back, repeats and resets, in two chunks whose state carries over:
    the same times, flags and widths as the reference loop (tests/reference.py), exactly."""
    import reference
    from allanflow.ingest import timebase

    counts = _stamps(steps, start, bits)
    resets = sorted({r for r in resets if r < counts.size})
    cut = min(split, counts.size)
    state, want_state = (0.0, 0.0, 0.0, False), (0.0, 0.0, 0.0, False)
    for lo, hi in ((0, cut), (cut, counts.size)):
        local = np.array([r - lo for r in resets if lo - 1 <= r < hi - 1], dtype=np.int64)
        out, flags, widths, *state = timebase.unwrap_counts(counts[lo:hi], 10.0, local, *state)
        want_out, want_flags, want_widths, *want_state = reference.unwrap_counts(
            counts[lo:hi], 10.0, local, *want_state
        )
        np.testing.assert_array_equal(out, np.array(want_out, dtype=float))
        assert flags.tolist() == want_flags and widths.tolist() == want_widths
        assert tuple(state) == tuple(want_state)


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(st.sampled_from([1, 5, 10, 10, 11]), max_size=300),
    start=st.integers(0, 2**16),
    bits=st.sampled_from([8, 16]),
    resets=st.lists(st.integers(-1, 300), max_size=3),
    started=st.booleans(),
)
def test_time_base_unwrap_of_a_chunk_that_drops_nothing_follows_the_reference(steps, start, bits, resets, started):
    """Wraps every few samples and resets, no step back: judged all at once, as the reference loop judges them."""
    import reference
    from allanflow.ingest import timebase

    counts = _stamps(steps, start, bits)
    local = np.array(sorted({r for r in resets if r < counts.size - 1}), dtype=np.int64)
    state = (3.0, float(start), 1.0, True) if started else (0.0, 0.0, 0.0, False)
    out, flags, widths, *after = timebase.unwrap_counts(counts, 10.0, local, *state)
    want_out, want_flags, want_widths, *want_after = reference.unwrap_counts(counts, 10.0, local, *state)
    np.testing.assert_array_equal(out, np.array(want_out, dtype=float))
    assert flags.tolist() == want_flags and widths.tolist() == want_widths and tuple(after) == tuple(want_after)
