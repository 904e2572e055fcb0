"""Ingest: a raw log (MPU6050 serial capture, BeeData export or generic CSV) -> one SI sample table.

Every line of the file ends up in exactly one of three places: a kept sample (its 1-based line number
is in ``samples.line``), a reject (``rejects.csv``: line, reason, text), or the recognised non-data
lines (header, comments, banners, blank lines), which are counted in the metadata. So
``n_lines == n_recognised + n_samples + n_rejects`` holds for every file.

A file that cannot be read as a whole raises :class:`IngestError` with one line naming the file and
what was expected; the CLI records that as a failed session.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from allanflow.contracts import IngestFailure
from allanflow.domain import AXES, is_accel
from allanflow.ingest.lines import (
    _SPLIT_ANY,
    DUPLICATE,
    HEAD_LINES,
    HOST_STAMP,
    NUMBER,
    TOO_LONG_PREFIX,
    TRUNCATED,
    TRUNCATED_PREFIX,
    IngestError,
    Layout,
    LineStore,
    MidnightUnwrap,
    Parsed,
    Rejects,
    as_series,
    mapped_ahead,
    parse_lines,
    parse_table,
    read_ahead,
    read_pieces,
    reject_text,
)
from allanflow.ingest.timebase import BurstRetimer, TimeBase
from allanflow.stats.robust import median, weighted_median
from allanflow.units import (
    MPU6050_ACCEL_LSB_PER_G,
    MPU6050_GYRO_LSB_PER_DPS,
    STANDARD_GRAVITY,
    accel_to_si,
    gyro_to_si,
    mpu6050_temperature_c,
)

FORMATS = ("mpu6050-serial", "beedata", "csv", "rosbag")
RATE_STEPS = 1 << 16  # steps per chunk behind the timestamp rate
__all__ = ["IngestError", "Ingested", "ingest", "run"]


@dataclass
class Ingested:
    """Result of ingest: SI sample table, one reject row per bad data line, and metadata."""

    samples: pl.DataFrame
    rejects: list[tuple[int, str, str]]
    meta: dict = field(default_factory=dict)


# --- formats --------------------------------------------------------------------------------------

_TIME_NAMES = {
    "time_ms": 1e-3,
    "t_ms": 1e-3,
    "millis": 1e-3,
    "ms": 1e-3,
    "timestamp_ms": 1e-3,
    "time_us": 1e-6,
    "t_us": 1e-6,
    "micros": 1e-6,
    "us": 1e-6,
    "time_s": 1.0,
    "t_s": 1.0,
    "t": 1.0,
    "time": 1.0,
    "seconds": 1.0,
}
_AXIS_ALIASES = {
    axis: {
        axis,
        f"{axis}_raw",
        f"{axis}_g",
        f"acc_{axis[1]}" if is_accel(axis) else f"gyro_{axis[1]}",
        f"acc{axis[1]}" if is_accel(axis) else f"gyr{axis[1]}",
    }
    for axis in AXES
}
_TEMP_NAMES = {"temp_raw": "raw", "temp": "raw", "temperature": "c", "temp_c": "c"}
BANNERS = ("initializing", "testing device", "mpu6050 connection", "reading", "ready", "start")


DECIMAL_CHECK_LINES = 50  # data lines of an MPU6050 log in raw counts checked for fractional values


def _mpu_scales(sensor: dict) -> tuple[float, float, str, str]:
    gravity = float(sensor.get("gravity", STANDARD_GRAVITY))
    accel_unit = sensor.get("accel_unit", "raw")
    gyro_unit = sensor.get("gyro_unit", "raw")
    if accel_unit == "raw":
        accel = gravity / MPU6050_ACCEL_LSB_PER_G[int(sensor.get("accel_range_g", 2))]
    else:
        accel = accel_to_si(accel_unit, gravity)
    if gyro_unit == "raw":
        gyro = (math.pi / 180.0) / MPU6050_GYRO_LSB_PER_DPS[int(sensor.get("gyro_range_dps", 250))]
    else:
        gyro = gyro_to_si(gyro_unit)
    return accel, gyro, accel_unit, gyro_unit


def _is_comment(text: str) -> bool:
    return text.startswith("#") or text.startswith("//")


def _content_lines(lines: list[str | None], limit: int, recognised: set[int]):
    """(index, stripped text) of the first ``limit`` lines that are neither blank nor comments; the blank
    and comment lines are added to ``recognised`` (1-based) on the way."""
    for i, text in enumerate(lines[:limit]):
        if text is None:
            continue
        s = text.strip()
        if not s or _is_comment(s):
            recognised.add(i + 1)
            continue
        yield i, s


def _mpu_layout(lines: list[str | None], sensor: dict, path: Path) -> tuple[Layout, int, str, set[int]]:
    """Detect the MPU6050 dialect; returns the layout, index of the first data line, dialect, recognised."""
    accel, gyro, _, _ = _mpu_scales(sensor)
    recognised: set[int] = set()
    wanted = sensor.get("dialect", "auto")
    for i, s in _content_lines(lines, 2000, recognised):
        stamp = HOST_STAMP.match(s)
        if stamp is not None:  # a serial logger put the host's clock in front of every line
            layout, first, dialect, more = _mpu_layout(_strip_stamps(lines), sensor, path)
            layout.host_time = True
            return layout, first, f"{dialect} with host timestamps", recognised | more
        low = s.lower()
        if (
            wanted in ("auto", "csv-header")
            and "," in s
            and any(n in low.split(",") for n in ("ax_raw", "ax", "acc_x", "accx"))
        ):
            names = [p.strip().lower() for p in s.split(",")]
            return _layout_from_names(names, accel, gyro, ",", s), i + 1, "csv-header", recognised | {i + 1}
        if wanted in ("auto", "i2cdevlib") and low.startswith("a/g:"):
            fields = ["ax", "ay", "az", "gx", "gy", "gz"]
            roles = {a: (a, accel if is_accel(a) else gyro) for a in fields}
            return Layout(fields, roles, None, prefix="a/g:"), i, "i2cdevlib", recognised
        if wanted in ("auto", "numbers"):
            parts = [p for p in _SPLIT_ANY.split(s) if p]
            if len(parts) in (3, 4, 6, 7) and all(NUMBER.match(p) for p in parts):
                return _numbers_layout(len(parts), accel, gyro, sensor), i, "numbers", recognised
        if any(low.startswith(b) for b in BANNERS):
            recognised.add(i + 1)
            continue
        if wanted == "auto" and i > 200:
            break
    raise IngestError(
        f"{path}: no MPU6050 data found (expected a CSV header with ax.., 'a/g:' lines or rows of numbers)"
    )


def _refuse_decimal_counts(lines: list[str | None], layout: Layout, first: int, path: Path) -> None:
    """Raw counts are whole numbers: a log whose first data lines hold fractional accelerations (a CSV in
    m/s^2 given an MPU6050 sensor) is refused there, rather than read as counts and failed by the
    gravity check after the run."""
    accel = [k for k, name in enumerate(layout.fields) if layout.roles.get(name, ("",))[0] in ("ax", "ay", "az")]
    lines = _strip_stamps(lines) if layout.host_time else lines
    whole, fractional = 0, []  # lines of whole counts; (line, value) of the others
    for i in range(first, min(len(lines), first + DECIMAL_CHECK_LINES)):
        text = lines[i]
        parts = [p for p in _SPLIT_ANY.split(text.strip()[len(layout.prefix) :]) if p] if text else []
        values = [parts[k] for k in accel] if len(parts) == len(layout.fields) else []
        if not values or not all(NUMBER.match(v) for v in values):
            continue
        odd = next((v for v in values if not float(v).is_integer()), None)
        if odd is None:
            whole += 1
        else:
            fractional.append((i + 1, odd))
    if len(fractional) > whole:
        line, value = fractional[0]
        raise IngestError(
            f"{path}:{line}: acceleration {value} is not a whole count, as the raw values of an MPU6050 serial "
            "log are (accel_unit: raw): for a log in m/s^2 or g give the sensor's accel_unit, or format: csv"
        )


def _strip_stamps(lines: list[str | None]) -> list[str | None]:
    """The lines with a leading host timestamp removed (for dialect detection only)."""
    out: list[str | None] = []
    for text in lines:
        stamp = HOST_STAMP.match(text.strip()) if text is not None else None
        out.append(text.strip()[stamp.end() :] if stamp else text)
    return out


def _numbers_layout(n: int, accel: float, gyro: float, sensor: dict) -> Layout:
    with_time = n in (4, 7)
    fields = (["t"] if with_time else []) + ["ax", "ay", "az"] + (["gx", "gy", "gz"] if n >= 6 else [])
    roles = {a: (a, accel if is_accel(a) else gyro) for a in fields if a != "t"}
    time_unit = {"ms": 1e-3, "us": 1e-6, "s": 1.0}[sensor.get("time_unit", "ms")]
    if with_time:
        roles["t"] = ("t", time_unit)
    return Layout(fields, roles, None, time_unit_s=time_unit if with_time else None)


def _layout_from_names(names: list[str], accel: float, gyro: float, delimiter: str, header: str) -> Layout:
    roles: dict[str, tuple[str, float]] = {}
    time_unit = None
    temp_offset = 0.0
    for name in names:
        if name in _TIME_NAMES and time_unit is None:
            time_unit = _TIME_NAMES[name]
            roles[name] = ("t", time_unit)
            continue
        for axis, aliases in _AXIS_ALIASES.items():
            if name in aliases:
                roles[name] = (axis, accel if is_accel(axis) else gyro)
        if name in _TEMP_NAMES:
            if _TEMP_NAMES[name] == "raw":
                roles[name] = ("temp_c", 1.0 / 340.0)
                temp_offset = mpu6050_temperature_c(0.0)
            else:
                roles[name] = ("temp_c", 1.0)
    return Layout(names, roles, delimiter, temp_offset=temp_offset, time_unit_s=time_unit, header=header)


# BeeData: header keys (Chinese or English) -> meaning
_BEE_KEYS = {
    "rate": ("采样频率", "采样率", "sampling rate", "sample rate", "frequency"),
    "unit": ("单位", "unit", "units"),
    "channels": ("通道", "channels", "channel"),
    "start": ("开始时间", "start time", "start"),
    "device": ("设备型号", "device", "model"),
    "node": ("节点编号", "节点", "node id", "node"),
}
_BEE_AXIS = {
    "ax": ("x轴", "x-axis", "x", "ch1", "通道1"),
    "ay": ("y轴", "y-axis", "y", "ch2", "通道2"),
    "az": ("z轴", "z-axis", "z", "ch3", "通道3"),
}
_BEE_TIME = ("时间", "time", "t")
_KV = re.compile(r"^\s*([^:=：,]+?)\s*[:=：]\s*(.*?)\s*$")


def _bee_column(name: str) -> str | None:
    low = name.strip().lower().replace("加速度", "").replace("(s)", "").replace("（s）", "").strip()
    for axis, keys in _BEE_AXIS.items():
        if low in keys:
            return axis
    if low in _BEE_TIME:
        return "t"
    return None


def _beedata_layout(lines: list[str | None], sensor: dict, path: Path) -> tuple[Layout, int, dict, set[int]]:
    header: dict[str, str] = {}
    recognised: set[int] = set()
    for i, text in enumerate(lines[:200]):
        if text is None:
            continue
        s = text.strip()
        if not s:
            recognised.add(i + 1)
            continue
        delimiter = "," if "," in s else ("\t" if "\t" in s else None)
        names = [p for p in (s.split(delimiter) if delimiter else s.split())]
        roles = [_bee_column(n) for n in names]
        kv = _KV.match(s)
        key = kv.group(1).strip().lower() if kv else None
        meaning = next((m for m, keys in _BEE_KEYS.items() if key in keys), None)
        if meaning:
            header[meaning] = kv.group(2)
            recognised.add(i + 1)
            continue
        if sum(r in ("ax", "ay", "az") for r in roles) >= 2:
            unit = sensor.get("accel_unit") or _bee_unit(header.get("unit", ""))
            meta = {"header": header, "unit": unit, "rate_hz_header": _bee_rate(header.get("rate", ""))}
            factor = accel_to_si(unit, float(sensor.get("gravity", STANDARD_GRAVITY))) if unit else 1.0
            layout_roles = {n: (r, factor if r != "t" else 1.0) for n, r in zip(names, roles) if r is not None}
            layout = Layout(names, layout_roles, delimiter, time_unit_s=1.0 if "t" in roles else None, header=s)
            return layout, i + 1, meta, recognised | {i + 1}
        if kv:
            recognised.add(i + 1)
            continue
    raise IngestError(f"{path}: no BeeData table found (expected key: value lines, then a header with X/Y/Z columns)")


def _bee_unit(text: str) -> str | None:
    low = text.strip().lower().replace(" ", "")
    if low in ("g",):
        return "g"
    if low in ("mg", "milli-g"):
        return "mg"
    if low in ("m/s^2", "m/s2", "m/s²", "米/秒²"):
        return "m/s^2"
    return None


def _bee_rate(text: str) -> float | None:
    """The sampling rate of a BeeData header value such as '3.89 Hz' (None when it holds no number; a
    malformed one such as '1.2.3' is an IngestError naming it)."""
    match = re.search(r"[\d.]+", text)
    if match is None:
        return None
    if not NUMBER.match(match.group()) or not 0 < float(match.group()) < 1e7:
        raise IngestError(f"BeeData header: sampling rate {text.strip()[:40]!r} is not a rate in Hz")
    return float(match.group())


def _csv_layout(lines: list[str | None], sensor: dict, path: Path) -> tuple[Layout, int, set[int], dict]:
    from allanflow.ingest.csv_presets import csv_layout

    return csv_layout(lines, sensor, path, _content_lines)


# --- entry point ----------------------------------------------------------------------------------


def ingest(path: str | Path, sensor: dict, limits: dict | None = None) -> Ingested:
    """Read one raw log into SI samples, rejects and metadata, all in memory (see module docstring)."""
    frames: list[pl.DataFrame] = []
    rejects: list[tuple[int, str, str]] = []
    meta = ingest_stream(path, sensor, frames.append, lambda frame: rejects.extend(frame.rows()), limits)
    return Ingested(pl.concat(frames, rechunk=False) if frames else empty_samples(), rejects, meta)


LIMITS = {"max_line_bytes": 1 << 20, "max_samples": 90_000_000, "max_rejects": 1_000_000}  # the schema's defaults


def ingest_stream(path: str | Path, sensor: dict, on_samples, on_rejects, limits: dict | None = None) -> dict:
    """Read one raw log chunk by chunk, handing each chunk's SI samples (a DataFrame) to ``on_samples``
    and its rejects (a DataFrame of line, reason, text; ascending) to ``on_rejects``; returns the
    metadata.

    Memory is bounded by the chunk size, whatever the file holds: a line longer than
    ``limits["max_line_bytes"]`` is rejected without being held, and a record of more than
    ``max_samples`` samples (or more than ``max_rejects`` rejected lines, outnumbering the samples) is
    refused as soon as it gets there. At most four pieces are held at once: one being read (a thread of
    read_ahead), two being parsed (the threads of mapped_ahead) and the one being assembled; so are the
    parsed lines of three of them.
    """
    path = Path(path)
    limits = LIMITS | (limits or {})
    fmt = sensor.get("format")
    if fmt not in FORMATS:
        raise IngestError(f"{path}: unknown format {fmt!r}, expected one of {', '.join(FORMATS)}")
    if fmt == "rosbag":  # messages, not lines: its own reader, the same samples, rejects and metadata
        from allanflow.ingest import rosbag

        return rosbag.ingest_stream(path, sensor, on_samples, lambda rows: on_rejects(rejects_frame(rows)))
    with read_ahead(_line_stores(path, limits["max_line_bytes"])) as stores:
        store = next(stores, None)
        store = LineStore(b"") if store is None else store
        layout, first, recognised, meta = _first_layout(store, sensor, path)
        assembler = _Assembler(path, layout, sensor, meta, on_samples, on_rejects, limits)

        def parsed(piece: tuple[LineStore, int, set[int]]) -> Parsed:
            piece_store, first_data_line, _ = piece
            piece_store.encoding = meta["encoding"]  # found in the first piece, after the others were made
            return parse_table(piece_store, first_data_line, layout)

        pieces = _pieces((store, first, recognised), stores)
        del store
        with mapped_ahead(parsed, pieces) as parsed_pieces:
            for (store, first, recognised), parsed_piece in parsed_pieces:
                assembler.feed(store, parsed_piece, first, recognised)
    try:
        return assembler.finish()
    except IngestError as err:
        raise _noting_a_break(err, assembler.truncated_at) from None


def _pieces(first_piece: tuple[LineStore, int, set[int]], later: Iterator[LineStore]) -> Iterator[tuple]:
    """The first piece with its first data line and recognised lines, then every later piece (from line 0,
    none recognised); the first is let go of once it is handed out (a list in a chain would hold it)."""
    yield first_piece
    del first_piece
    for store in later:
        yield store, 0, set()


def _line_stores(path: Path, max_line_bytes: int) -> Iterator[LineStore]:
    """The file's pieces as line stores, each made where the piece is read (see read_ahead); the first
    piece loses its byte-order mark."""
    for k, (data, line_ends) in enumerate(read_pieces(path, max_line_bytes=max_line_bytes)):
        yield LineStore(data, strip_bom=k == 0, line_ends=line_ends)


def _first_layout(store: LineStore, sensor: dict, path: Path) -> tuple[Layout, int, set[int], dict]:
    """:func:`_layout` of the first piece; its error names where a gzip stream broke off within it, which
    may be why no data line was found."""
    try:
        return _layout(store, sensor, path)
    except IngestError as err:
        raise _noting_a_break(err, _break_line(store)) from None


def _break_line(store: LineStore) -> int | None:
    """The line (from 1) where a gzip stream broke off within ``store``: its last, the TRUNCATED marker."""
    last = len(store)
    return last if last and store.raw(last - 1).startswith(TRUNCATED) else None


def _noting_a_break(err: IngestError, line: int | None) -> IngestError:
    """``err``, saying where the gzip stream broke off (``line``; None: it did not)."""
    if line is None:
        return err
    return IngestError(f"{err}; the gzip stream breaks off at line {line:,}, without its end marker")


def check_layout(path: str | Path, sensor: dict) -> list[str]:
    """Raise the IngestError ingest would raise on the file's layout (a header without the configured
    columns, no data line, a binary file...), reading only the first piece, from which ingest takes the
    layout; of a bag, only its index (the sensor's topic). Returns what ingest would warn of that the
    first piece shows: a header and no data line (a recording not started, or cut before its first
    sample), a gzip stream that breaks off, and a short log (up to HEAD_LINES lines after the header)
    none of whose lines reads as a sample."""
    if sensor.get("format") == "rosbag":
        from allanflow.ingest import rosbag

        return rosbag.check_bag(path, sensor)
    pieces = read_pieces(path)
    try:
        data, line_ends = next(pieces, (b"", None))
        store = LineStore(data, line_ends=line_ends)
        layout, first, _recognised, _meta = _first_layout(store, sensor, Path(path))
        notes, last, broken = [], len(store), _break_line(store)
        if broken is not None:
            notes.append(
                f"the gzip stream breaks off at line {broken:,} without its end marker: the lines before it are read"
            )
            last -= 1  # that line is rejected
        blank = not any(store.raw(i).strip() for i in range(first, last))  # stops at the first written line
        if (blank or last - first <= HEAD_LINES) and next(pieces, None) is None:  # short enough to judge whole
            written = [i for i in range(first, last) if store.raw(i).strip()]
            parsed = parse_lines(store, written, layout)
            if not parsed.lines.size:
                notes.append(_no_sample_yet(len(written), parsed))
        return notes
    finally:
        pieces.close()


def _no_sample_yet(written: int, parsed: Parsed) -> str:
    """The note on a log of ``written`` lines after the header (not counting blank ones), none of them
    a sample (``parsed``: the classifier's verdicts on them)."""
    if not written:
        return "a header and no data line yet; its session fails unless the log grows"
    line, reason = next(iter(parsed.rejects))
    if written == 1:
        what = "the line after the header does not read as data"
    else:
        what = f"none of the {written:,} lines after the header reads as data"
    return f"{what} (line {line}: {reason}); its session fails unless the log grows"


# the first bytes of files taken for a log by mistake, and what to do instead; tested on the text as read
# (a gzip's, its line ends LF), so no signature holds a CR
FILE_SIGNATURES = (
    (b"PK\x03\x04", "a zip archive (an .xlsx or .ods spreadsheet is one): export the sheet as CSV"),
    (b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1", "an OLE2 file (an .xls spreadsheet is one): export the sheet as CSV"),
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"%PDF-", "a PDF document"),
    (b"#ROSBAG V2.0", "a ROS 1 bag: set its sensor's format to rosbag"),
    (b"\x89MCAP", "an MCAP file (ROS 2 bag storage): set its sensor's format to rosbag"),
    (b"SQLite format 3\x00", "an SQLite database (ROS 2 bag storage is one): set its sensor's format to rosbag"),
    (b"\xfd7zXZ\x00", "an xz archive: decompress it (or compress the log with gzip, which is read)"),
    (b"\x28\xb5\x2f\xfd", "a zstd archive: decompress it (or compress the log with gzip, which is read)"),
    (b"7z\xbc\xaf\x27\x1c", "a 7-Zip archive: extract the log from it"),
)


def _layout(store: LineStore, sensor: dict, path: Path) -> tuple[Layout, int, set[int], dict]:
    """The layout of the file's data lines, read from its first piece: the layout, the index of the first
    data line, the lines before it that are recognised (header, comments) and the metadata so far."""
    fmt = sensor["format"]
    data = store.data
    if not data or (len(data) < 1 << 20 and not data.strip()):
        raise IngestError(f"{path}: file is empty")
    sample = data[:100_000]
    kind = next((what for magic, what in FILE_SIGNATURES if data.startswith(magic)), None)
    if kind:
        raise IngestError(f"{path}: {kind}, not a text log ({fmt})")
    if sample.count(b"\x00") > 0.3 * len(sample):
        raise IngestError(f"{path}: binary file, expected a text log ({fmt}){_wide_text_hint(sample)}")
    encoding = store.choose_encoding(("utf-8", "gb18030") if fmt == "beedata" else ("utf-8", "latin-1"))
    head = [store.text(i) for i in range(len(store.head(2000)))]
    meta: dict = {"format": fmt, "file": str(path), "encoding": encoding}
    if fmt == "mpu6050-serial":
        layout, first, dialect, recognised = _mpu_layout(head, sensor, path)
        accel, gyro, accel_unit, gyro_unit = _mpu_scales(sensor)
        if accel_unit == "raw":
            _refuse_decimal_counts(head, layout, first, path)
        meta |= {
            "dialect": dialect,
            "accel_unit_in": accel_unit,
            "gyro_unit_in": gyro_unit,
            "accel_scale_si": accel,
            "gyro_scale_si": gyro,
        }
    elif fmt == "beedata":
        try:
            layout, first, bee, recognised = _beedata_layout(head, sensor, path)
        except IngestError as err:
            raise IngestError(str(err) if str(err).startswith(str(path)) else f"{path}: {err}") from None
        meta |= {"dialect": "beedata-table", "header": bee["header"], "accel_unit_in": bee["unit"]}
        if bee["rate_hz_header"]:
            meta["rate_hz_header"] = bee["rate_hz_header"]
    else:
        layout, first, recognised, found = _csv_layout(head, sensor, path)
        dialect = f"csv ({sensor['preset']} preset)" if sensor.get("preset") else "csv"
        meta |= {"dialect": dialect, "accel_unit_in": sensor.get("accel_unit", "m/s^2"), "csv": found}
    if _time_unit_s(layout) is None and not (sensor.get("rate_hz") or meta.get("rate_hz_header")):
        raise IngestError(f"{path}: no time column in the log and no rate_hz in the sensor config")
    return layout, first, recognised, meta


def _time_unit_s(layout: Layout) -> float | None:
    """The unit (s) of the stamps the time base is given: the device's time column's, or the host's
    seconds where the device sends no clock; None when the log has neither."""
    return 1.0 if layout.host_time and "t" not in layout.quantities else layout.time_unit_s


def _wide_text_hint(sample: bytes) -> str:
    """What a file of NUL bytes between characters is: UTF-16 or UTF-32 written without a byte-order mark
    (a file with one is read), or nothing but NULs (a file allocated and never written, as after a crash)."""
    if sample and not sample.strip(b"\0"):
        return "; it holds only NUL bytes (zeros), as a file allocated but never written does"
    for width, name in ((4, "UTF-32"), (2, "UTF-16")):
        body = sample[: len(sample) // width * width]
        units = [body[k::width] for k in range(width)]
        if body and sum(u.count(0) for u in units) >= (width - 1) * len(units[0]) * 0.9:
            return f"; it looks like {name} without a byte-order mark: convert it to UTF-8"
    return ""


REJECT_BATCH = 1 << 16  # rejects turned into text and written at a time
MIN_SAMPLES = 2  # fewer leave no sampling interval to check


def _reject_texts(store: LineStore, indices: np.ndarray) -> list[str]:
    """The lines at ``indices`` (0-based in their chunk) as rejects' texts, each distinct line made once."""
    raws = store.raws(indices)
    texts: dict[bytes, str] = {}
    for raw in raws:
        if raw not in texts:
            texts[raw] = reject_text(raw, store.decode(raw))
    return [texts[raw] for raw in raws]


class _Assembler:
    """Turns parsed chunks into SI sample frames, with the time base and the accounting carried across
    chunks; line numbers are 1-based in the file."""

    def __init__(self, path: Path, layout: Layout, sensor: dict, meta: dict, on_samples, on_rejects, limits) -> None:
        self.path, self.layout, self.meta, self.limits = path, layout, meta, limits
        self.on_samples, self.on_rejects = on_samples, on_rejects
        self.n_too_long = 0
        self.truncated_at: int | None = None  # the line where a gzip stream broke off
        self.rate_hz = sensor.get("rate_hz") or meta.get("rate_hz_header")
        self.host_time = MidnightUnwrap() if layout.host_time and "t" not in layout.quantities else None
        self.bursts = BurstRetimer()  # host stamps shared by a USB burst of lines: each line keeps its sample
        self.clock = TimeBase(_time_unit_s(layout), self.rate_hz)
        self.accel_factor: float | None = None if meta.get("accel_unit_in") is None else 1.0
        self.lines_before = 0
        self.last_line = 0  # the last data line so far (1-based, in the file)
        self.previous_line: bytes | None = None  # stripped text of the last sample of the previous chunk
        self.counts = {"n_lines": 0, "n_recognised": 0, "n_samples": 0, "n_rejects": 0, "n_data_lines": 0}
        self.first_reject: tuple[int, str] | None = None
        self.events: dict[str, list] = {"wraps": [], "resets": [], "backwards": [], "repeats": [], "spikes": []}
        self.steps: list[tuple[float, int]] = []  # (median step in s, count) per chunk
        self.t_first: float | None = None
        self.t_last: float | None = None

    def feed(self, store: LineStore, parsed: Parsed, first: int, recognised: set[int]) -> None:
        """One chunk and its lines as :func:`parse_table` read them; ``first``: index of its first data
        line, ``recognised``: its known non-data lines."""
        self._drop_duplicate_across_chunks(store, parsed)
        rejects = Rejects()
        for i in range(first):
            if i + 1 not in recognised:
                rejects.add(i + 1, "not a header, comment or data line")
        rejects.extend(parsed.rejects)
        kept = parsed.lines
        reset_after = [int(np.searchsorted(kept, r)) - 1 for r in parsed.resets]
        raw_t = parsed.cols.get("t")
        if self.host_time is not None:  # no device clock: the host's stamps are the time base
            raw_t = self.bursts(self.host_time(np.asarray(parsed.cols["host_t"], dtype=np.float64)))
        t, keep, events = self.clock.feed(raw_t, kept.size, reset_after)
        for i in events["backwards"]:
            rejects.add(int(kept[i]), "time went backwards")
        for i in events["repeats"]:
            rejects.add(int(kept[i]), "repeated timestamp")
        for i, reason in events["spikes"]:
            rejects.add(int(kept[i]), reason)
        for _, jump_s in events.get("bridged", []):
            self.meta.setdefault("warnings", []).append(
                f"line {self.last_line}: time jumps ahead by {jump_s:,.6g} s at the end of a piece of the file "
                f"and back after it: an isolated bad stamp found too late, kept as a sample and bridged as a reset"
            )
        if kept.size:
            self.last_line = int(kept[-1]) + self.lines_before
        samples = self._samples(parsed, t, kept, keep)
        lines, reasons = rejects.sorted()
        self._account(store, len(recognised) + parsed.recognised, samples, lines, reasons, kept, events)
        self._emit_rejects(store, lines, reasons)
        self.on_samples(samples)
        self.lines_before += len(store)
        self._check_limits()

    def _emit_rejects(self, store: LineStore, lines: np.ndarray, reasons: list[str]) -> None:
        """The chunk's rejects as frames of REJECT_BATCH rows, their text taken from the chunk."""
        if any(r.startswith((TOO_LONG_PREFIX, TRUNCATED_PREFIX)) for r in set(reasons)):  # the few distinct
            self.n_too_long += sum(reason.startswith(TOO_LONG_PREFIX) for reason in reasons)
            self.truncated_at = next(
                (int(n) + self.lines_before for n, r in zip(lines, reasons) if r.startswith(TRUNCATED_PREFIX)),
                self.truncated_at,
            )
        for at in range(0, lines.size, REJECT_BATCH):
            part = lines[at : at + REJECT_BATCH]
            texts = _reject_texts(store, part - 1)
            frame = pl.DataFrame(
                {"line": as_series(part + self.lines_before), "reason": reasons[at : at + REJECT_BATCH], "text": texts},
                schema=REJECT_SCHEMA,
            )
            self.on_rejects(frame)

    def _check_limits(self) -> None:
        """Refuse a record past the limits as soon as it gets there, with the figures."""
        counts, limits, path = self.counts, self.limits, self.path
        if counts["n_samples"] > limits["max_samples"]:
            raise IngestError(
                f"{path}: record too large: more than {limits['max_samples']:,} samples by line "
                f"{self.lines_before:,} (limits.max_samples; each stage holds a few columns of the record)"
            )
        if counts["n_rejects"] > limits["max_rejects"] and counts["n_rejects"] > counts["n_samples"]:
            raise IngestError(
                f"{path}: {counts['n_rejects']:,} of the first {self.lines_before:,} lines rejected against "
                f"{counts['n_samples']:,} samples (limits.max_rejects = {limits['max_rejects']:,}); is this the "
                f"sensor's format?"
            )

    def _drop_duplicate_across_chunks(self, store: LineStore, parsed) -> None:
        """The duplicate check of the table engine, for the first sample of a chunk against the last of
        the previous one (with a time column only, as there)."""
        kept = parsed.lines
        if kept.size == 0:
            return
        previous, self.previous_line = self.previous_line, store.raw(int(kept[-1]) - 1).strip()
        if previous is None or self.layout.time_unit_s is None or store.raw(int(kept[0]) - 1).strip() != previous:
            return
        parsed.rejects.add(int(kept[0]), DUPLICATE)
        parsed.lines = kept[1:]
        parsed.cols = {q: values[1:] for q, values in parsed.cols.items()}

    def _samples(self, parsed, t: np.ndarray, kept: np.ndarray, keep: np.ndarray) -> pl.DataFrame:
        """The chunk's kept samples in SI units (scaled by polars, in parallel)."""
        present = [q for q in (*AXES, "temp_c") if q in parsed.cols]
        columns = {"t": t, **{q: parsed.cols[q] for q in present}, "line": kept + self.lines_before}
        frame = pl.DataFrame({q: as_series(v) if isinstance(v, np.ndarray) else v for q, v in columns.items()})
        if not keep.all():
            frame = frame.filter(as_series(keep))
        if self.accel_factor is None and frame.height:  # unit unknown: inferred once, from the first chunk
            means = frame.select(pl.col(a).mean() for a in ("ax", "ay", "az") if a in present).row(0)
            unit, self.accel_factor = infer_accel_unit(means)
            self.meta["accel_unit_in"] = unit
            self.meta["warnings"] = [
                f"acceleration unit not stated in the header; inferred {unit} from the gravity magnitude"
            ]
        return frame.select("t", *(self._to_si(q) for q in present), "line")

    def _to_si(self, quantity: str) -> pl.Expr:
        factor = next(f for q, f in self.layout.roles.values() if q == quantity)
        if quantity in ("ax", "ay", "az") and self.accel_factor is not None:
            factor *= self.accel_factor
        offset = self.layout.temp_offset if quantity == "temp_c" else 0.0
        return (pl.col(quantity) * factor + offset).alias(quantity)

    def _account(self, store, n_recognised, samples, reject_lines, reasons, kept, events) -> None:
        counts = self.counts
        counts["n_lines"] += len(store)
        counts["n_recognised"] += n_recognised
        counts["n_samples"] += samples.height
        counts["n_rejects"] += reject_lines.size
        counts["n_data_lines"] += kept.size
        if self.first_reject is None and reject_lines.size:
            self.first_reject = (int(reject_lines[0]) + self.lines_before, reasons[0])
        line = kept + self.lines_before
        self.events["wraps"] += [{"line": int(line[i]), "bits": b} for i, b in events["wraps"]]
        self.events["resets"] += [{"line": int(line[i])} for i in events["resets"]]
        self.events["backwards"] += [int(line[i]) for i in events["backwards"]]
        self.events["repeats"] += [int(line[i]) for i in events["repeats"]]
        self.events["spikes"] += [int(line[i]) for i, _ in events["spikes"]]
        if samples.height:
            # the median step of the chunk's first RATE_STEPS steps (plenty for a rate, and cheap)
            t = samples["t"].head(RATE_STEPS + 1).to_numpy()
            steps = np.diff(t if self.t_last is None else np.concatenate([[self.t_last], t]))
            if steps.size:
                self.steps.append((median(steps), steps.size))
            self.t_first = float(t[0]) if self.t_first is None else self.t_first
            self.t_last = float(samples["t"][-1])

    def finish(self) -> dict:
        """The file's metadata; raises IngestError when the file did not read as this format."""
        counts, path = self.counts, self.path
        if self.n_too_long:  # one such line can hold most of the file's bytes: never a silent pass
            self.meta.setdefault("warnings", []).append(
                f"{self.n_too_long} line(s) longer than limits.max_line_bytes rejected unread (see rejects.csv)"
            )
        if self.truncated_at is not None:  # a capture stopped mid-write: what it wrote is kept, and said so
            self.meta.setdefault("warnings", []).append(
                f"the gzip stream breaks off at line {self.truncated_at:,} without its end marker (a truncated "
                "file, as when a capture is stopped mid-write): the lines before it were read, that line rejected"
            )
        n, n_rejects = counts["n_data_lines"], counts["n_rejects"]
        if n == 0:
            raise IngestError(f"{path}: no data line could be read ({n_rejects} rejected lines)")
        unparsed = n_rejects - sum(len(self.events[kind]) for kind in ("backwards", "repeats", "spikes"))
        if n < unparsed:
            line, reason = self.first_reject
            raise IngestError(
                f"{path}: only {n} of {n + unparsed} data lines read as {self.meta['format']} samples "
                f"(first reject, line {line}: {reason}); is this the sensor's format?"
            )
        if counts["n_samples"] < MIN_SAMPLES:
            raise IngestError(
                f"{path}: only {counts['n_samples']} usable sample(s) of {n} data lines ({n_rejects} rejected); "
                f"at least {MIN_SAMPLES} are needed"
            )
        clock = self.clock.clock if self.host_time is None else "host timestamps (serial logger)"
        if self.bursts.rate_hz:
            clock = f"host timestamps in USB bursts: every line timed from the bursts' mean rate {self.bursts.rate_hz:.6g} Hz"
            self.meta.setdefault("warnings", []).append(
                f"{self.bursts.n_retimed} lines arrived in bursts sharing host timestamps; each is a sample, "
                f"spaced by the mean rate of the bursts ({self.bursts.rate_hz:.6g} Hz)"
            )
        rate_ts = 1.0 / weighted_median(*zip(*self.steps)) if self.steps else None
        return (
            self.meta
            | {
                "clock": clock,
                "rate_hz": rate_ts if clock != "config rate_hz" else self.rate_hz,
                "rate_hz_config": self.rate_hz,
                "duration_s": (self.t_last - self.t_first) if self.t_first is not None else 0.0,
                "discontinuities": self.events,
                "channels": [q for q in (*AXES, "temp_c") if q in self.layout.quantities],
            }
            | {k: v for k, v in counts.items() if k != "n_data_lines"}
        )


def infer_accel_unit(means: tuple[float, ...]) -> tuple[str, float]:
    """Guess g, mg or m/s^2 from the static gravity magnitude (the mean of each axis, in the file's
    unit); returns the unit and its SI factor."""
    magnitude = math.sqrt(sum(float(m) ** 2 for m in means))
    candidates = {"g": STANDARD_GRAVITY, "mg": STANDARD_GRAVITY * 1e-3, "m/s^2": 1.0}
    unit = min(candidates, key=lambda u: abs(math.log(max(magnitude * candidates[u], 1e-12) / STANDARD_GRAVITY)))
    return unit, candidates[unit]


REJECT_SCHEMA = {"line": pl.Int64, "reason": pl.Utf8, "text": pl.Utf8}


def rejects_frame(rejects: list[tuple[int, str, str]]) -> pl.DataFrame:
    return pl.DataFrame(
        {"line": [r[0] for r in rejects], "reason": [r[1] for r in rejects], "text": [r[2] for r in rejects]},
        schema=REJECT_SCHEMA,
    )


# --- stage runner ---------------------------------------------------------------------------------

SAMPLE_COLUMNS = ["t", *AXES, "temp_c", "line"]


def empty_samples() -> pl.DataFrame:
    return pl.DataFrame(
        schema={"t": pl.Float64, "ax": pl.Float64, "ay": pl.Float64, "az": pl.Float64, "line": pl.Int64}
    )


# A column is dictionary-encoded where its values repeat, as a quantized sensor's do: at most half as many
# distinct values as rows, and at most DICTIONARY_VALUES. Past that the dictionary's hash table outgrows
# the processor's cache and costs the writer twice the time of a byte-stream split (float text with more
# distinct values than a quantized sensor prints; docs/performance.md), and past 131,072 float64 values
# (1 MB) it overflows the dictionary page: the writer falls back to plain pages after hashing them all.
DICTIONARY_VALUES = 1 << 15


def sample_encodings(first: pl.DataFrame) -> dict:
    """Writer options of samples.parquet, from its first row group: a dictionary for the columns whose
    values repeat, else the encodings made for values that do not (byte-stream split for floats, such as
    the times; delta for integers, the line numbers; the plain encoding for any other type)."""
    distinct = first.select(pl.all().approx_n_unique()).row(0, named=True)  # HyperLogLog: a few % off
    repeat = [name for name, n in distinct.items() if n <= min(DICTIONARY_VALUES, first.height / 2)]
    unique = {}
    for name, dtype in first.schema.items():
        if name in repeat:
            continue
        if dtype.is_float():
            unique[name] = "BYTE_STREAM_SPLIT"
        elif dtype.is_integer():
            unique[name] = "DELTA_BINARY_PACKED"
    return {"use_dictionary": repeat, "column_encoding": unique}


def run(raw: str, settings: dict, samples_out: str, rejects_out: str) -> dict:
    """Ingest one session's raw file to samples.parquet and rejects.csv, streaming both (bounded memory);
    a bad file is a failed session. Any other error removes the partial files and propagates."""
    from allanflow.files import CsvWriter, TableWriter, write_table

    samples = TableWriter(samples_out, sample_encodings)
    rejects = CsvWriter(rejects_out, REJECT_SCHEMA)
    try:
        meta = ingest_stream(raw, settings["sensor"], samples.write, rejects.write, settings.get("limits"))
        meta = {**meta, "status": "pass", "session": settings["session"]}
        samples.close(meta)
        rejects.close()
    except IngestError as err:
        samples.abort()
        rejects.close()  # the lines rejected before the file was judged unreadable stay accounted for
        meta = IngestFailure.failed(settings["session"], raw, str(err)).validated_json()
        write_table(samples_out, empty_samples(), meta)
    except BaseException:
        samples.abort()
        rejects.abort()
        raise
    return meta
