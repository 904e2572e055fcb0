"""Configuration: validation against the JSON schema, cross-checks, and per-session settings.

Used by the Snakefile (before any rule is defined) and by the CLI; no Snakemake import here.
"""

from __future__ import annotations

from pathlib import Path

import jsonschema
import yaml

from allanflow.errors import ConfigError

SCHEMA_PATH = Path(__file__).resolve().parent.parent / "schemas" / "config.schema.yaml"
DEFAULT_WARMUP = "auto"
DEFAULT_TAUS = 10


def _key_path(error: jsonschema.ValidationError) -> str:
    return ".".join(str(p) for p in error.absolute_path) or "(top level)"


def _one_line(error: jsonschema.ValidationError) -> str:
    if error.validator == "additionalProperties":
        extra = sorted(set(error.instance) - set(error.schema.get("properties", {})))
        return f"config: unknown key {', '.join(map(repr, extra))} under {_key_path(error)}"
    if error.validator == "required":
        return f"config: {_key_path(error)}: {error.message}"
    if error.validator == "pattern" or error.validator == "propertyNames":
        return f"config: {_key_path(error)}: id {error.instance!r} may only hold A-Z a-z 0-9 _ . -"
    return f"config: {_key_path(error)}: {error.message}"


def validate(config: dict, base_dir: str | Path = ".") -> None:
    """Raise ConfigError on the first problem: schema, unknown sensor, or missing raw file."""
    schema = yaml.safe_load(SCHEMA_PATH.read_text(encoding="utf-8"))
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
    if errors:
        raise ConfigError(_one_line(errors[0]))
    for sid, session in config["sessions"].items():
        if session["sensor"] not in config["sensors"]:
            known = ", ".join(sorted(config["sensors"]))
            raise ConfigError(f"config: sessions.{sid}.sensor: unknown sensor {session['sensor']!r} (known: {known})")
        raw = Path(base_dir) / session["raw"]
        if not raw.is_file():
            raise ConfigError(f"config: sessions.{sid}.raw: file not found: {session['raw']}")
    for sid, sensor in config["sensors"].items():
        if sensor["format"] == "csv" and "columns" not in sensor and "preset" not in sensor:
            raise ConfigError(f"config: sensors.{sid}.columns: required for format csv (or a preset:)")
        if sensor["format"] != "csv" and ("preset" in sensor or "decimal" in sensor):
            key = "preset" if "preset" in sensor else "decimal"
            raise ConfigError(f"config: sensors.{sid}.{key}: only for format csv")
        if (sensor["format"] == "csv" and "preset" not in sensor and "t" not in sensor.get("columns", {})
                and "rate_hz" not in sensor):  # fmt: skip
            raise ConfigError(f"config: sensors.{sid}.rate_hz: required when columns has no t")


def load(path: str | Path) -> dict:
    """Read and validate a config file (paths in it are relative to the working directory)."""
    path = Path(path)
    try:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read the config ({str(err).splitlines()[0]})") from None
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: the config must be a mapping with sensors: and sessions:")
    validate(config)
    return config


def session_settings(config: dict, session_id: str) -> dict:
    """Everything the stages need to know about one session, resolved once (JSON-serialisable)."""
    session = config["sessions"][session_id]
    sensor = config["sensors"][session["sensor"]]
    allan = config.get("allan", {}) or {}
    return {
        "session": session_id,
        "sensor_id": session["sensor"],
        "sensor": dict(sensor),
        "raw": session["raw"],
        "label": session.get("label", ""),
        "warmup": session.get("warmup", DEFAULT_WARMUP),
        "taus": allan.get("taus", DEFAULT_TAUS),
        "kinds": allan.get("kinds", []),
        "fit": config.get("fit", {}) or {},
        "qc": _qc_settings(config, session),
        "rostopic": session.get("rostopic", "/imu0"),
        "export": config.get("export", {}) or {},
    }


def _qc_settings(config: dict, session: dict) -> dict:
    """The qc section with the session's own overrides (min_kept_s) applied."""
    qc = dict(config.get("qc", {}) or {})
    if "min_kept_s" in session:
        qc["min_kept_s"] = session["min_kept_s"]
    return qc
