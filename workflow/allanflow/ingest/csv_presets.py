"""CSV logs: the header read by a real CSV reader, and presets for the exports people actually have.

A ``format: csv`` sensor maps its columns with ``columns:`` or names a ``preset:``:

- ``phyphox``: the phyphox app's CSV export, both flavours: ``,`` with a decimal point, and ``;`` (or tab)
  with a decimal comma. Quoted header names such as ``"Time (s)"``, ``"Acceleration x (m/s^2)"``
  (also ``Linear Acceleration``) and ``"Gyroscope x (rad/s)"``; SI units, time in seconds.
- ``sensor-logger``: Android/iOS Sensor Logger's ``Accelerometer.csv`` / ``TotalAcceleration.csv``
  (header ``time,seconds_elapsed,z,y,x``): ``time`` in nanoseconds since the epoch, m/s^2.
- ``arduino``: an Arduino/ESP32 sketch that prints ``Serial.print`` lines of ``millis(),ax,ay,az,gx,gy,gz``
  (or ``ax,ay,az,gx,gy,gz`` with ``rate_hz:``); no header (a header line, banners before the data are
  tolerated); m/s^2 and rad/s unless ``accel_unit`` / ``gyro_unit`` say otherwise (e.g. g, deg/s).

Delimiter ``,`` ``;`` tab or whitespace; quoted names and values; a decimal comma (``decimal: ","``, or
found on a ``;``/tab file whose values hold commas); a units row right under the header (every field
non-numeric) is a recognised line.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

from allanflow.domain import is_accel
from allanflow.ingest.lines import NUMBER, IngestError, Layout
from allanflow.units import STANDARD_GRAVITY, accel_to_si, gyro_to_si

PHYPHOX_PATTERNS = {  # quantity -> header name (case-insensitive)
    "t": r"time \(s\)",
    **{f"a{x}": rf"(linear )?acceleration {x} \(m/s\^2\)" for x in "xyz"},
    **{f"g{x}": rf"gyroscope {x} \(rad/s\)" for x in "xyz"},
}
SENSOR_LOGGER_COLUMNS = {"t": "time", "ax": "x", "ay": "y", "az": "z"}
SENSOR_LOGGER_TIME_UNIT_S = 1e-9  # nanoseconds since the epoch
ARDUINO_FIELDS = {7: ["t", "ax", "ay", "az", "gx", "gy", "gz"], 6: ["ax", "ay", "az", "gx", "gy", "gz"]}
DECIMAL_COMMA = re.compile(r"^[+-]?\d+,\d*([eE][+-]?\d+)?$")


def delimiter_of(line: str) -> str | None:
    """The delimiter of a header or data line: the first of , ; tab found outside quotes, or None
    (whitespace)."""
    bare = re.sub(r'"[^"]*"', "", line)
    counts = {d: bare.count(d) for d in (";", "\t", ",")}
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] else None


def split_header(line: str, delimiter: str | None) -> list[str]:
    """Header names, quotes removed, by Python's CSV reader (whitespace-split without a delimiter)."""
    if delimiter is None:
        return line.split()
    return [name.strip() for name in next(csv.reader([line], delimiter=delimiter, skipinitialspace=True))]


def _mapping(names: list[str], sensor: dict, path: Path, line_no: int) -> tuple[dict[str, str], float]:
    """quantity -> column name, and the time unit in seconds, from ``columns:`` or the preset."""
    preset = sensor.get("preset")
    if "columns" in sensor:
        mapping = dict(sensor["columns"])
        unit = float(sensor.get("time_unit_s", 1.0))
    elif preset == "phyphox":
        mapping = {}
        for quantity, pattern in PHYPHOX_PATTERNS.items():
            found = [n for n in names if re.fullmatch(pattern, n, flags=re.IGNORECASE)]
            if found:
                mapping[quantity] = found[0]
        unit = 1.0
    else:  # sensor-logger
        mapping = {q: n for q, n in SENSOR_LOGGER_COLUMNS.items() if n in names}
        unit = SENSOR_LOGGER_TIME_UNIT_S
    missing = [col for col in mapping.values() if col not in names]
    if missing:
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise IngestError(
            f"{path}:{line_no}: header lacks column(s) {', '.join(missing)} named in the sensor's columns "
            f"(it has {shown})"
        )
    twice = sorted({col for col in mapping.values() if names.count(col) > 1})
    if twice:
        raise IngestError(
            f"{path}:{line_no}: header names column(s) {', '.join(twice)} more than once: which one is meant?"
        )
    if "ax" not in mapping:
        what = f"preset {preset}" if preset and "columns" not in sensor else "columns:"
        raise IngestError(f"{path}:{line_no}: header {', '.join(names)!r} has no acceleration column for {what}")
    return mapping, unit


def _is_numeric(field: str) -> bool:
    return bool(NUMBER.match(field) or DECIMAL_COMMA.match(field))


