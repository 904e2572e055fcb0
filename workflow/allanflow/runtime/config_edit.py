"""Adding a session (and, when needed, its sensor) to config.yaml without editing YAML by hand.

The file is edited as a round trip with ruamel.yaml, so the user's comments, key order and quoting
stay as they were; the new entries go at the end of ``sensors:`` and ``sessions:``. The edited config
is validated exactly as the workflow validates it (:func:`allanflow.runtime.config.validate`) before anything
is written, so a wrong value gets the workflow's one-line error and leaves the file untouched; the file
is replaced atomically.
"""

from __future__ import annotations

import copy
import io
import json
import os
import re
from pathlib import Path

from allanflow.errors import ConfigError
from allanflow.runtime.config import located, validate

RAW_SUFFIXES = (".gz", ".log", ".txt", ".csv", ".tsv", ".dat", ".bag", ".mcap", ".db3")


# a sensor's reading settings that `allanflow add` / `allanflow record` take, each as the option of its name
SENSOR_KEYS = (
    "format",
    "model",
    "preset",
    "columns",
    "time_unit_s",
    "time_unit",
    "accel_unit",
    "gyro_unit",
    "rate_hz",
    "topic",
    "time_source",
    "dialect",
    "accel_range_g",
    "gyro_range_dps",
    "decimal",
    "gravity",
    "datasheet",
)
SESSION_KEYS = ("rostopic", "min_kept_s")  # beside --warmup and --label
COLUMN_QUANTITIES = ("t", "ax", "ay", "az", "gx", "gy", "gz", "temp")
DATASHEET_KINDS = ("accel", "gyro")
DATASHEET_TERMS = ("Q", "N", "B", "K", "R")
# a comma starts the next pair only before "quantity=": a column's own name may hold commas
COLUMN_SPLIT = re.compile(r",\s*(?=(?:" + "|".join(COLUMN_QUANTITIES) + r")\s*=)")
UNKNOWN_PAIR = re.compile(r",\s*([A-Za-z_]\w*)\s*=")  # ",word=" inside a name: a pair of no known quantity


def parse_columns(text: str) -> dict[str, str]:
    """``--columns``: ``t=Time (s),ax=AccX,...`` -> ``{"t": "Time (s)", "ax": "AccX", ...}``; a column's
    name may hold commas and spaces, its quantity is one of COLUMN_QUANTITIES."""
    columns: dict[str, str] = {}
    for pair in COLUMN_SPLIT.split(text.strip()):
        quantity, equals, name = pair.partition("=")
        quantity = quantity.strip()
        if not equals or quantity not in COLUMN_QUANTITIES or not name.strip():
            raise ConfigError(
                f"--columns: {pair!r} is not QUANTITY=NAME with QUANTITY one of {', '.join(COLUMN_QUANTITIES)}"
            )
        unknown = UNKNOWN_PAIR.search(name)
        if unknown:  # a mistyped quantity would otherwise end up in the previous column's name
            raise ConfigError(
                f"--columns: unknown quantity {unknown.group(1)!r} in {text.strip()!r}, expected one of "
                f"{', '.join(COLUMN_QUANTITIES)}"
            )
        if quantity in columns:
            raise ConfigError(f"--columns: {quantity} given twice")
        columns[quantity] = name.strip()
    return columns


def parse_datasheet(pairs: list[str]) -> dict[str, dict[str, float]]:
    """``--datasheet`` values, each ``KIND.TERM=VALUE`` (``accel.N=60``, ``gyro.B=4.5``), as the config's
    ``datasheet:`` mapping. The values are in the engineers' units of docs/method/units.md (µg/√Hz,
    deg/h, ...), as the reports show them beside the fit."""
    sheet: dict[str, dict[str, float]] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        kind, dot, term = key.strip().partition(".")
        if not (sep and dot) or kind not in DATASHEET_KINDS or term not in DATASHEET_TERMS:
            raise ConfigError(f"--datasheet {pair!r}: give KIND.TERM=VALUE, KIND accel or gyro, TERM one of Q N B K R")
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"--datasheet {pair!r}: {text.strip()!r} is not a number") from None
        if term in sheet.get(kind, {}):
            raise ConfigError(f"--datasheet: {kind}.{term} given twice")
        sheet.setdefault(kind, {})[term] = value
    return sheet


