"""Configuration: strict reading, validation against the JSON schema, cross-checks, defaults, and the
settings each stage is given.

Used by the Snakefile (before any rule is defined) and by the CLI; no Snakemake import here.

Each stage receives only the slice of the configuration it reads (:func:`stage_settings`), so Snakemake,
which reruns a job when its parameters change, reruns exactly the stages a change concerns. The
defaults are the schema's ``default:`` values, applied once by :func:`resolved`.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import stat
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import jsonschema
import yaml

from allanflow.errors import ConfigError

# Sensor keys only the reports read: a change to them reruns no computing stage.
DISPLAY_KEYS = ("model", "study", "datasheet")
STAGES = ("ingest", "checks", "trim", "allan", "fit", "export", "report")
# An id names a folder under results/ and appears in command lines: no leading '-' or '.', no trailing
# newline (re.fullmatch, not a schema pattern, which Python matches with re.search and '$').
ID_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
RESERVED_IDS = frozenset({"comparison", "logs", "benchmarks"})  # folders of results/ itself
MAX_CONFIG_NODES = 200_000  # values a config may expand to (a 1,000-session config holds ~10,000)
# Snakemake reads {name} in an input path as a wildcard and <name> as a path variable: a raw path with
# braces or angle brackets would name a different file than the one read, so it is refused.
PATH_FORBIDDEN = re.compile(r"[{}<>\x00-\x1f\x7f]")


def schema() -> dict:
    """The config schema shipped with the package (``allanflow/runtime/config.schema.yaml``)."""
    text = resources.files("allanflow.runtime").joinpath("config.schema.yaml").read_text(encoding="utf-8")
    return yaml.safe_load(text)


# --- strict YAML ----------------------------------------------------------------------------------


def read_yaml(path: str | Path) -> dict:
    """A config file read strictly: a duplicate key, a recursive alias or an alias expansion past
    MAX_CONFIG_NODES values is a ConfigError naming the file (and line), before anything walks it."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such file; run in a project's folder, or start one with `allanflow init DIR`")
    try:
        text = path.read_text(encoding="utf-8")
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as err:  # a syntax error: name its line, as YAML found it
        mark = err.problem_mark or err.context_mark
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        what = " ".join(part for part in (err.context, err.problem) if part) or type(err).__name__
        raise ConfigError(f"{where}: cannot read the config ({what})") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"{path}: cannot read the config ({first})") from None
    except RecursionError:
        raise ConfigError(f"{path}: cannot read the config (nested too deeply for a config)") from None
    if node is None:
        raise ConfigError(f"{path}: the config is empty")
    _check_nodes(node, path)
    try:
        config = yaml.load(text, Loader=yaml.SafeLoader)  # noqa: S506 - SafeLoader
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: cannot read the config ({str(err).splitlines()[0]})") from None
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: the config must be a mapping with sensors: and sessions:")
    return config


def _check_nodes(root: yaml.Node, path: Path) -> None:
    """Duplicate keys and the expanded size, over the composed node graph (aliases are shared nodes,
    so each is sized once and the walk stays linear in the file)."""
    sizes: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    open_nodes: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        children = _children(node)
        if done:
            open_nodes.discard(key)
            sizes[key] = 1 + sum(sizes[id(c)] for c in children)
            if sizes[key] > MAX_CONFIG_NODES:
                raise ConfigError(
                    f"{path}: the config expands to more than {MAX_CONFIG_NODES:,} values (YAML aliases?)"
                )
            continue
        if key in sizes:
            continue
        if key in open_nodes:
            raise ConfigError(f"{path}:{node.start_mark.line + 1}: recursive YAML alias")
        if isinstance(node, yaml.MappingNode):
            _check_duplicates(node, path)
        open_nodes.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in sizes)


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_duplicates(node: yaml.MappingNode, path: Path) -> None:
    seen: set[str] = set()
    for key, _value in node.value:
        if isinstance(key, yaml.ScalarNode):
            if key.value in seen:
                raise ConfigError(f"{path}:{key.start_mark.line + 1}: duplicate key {key.value!r}")
            seen.add(key.value)