def csv_layout(lines: list[str | None], sensor: dict, path: Path, content_lines) -> tuple[Layout, int, set[int], dict]:
    """The layout of a CSV log, the index of its first data line, its recognised lines (1-based) and
    what was found (delimiter, decimal mark, units row) for the metadata."""
    gravity = float(sensor.get("gravity", STANDARD_GRAVITY))
    accel = accel_to_si(sensor.get("accel_unit", "m/s^2"), gravity)
    gyro = gyro_to_si(sensor.get("gyro_unit", "rad/s"))
    recognised: set[int] = set()
    if sensor.get("preset") == "arduino":
        return _arduino_layout(lines, sensor, path, content_lines, accel, gyro)
    for i, s in content_lines(lines, 200, recognised):
        delimiter = delimiter_of(s)
        names = split_header(s, delimiter)
        mapping, time_unit = _mapping(names, sensor, path, i + 1)
        roles = {}
        for quantity, col in mapping.items():
            if quantity == "t":
                roles[col] = ("t", time_unit)
            elif quantity == "temp":
                roles[col] = ("temp_c", 1.0)
            else:
                roles[col] = (quantity, accel if is_accel(quantity) else gyro)
        first, found = i + 1, {"delimiter": delimiter or "whitespace", "units_row": None}
        recognised.add(i + 1)
        after = _next_content(lines, first)
        if after is not None and delimiter is not None:
            fields = split_header(lines[after].strip(), delimiter)
            if len(fields) == len(names) and not any(_is_numeric(f) for f in fields if f):
                recognised |= {k + 1 for k in range(first, after + 1)}
                found["units_row"] = after + 1
                first = after + 1
        data = _next_content(lines, first)
        decimal_comma = _decimal_comma(sensor, lines[data] if data is not None else "", delimiter)
        found["decimal"] = "," if decimal_comma else "."
        origin = _integer_origin(lines[data], names, mapping, delimiter) if time_unit < 1e-6 and data else 0
        layout = Layout(
            names,
            roles,
            delimiter,
            time_unit_s=time_unit if "t" in mapping else None,
            header=s,
            quoted=True,
            decimal_comma=decimal_comma,
            time_origin=origin,
        )
        return layout, first, recognised, found
    raise IngestError(f"{path}: no header row found")


def _integer_origin(line: str, names: list[str], mapping: dict[str, str], delimiter: str | None) -> int:
    """The first data line's integer time stamp (0 when it is not an integer), for Layout.time_origin."""
    if "t" not in mapping:
        return 0
    fields = split_header(line.strip(), delimiter)
    token = fields[names.index(mapping["t"])] if len(fields) == len(names) else ""
    return int(token) if token.lstrip("+-").isdigit() else 0


def _next_content(lines: list[str | None], start: int) -> int | None:
    """Index of the first non-blank line from ``start`` on (within the lines looked at)."""
    for k in range(start, len(lines)):
        if lines[k] is not None and lines[k].strip():
            return k
    return None


def _decimal_comma(sensor: dict, line: str | None, delimiter: str | None) -> bool:
    if "decimal" in sensor:
        return sensor["decimal"] == ","
    if delimiter == "," or not line:
        return False
    return any(
        DECIMAL_COMMA.match(f.strip().strip('"')) for f in (line.split(delimiter) if delimiter else line.split())
    )


def _arduino_layout(lines, sensor: dict, path: Path, content_lines, accel: float, gyro: float):
    """Headerless ``millis(),ax,ay,az,gx,gy,gz`` (or the six values alone) printed by a sketch; a header
    or banner line before the first row of numbers is recognised."""
    recognised: set[int] = set()
    for i, s in content_lines(lines, 200, recognised):
        delimiter = delimiter_of(s)
        parts = [p for p in (s.split(delimiter) if delimiter else s.split()) if p.strip()]
        if len(parts) not in ARDUINO_FIELDS or not all(NUMBER.match(p.strip()) for p in parts):
            recognised.add(i + 1)  # the sketch's banner or header line
            continue
        fields = ARDUINO_FIELDS[len(parts)]
        time_unit = {"ms": 1e-3, "us": 1e-6, "s": 1.0}[sensor.get("time_unit", "ms")]
        roles = {f: (f, accel if is_accel(f) else gyro) for f in fields if f != "t"}
        if "t" in fields:
            roles["t"] = ("t", time_unit)
        elif not sensor.get("rate_hz"):
            raise IngestError(f"{path}:{i + 1}: six values and no millis() column: set rate_hz in the sensor config")
        layout = Layout(fields, roles, delimiter, time_unit_s=time_unit if "t" in fields else None)
        return layout, i, recognised, {"delimiter": delimiter or "whitespace", "units_row": None, "decimal": "."}
    raise IngestError(f"{path}: no line of 6 or 7 numbers (millis(),ax,ay,az,gx,gy,gz) found for preset arduino")