def new_sensor(options) -> dict | None:
    """A sensor's entry from the command line's sensor options (SENSOR_KEYS); None when none is given.
    ``--preset`` implies ``--format csv``; ``--columns`` and ``--datasheet`` are parsed by
    :func:`parse_columns` and :func:`parse_datasheet`."""
    fields = {key: getattr(options, key, None) for key in SENSOR_KEYS}
    fields = {key: value for key, value in fields.items() if value is not None}
    if not fields:
        return None
    if "columns" in fields:
        fields["columns"] = parse_columns(fields["columns"])
    if "datasheet" in fields:
        fields["datasheet"] = parse_datasheet(fields["datasheet"])
    if "preset" in fields:
        fields.setdefault("format", "csv")
    return fields


def session_options(options) -> dict:
    """The session's own keys given on the command line besides the warm-up and the label."""
    fields = {key: getattr(options, key, None) for key in SESSION_KEYS}
    return {key: value for key, value in fields.items() if value is not None}


def session_id_of(raw: str | Path) -> str:
    """The default session id: the file's name without its data suffixes (raw/mpu_3.log.gz -> mpu_3), each
    run of characters an id cannot hold as one ``_`` ("Raw Data.csv", phyphox's name, -> Raw_Data)."""
    name = Path(raw).name
    while True:
        stem, suffix = os.path.splitext(name)
        if suffix.lower() not in RAW_SUFFIXES or not stem:
            break
        name = stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).lstrip(".-")[:64] or "session"


def _yaml():
    from ruamel.yaml import YAML

    yaml = YAML(typ="rt")
    yaml.preserve_quotes = True
    yaml.width = 4096  # never re-wrap a user's long line
    yaml.indent(mapping=2, sequence=4, offset=2)
    return yaml


def _warmup(value: str | None):
    if value is None or value == "auto":
        return value
    try:
        number = float(value)
    except ValueError:
        return value  # left for the schema to reject with its own message
    return int(number) if number.is_integer() else number


def _raw_entry(raw: str | Path, base_dir: Path) -> str:
    """The raw path as the config holds it: relative to the config's folder where it lies inside it."""
    path = Path(raw)
    if path.is_absolute():
        try:
            path = path.resolve().relative_to(base_dir.resolve())
        except ValueError:
            pass
    return path.as_posix()


def add_session(
    config_path: str | Path,
    raw: str | Path,
    sensor: str,
    session: str | None = None,
    warmup: str | None = None,
    label: str | None = None,
    new_sensor: dict | None = None,
    options: dict | None = None,
    check_log: bool = True,
) -> str:
    """Add a session recorded with ``sensor`` to the config, and the sensor when the config has none of
    that name; the file is changed only when the result validates as the workflow validates it, and the
    log's first lines read as the sensor's format.

    Parameters
    ----------
    config_path
        The project's config.yaml; the raw path is relative to its folder.
    raw
        The session's log (a file, or a ROS 2 bag folder).
    sensor
        The sensor id in ``sensors:``.
    session
        The session id; default: the raw file's name without its data suffixes.
    warmup
        Seconds cut from the start, or ``auto``; default: the schema's (auto).
    label
        Free text for the reports.
    new_sensor
        The sensor's entry (format, columns, units, ...). Needed when the sensor is new; for a sensor the
        config has, every key given must agree with the config's.
    options
        More keys of the session (``rostopic``, ``min_kept_s``).
    check_log
        Read the log's first piece (16 MB) as ingest reads it (a log not written yet, empty, is not read).

    Returns
    -------
    str
        The session id.

    Raises
    ------
    ConfigError
        One line naming the file or the config key; the file is left as it was.
    """
    config_path = Path(config_path)
    base_dir = config_path.parent
    yaml = _yaml()
    from ruamel.yaml import YAMLError

    if not config_path.exists():
        raise ConfigError(
            f"{config_path}: no such file; start a project with `allanflow init DIR` and run "
            "`allanflow add` in DIR (or give --config)"
        )
    try:
        document = yaml.load(config_path.read_text(encoding="utf-8"))
    except (OSError, YAMLError) as err:
        raise ConfigError(f"{config_path}: cannot read the config ({str(err).splitlines()[0]})") from None
    if not isinstance(document, dict) or not all(_section(document, key) for key in ("sensors", "sessions")):
        raise ConfigError(f"{config_path}: the config must be a mapping with sensors: and sessions:")
    session = session or session_id_of(raw)
    if session in document["sessions"]:
        raise ConfigError(f"config: sessions.{session}: exists already (choose another --session)")
    sensors = document["sensors"]
    if sensor not in sensors:
        if not new_sensor or "format" not in new_sensor:
            known = ", ".join(sorted(sensors)) or "none"
            raise ConfigError(
                f"config: sessions.{session}.sensor: unknown sensor {sensor!r} (known: {known}); "
                "give --format to add it"
            )
        _append(sensors, sensor, new_sensor)
    else:
        _check_agrees(sensor, sensors[sensor], new_sensor or {})
    entry = {"sensor": sensor, "raw": _raw_entry(raw, base_dir)}
    if warmup is not None:
        entry["warmup"] = _warmup(warmup)
    if label is not None:
        entry["label"] = label
    _append(document["sessions"], session, entry | (options or {}))
    # checked as the workflow checks it, with the other sessions left out: their files are not this
    # command's business (a config listing sessions recorded elsewhere still takes a new one)
    plain = json.loads(json.dumps(document))  # plain types, as the workflow loads them
    try:
        validate(plain | {"sessions": {session: plain["sessions"][session]}}, base_dir)
    except ConfigError as err:
        raise ConfigError(located(err, [config_path]), err.key) from None  # its lines in the file as it is
    if check_log:
        _check_log(base_dir, plain["sessions"][session]["raw"], plain["sensors"][sensor])
    _write(config_path, yaml, document)
    return session