# --- validation -----------------------------------------------------------------------------------


def _key_path(error: jsonschema.ValidationError) -> str:
    return ".".join(str(p) for p in error.absolute_path) or "(top level)"


def _one_line(error: jsonschema.ValidationError) -> str:
    if error.validator == "additionalProperties":
        known = error.schema.get("properties", {})
        extra = sorted(set(error.instance) - set(known))
        close = [m for k in extra for m in difflib.get_close_matches(str(k), known, n=1, cutoff=0.75)]
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        return f"config: unknown key {', '.join(map(repr, extra))} under {_key_path(error)}{hint}"
    if error.validator == "required":
        return f"config: {_key_path(error)}: {error.message}"
    if "propertyNames" in error.schema_path:
        return f"config: {_key_path(error)}: unknown name {str(error.instance)[:80]!r}"
    if error.validator == "maxLength":
        return f"config: {_key_path(error)}: longer than {error.validator_value:,} characters"
    if error.validator in RANGE_KEYWORDS:
        return f"config: {_key_path(error)}: {error.instance!r} is out of range, expected {_range(error.schema)}"
    ranged = [e for e in error.context or () if e.validator in RANGE_KEYWORDS]
    if error.validator in ("oneOf", "anyOf") and ranged:  # a number or a word: say the number's range
        words = [repr(w) for option in error.validator_value for w in option.get("enum", [option.get("const")]) if w]
        expected = " or ".join([_range(ranged[0].schema), *words])
        return f"config: {_key_path(error)}: {error.instance!r} is out of range, expected {expected}"
    if error.validator in ("oneOf", "anyOf"):  # none of the alternatives: name them
        expected = " or ".join(_expected(option) for option in error.validator_value)
        return f"config: {_key_path(error)}: {_yaml_text(error.instance)} is not valid, expected {expected}"
    if error.validator == "type" and _numeric_text(error.instance):
        return (
            f"config: {_key_path(error)}: {error.instance!r} is text to YAML, which reads an exponent as a "
            f"number only with a decimal point and a signed exponent (write {_yaml_float(error.instance)})"
        )
    message = " ".join(error.message.split())
    return f"config: {_key_path(error)}: {message[:200]}"


RANGE_KEYWORDS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
TYPE_NAMES = {"string": "a text", "array": "a list", "object": "a mapping", "boolean": "true or false"}


def _expected(option: dict) -> str:
    """What one alternative of a oneOf/anyOf accepts, in words: "one of 'octave', 'decade', 'all'",
    "an integer in [1, 100]", "'auto'"."""
    if "enum" in option:
        return "one of " + ", ".join(map(repr, option["enum"]))
    if "const" in option:
        return repr(option["const"])
    if option.get("type") in ("number", "integer"):
        return _range(option)
    return TYPE_NAMES.get(option.get("type"), "another form")


def _yaml_text(value) -> str:
    """A config value as YAML writes it (true, null, 3), shortened; other values as Python shows them."""
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "null"}[value]
    return repr(value)[:80]


def _range(node: dict) -> str:
    """A schema node's bounds as an interval: 'a number in [0, 1]', 'a number in (1, inf)'."""
    low = node.get("exclusiveMinimum", node.get("minimum", "-inf"))
    high = node.get("exclusiveMaximum", node.get("maximum", "inf"))
    left = "(" if "exclusiveMinimum" in node or "minimum" not in node else "["
    right = ")" if "exclusiveMaximum" in node or "maximum" not in node else "]"
    kind = "an integer" if node.get("type") == "integer" else "a number"
    return f"{kind} in {left}{low}, {high}{right}"