def _check_log(base_dir: Path, raw: str, sensor: dict) -> None:
    """The log (``raw``, as the config names it) read as ingest reads its first lines: a header without
    the columns named, or a file of another format, is refused now rather than as a failed session
    after the run; a header without data lines (a recording may be about to write them) or a gzip
    stream that breaks off is taken with a warning."""
    import logging

    from allanflow.ingest.lines import IngestError
    from allanflow.ingest.raw_logs import check_layout

    path = base_dir / raw
    if path.is_file() and path.stat().st_size == 0:  # a log about to be written
        return
    try:
        for note in check_layout(path, sensor):
            logging.getLogger("allanflow").warning("%s: %s", raw, note)
    except IngestError as err:
        message = str(err)
        if message.startswith(str(path)):
            message = raw + message[len(str(path)) :]
        raise ConfigError(f"{message}; the config is unchanged") from None
    except OSError as err:
        raise ConfigError(f"{raw}: cannot be read ({err.strerror}; the config is unchanged)") from None


def _section(document, key: str) -> bool:
    """Make ``document[key]`` a block-style mapping where it is empty (``sensors:`` with only commented
    examples under it, as `allanflow init` writes it, or ``{}``); False when it is something else."""
    from ruamel.yaml.comments import CommentedMap

    value = document.get(key)
    if value is None or (isinstance(value, dict) and not value):
        document[key] = CommentedMap()
        return True
    return isinstance(value, dict)


def _check_agrees(sensor_id: str, sensor: dict, given: dict) -> None:
    """A sensor the config has already: the options given for it must say what the config says."""
    for key, value in given.items():
        if key not in sensor or json.loads(json.dumps(sensor[key])) != value:
            held = repr(sensor[key]) if key in sensor else "not set"
            raise ConfigError(
                f"config: sensors.{sensor_id}.{key}: is {held} in the config, not {value!r} "
                "(edit config.yaml to change a sensor, or give a new --sensor id)"
            )


def _append(mapping, key: str, entry: dict) -> None:
    """Add ``key: entry`` at the end of a round-trip ``mapping``. The blank lines and comments that
    follow the mapping's last line (say, before the next top-level key) are attached by ruamel to that
    last entry; they move to the new one, so the new entry joins its section instead of following them."""
    from ruamel.yaml.comments import CommentedMap

    entry = CommentedMap(entry)
    previous = mapping[list(mapping)[-1]] if mapping else None
    mapping[key] = entry
    while isinstance(previous, CommentedMap) and previous:  # the deepest last line holds the comment
        last = list(previous)[-1]
        tokens = previous.ca.items.get(last)
        if tokens and len(tokens) > 2 and tokens[2] is not None:
            token = tokens[2]
            line_end = token.value.find("\n") + 1  # the rest of the last line stays with it
            if line_end and token.value[line_end:]:
                tail = copy.copy(token)
                tail.value, token.value = "\n" + token.value[line_end:], token.value[:line_end]
                entry.ca.items[list(entry)[-1]] = [None, None, tail, None]
            return
        previous = previous[last]


def _write(config_path: Path, yaml, document) -> None:
    buffer = io.StringIO()
    yaml.dump(document, buffer)
    text = buffer.getvalue()
    text += "" if text.endswith("\n") else "\n"  # ruamel drops the newline after a trailing comment
    partial = config_path.with_name(config_path.name + ".partial")
    partial.write_text(text, encoding="utf-8")
    partial.replace(config_path)