def _numeric_text(value) -> bool:
    """Whether a string is a number YAML 1.1 leaves as text (1e308, 5e-3: no decimal point)."""
    if not isinstance(value, str):
        return False
    try:
        float(value)
    except ValueError:
        return False
    return value.strip().lower() not in ("nan", "inf", "-inf", "+inf", "infinity", "-infinity")


def _yaml_float(text: str) -> str:
    """The spelling of a number that YAML 1.1 reads as a float: 1e308 -> 1.0e+308."""
    mantissa, _, exponent = text.strip().lower().partition("e")
    mantissa = mantissa if "." in mantissa else f"{mantissa}.0"
    if exponent and exponent[0] not in "+-":
        exponent = f"+{exponent}"
    return f"{mantissa}e{exponent}" if exponent else mantissa


class _TooLarge(Exception):
    """The config expands to more values than MAX_CONFIG_NODES (YAML aliases): no further check."""


def _walk(value, key: tuple, budget: list[int], problems: list[ConfigError]):
    """Every (key path, value) of a config; a key that is not a string is a problem, its value not
    walked. Raises _TooLarge past the bound."""
    budget[0] -= 1
    if budget[0] < 0:
        raise _TooLarge
    yield key, value
    if isinstance(value, dict):
        for name, item in value.items():
            if not isinstance(name, str):
                where = _dotted(key) or "(top level)"
                problems.append(ConfigError(f"config: {where}: key {name!r} must be a string (quote it)", (*key, name)))
                continue
            yield from _walk(item, (*key, name), budget, problems)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _walk(item, (*key, i), budget, problems)


def _dotted(key: tuple) -> str:
    """A key path as the messages write it: sessions.m1.raw, allan.kinds[1]."""
    out = ""
    for part in key:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _shape_problems(config: dict) -> list[ConfigError]:
    """The keys that are not strings, the numbers that are not finite and the ids of a bad shape (every
    one), or the one problem of a config too large to check."""
    found: list[ConfigError] = []
    try:
        for key, value in _walk(config, (), [MAX_CONFIG_NODES], found):
            if isinstance(value, float) and not math.isfinite(value):
                found.append(ConfigError(f"config: {_dotted(key)}: {value} is not a finite number", key))
    except _TooLarge:
        return [ConfigError(f"config: expands to more than {MAX_CONFIG_NODES:,} values (YAML aliases?)")]
    for section in ("sensors", "sessions"):
        entries = config.get(section)
        if isinstance(entries, dict):
            found += _id_problems(section, entries)
    return found


def _id_problems(section: str, entries: dict) -> list[ConfigError]:
    """Each id of ``section`` that cannot name a folder of results/: its first problem."""
    found: list[ConfigError] = []
    folded: dict[str, str] = {}
    for name in entries:
        shown, key = repr(name)[:80], (section, name)
        if not isinstance(name, str):
            continue  # told by _walk
        if not ID_PATTERN.fullmatch(name):
            found.append(
                ConfigError(
                    f"config: {section}: id {shown} may only hold A-Z a-z 0-9 _ . - (at most 64, not starting "
                    f"with . or -)",
                    key,
                )
            )
        elif name.lower() in RESERVED_IDS:
            found.append(ConfigError(f"config: {section}: id {shown} is reserved (a folder of results/)", key))
        elif name.lower() in folded:
            found.append(
                ConfigError(
                    f"config: {section}: ids {folded[name.lower()]!r} and {name!r} differ only in case (one folder)",
                    key,
                )
            )
        else:
            folded[name.lower()] = name
    return found


def _check_raw(sid: str, raw: str, base_dir: Path, folder_ok: bool = False) -> None:
    """A raw path is taken literally and must name a regular file (not a directory, FIFO or device);
    a directory only where ``folder_ok`` (a ROS 2 bag is a folder)."""
    key, where = f"config: sessions.{sid}.raw", ("sessions", sid, "raw")
    if PATH_FORBIDDEN.search(raw):
        raise ConfigError(
            f"{key}: {raw!r} holds braces, angle brackets or control characters, which Snakemake would "
            f"expand; rename the file",
            where,
        )
    try:
        mode = os.stat(base_dir / raw).st_mode
    except FileNotFoundError:
        raise ConfigError(f"{key}: file not found: {raw}", where) from None
    except OSError as err:
        raise ConfigError(f"{key}: cannot read {raw} ({err.strerror})", where) from None
    if not stat.S_ISREG(mode) and not (folder_ok and stat.S_ISDIR(mode)):
        kind = "a directory" if stat.S_ISDIR(mode) else ("a FIFO" if stat.S_ISFIFO(mode) else "not a regular file")
        raise ConfigError(f"{key}: {raw} is {kind}, expected a regular file", where)


def validate(config: dict, base_dir: str | Path = ".") -> None:
    """Raise ConfigError when the config has a problem: the first one, with every other one found with
    it in its ``more`` (see :func:`problems`)."""
    found = problems(config, base_dir)
    if found:
        raise ConfigError(str(found[0]), found[0].key, more=found[1:])


def problems(config: dict, base_dir: str | Path = ".") -> list[ConfigError]:
    """The problems of the config that can be told at once, each a ConfigError naming its key.

    In three tiers, each told only when the one before has none: the shape of the ids, keys and numbers;
    the schema (its errors, shallowest first); then each session's sensor and raw file and each csv
    sensor's cross-checks. Each tier tells all of its problems.
    """
    if not isinstance(config, dict):
        return [ConfigError("config: must be a mapping with sensors: and sessions:")]
    found = _shape_problems(config)
    if found:
        return found
    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(config), key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
    if errors:
        return [ConfigError(_one_line(error), _error_key(error)) for error in errors]
    found = []
    for sid, session in config["sessions"].items():
        found += _told(_check_session, sid, session, config["sensors"], Path(base_dir))
    for sid, sensor in config["sensors"].items():
        found += _told(_check_sensor, sid, sensor)
    return found


def _told(check, *args) -> list[ConfigError]:
    """The problem ``check`` raises, as a list (empty when there is none)."""
    try:
        check(*args)
    except ConfigError as err:
        return [err]
    return []


def _check_session(sid: str, session: dict, sensors: dict, base_dir: Path) -> None:
    if session["sensor"] not in sensors:
        known = ", ".join(sorted(sensors))
        raise ConfigError(
            f"config: sessions.{sid}.sensor: unknown sensor {session['sensor'][:80]!r} (known: {known})",
            ("sessions", sid, "sensor"),
        )
    _check_raw(sid, session["raw"], base_dir, folder_ok=sensors[session["sensor"]]["format"] == "rosbag")


def _check_sensor(sid: str, sensor: dict) -> None:
    if sensor["format"] == "csv" and "columns" not in sensor and "preset" not in sensor:
        raise ConfigError(f"config: sensors.{sid}.columns: required for format csv (or a preset:)", ("sensors", sid))
    if sensor["format"] != "csv" and ("preset" in sensor or "decimal" in sensor):
        key = "preset" if "preset" in sensor else "decimal"
        raise ConfigError(f"config: sensors.{sid}.{key}: only for format csv", ("sensors", sid, key))
    csv_without_clock = sensor["format"] == "csv" and "preset" not in sensor and "t" not in sensor.get("columns", {})
    if csv_without_clock and "rate_hz" not in sensor:
        raise ConfigError(f"config: sensors.{sid}.rate_hz: required when columns has no t", ("sensors", sid))


def _error_key(error: jsonschema.ValidationError) -> tuple:
    """The key path of a schema error: the unknown key or name itself where there is one."""
    key = tuple(error.absolute_path)
    if error.validator == "additionalProperties":
        extra = sorted(set(error.instance) - set(error.schema.get("properties", {})))
        return (*key, extra[0]) if extra else key
    if "propertyNames" in error.schema_path:
        return (*key, error.instance)
    return key


def load(path: str | Path) -> dict:
    """Read (strictly), validate and resolve a config file (its paths are relative to the working
    directory); its problems are a ConfigError whose message has a line for each, naming the file and
    the line of its key (see :func:`located`)."""
    config = read_yaml(path)
    try:
        validate(config)
    except ConfigError as err:
        raise ConfigError(located(err, [path]), err.key) from None
    return resolved(config)


# --- where a problem is ---------------------------------------------------------------------------


MERGE_TAG = "tag:yaml.org,2002:merge"  # a mapping's `<<:` key


def key_line(path: str | Path, key: tuple) -> int | None:
    """The line (from 1) of ``key``, a config key path, in the YAML file ``path``; None when the file
    does not hold the whole path or cannot be read; 0 when a merge key (``<<:``) on the path may bring
    it in, so that the file's line cannot be told."""
    return _line_in(_composed(path), key)


def _composed(path: str | Path) -> yaml.Node | None:
    """The YAML file's node tree (None when it cannot be read)."""
    try:
        return yaml.compose(Path(path).read_text(encoding="utf-8"), Loader=yaml.SafeLoader)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
        return None


def _line_in(node: yaml.Node | None, key: tuple) -> int | None:
    """:func:`key_line` in a composed file."""
    line = None
    for part in key:
        if isinstance(node, yaml.MappingNode):
            if any(pair[0].tag == MERGE_TAG for pair in node.value):
                return 0
            named = [pair for pair in node.value if _is_key(pair[0], part)]
            if not named:
                return None
            line, node = named[-1][0].start_mark.line + 1, named[-1][1]
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            return None
    return line


def _is_key(node: yaml.Node, part) -> bool:
    """Whether a mapping key's node reads as the key ``part`` (``yes:`` as True, ``~:`` as None, ``1:`` as 1)."""
    if not isinstance(node, yaml.ScalarNode):
        return False
    if isinstance(part, str) and node.tag == "tag:yaml.org,2002:str":
        return node.value == part
    try:
        value = yaml.SafeLoader("").construct_object(node)
    except yaml.YAMLError:
        return False
    return type(value) is type(part) and value == part


def _sets(values: Mapping, key: tuple) -> bool:
    """Whether the mapping ``values`` (``--config``'s) sets ``key`` or a key path it lies under."""
    for part in key:
        if not isinstance(values, Mapping) or part not in values:
            return False
        values = values[part]
        if not isinstance(values, Mapping):
            return True
    return True


MAX_TOLD = 10  # a config's problems told at once; the rest are counted


def located(err: ConfigError, paths: list[str | Path], command_line: Mapping | None = None) -> str:
    """The message of ``err``, and of each problem in its ``more``, one a line, led by the file and line
    that hold its key (``config.yaml:14: sessions.m1.raw: file not found: ...``): the last of ``paths``
    that holds it, as a later config file overrides an earlier one. A message stays as it is where no
    file holds its key, where the key comes from ``command_line`` (the ``--config`` values, which
    override every file) or where a merge key makes its line unknown. The first MAX_TOLD problems are
    told, in the order of the files and of the lines in them (the messages without one last)."""
    files = [(path, _composed(path)) for path in paths]
    found = (err, *err.more)
    told = sorted((_place(problem, files, command_line) for problem in found[:MAX_TOLD]), key=lambda p: p[:2])
    lines = [text for _file, _line, text in told]
    if len(found) > MAX_TOLD:
        more = len(found) - MAX_TOLD
        lines.append(f"config: {more} more problem{'s' if more > 1 else ''} (fix these and run again)")
    return "\n".join(lines)


def _place(err: ConfigError, files: list, command_line: Mapping | None) -> tuple[int, int, str]:
    """(index of the file, line, message led by them) of a problem; past every file where no file holds
    its key."""
    message = str(err)
    nowhere = (len(files), 0, message)
    if not err.key or _sets(command_line or {}, err.key):
        return nowhere
    for index in reversed(range(len(files))):
        path, node = files[index]
        line = _line_in(node, err.key)
        if line == 0:
            return nowhere
        if line is not None:
            return index, line, f"{path}:{line}: {message.removeprefix('config: ')}"
    return nowhere


# --- defaults and settings ------------------------------------------------------------------------


def _with_defaults(value, node: dict):
    """``value`` with the schema's ``default:`` filled in wherever a key is missing (recursively)."""
    if not isinstance(value, dict) or node.get("type") != "object":
        return value
    out = dict(value)
    properties = node.get("properties", {})
    for key, sub in properties.items():
        if key not in out and "default" in sub:
            out[key] = _copy(sub["default"])
    for key, item in out.items():
        sub = properties.get(key, node.get("additionalProperties"))
        if isinstance(sub, dict):
            out[key] = _with_defaults(item, sub)
    return out


def _copy(value):
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def resolved(config: dict) -> dict:
    """A validated config with every schema default applied (done once; the stages read no defaults)."""
    return _with_defaults(config, schema())


def section_defaults(section: str) -> dict:
    """A top-level section (``qc``, ``allan``, ...) as the schema's defaults make it when the config has
    none (for code run outside the workflow: tests, notebooks)."""
    node = schema()["properties"][section]
    return _with_defaults(_copy(node.get("default", {})), node)


def session_default(key: str):
    """The schema's default of a session key (``warmup``, ``label``, ``rostopic``)."""
    return schema()["properties"]["sessions"]["additionalProperties"]["properties"][key]["default"]


def stage_settings(config: dict, session_id: str, stage: str) -> dict:
    """The slice of a resolved config that ``stage`` reads for one session (JSON-serialisable).

    ingest: the sensor's reading settings and the limits; checks: the sensor and the qc thresholds;
    trim: the warm-up and the qc thresholds with the session's own min_kept_s; allan: taus and kinds;
    fit: seed and methods; export: the sensor, the ROS topic and the inflation factors; report: the
    session's identity and labels. The session and sensor ids go to every stage (they label the
    outputs).
    """
    session = config["sessions"][session_id]
    sensor = config["sensors"][session["sensor"]]
    reading = {k: v for k, v in sensor.items() if k not in DISPLAY_KEYS}
    ids = {"session": session_id, "sensor_id": session["sensor"]}
    if stage == "ingest":
        return ids | {"sensor": reading, "limits": config["limits"]}
    if stage == "checks":
        return ids | {"sensor": reading, "qc": config["qc"]}
    if stage == "trim":
        # the whole qc section: any threshold reruns the checks, and so the trim, anyway
        return ids | {"warmup": session["warmup"], "qc": session_qc(config, session)}
    if stage == "allan":
        return ids | {"taus": config["allan"]["taus"], "kinds": config["allan"]["kinds"]}
    if stage == "fit":
        return ids | {"fit": config["fit"]}
    if stage == "export":
        return ids | {"sensor": reading, "rostopic": session["rostopic"], "export": config["export"]}
    if stage == "report":
        return ids | {
            "sensor": dict(sensor),
            "raw": session["raw"],
            "label": session["label"],
            "warmup": session["warmup"],
        }
    raise ValueError(f"stage: unknown {stage!r}, expected one of {', '.join(STAGES)}")


def session_qc(config: dict, session: dict) -> dict:
    """The qc section with the session's own overrides (``min_kept_s``) applied."""
    own = {"min_kept_s": session["min_kept_s"]} if "min_kept_s" in session else {}
    return config["qc"] | own


def session_settings(config: dict, session_id: str) -> dict:
    """Everything the stages know about one session (the union of their slices), defaults applied."""
    config = resolved(config)
    out: dict = {}
    for stage in STAGES:
        out |= stage_settings(config, session_id, stage)
    return out
