"""Config: a bad config stops with one line naming the key or the path."""

from __future__ import annotations

import copy
import os
import time

import pytest
from allanflow.runtime.config import (
    ConfigError,
    load,
    located,
    read_yaml,
    resolved,
    session_settings,
    stage_settings,
    validate,
)

GOOD = {
    "sensors": {"mpu": {"format": "mpu6050-serial", "accel_range_g": 2}},
    "sessions": {"s1": {"sensor": "mpu", "raw": "raw/mpu6050_a.log.gz"}},
}


def broken(path: list, value=None, delete: bool = False) -> dict:
    cfg = copy.deepcopy(GOOD)
    node = cfg
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (broken(["sessions", "s1", "colour"], "red"), "unknown key 'colour' under sessions.s1"),
        (broken(["sessions", "s1", "lable"], "x"), "unknown key 'lable' under sessions.s1 (did you mean 'label'?)"),
        (broken(["sessions", "s1", "sensor"], "nope"), "sessions.s1.sensor: unknown sensor 'nope'"),
        (broken(["sessions", "s1", "raw"], "raw/missing.log"), "sessions.s1.raw: file not found: raw/missing.log"),
        (broken(["sensors", "mpu", "format"], delete=True), "sensors.mpu: 'format' is a required property"),
        (broken(["sensors", "mpu", "accel_range_g"], 3), "sensors.mpu.accel_range_g"),
        (broken(["sessions", "s1", "warmup"], "soon"), "sessions.s1.warmup"),
        (broken(["sessions", "bad id!"], {"sensor": "mpu", "raw": "x"}), "may only hold"),
        (broken(["sessions", ".."], {"sensor": "mpu", "raw": "x"}), "id '..' may only hold"),
        (broken(["sessions", "-h"], {"sensor": "mpu", "raw": "x"}), "id '-h' may only hold"),
        (broken(["sessions", "s2\n"], {"sensor": "mpu", "raw": "x"}), "id 's2\\n' may only hold"),
        (broken(["sessions", "comparison"], {"sensor": "mpu", "raw": "x"}), "id 'comparison' is reserved"),
        (broken(["sessions", "Logs"], {"sensor": "mpu", "raw": "x"}), "id 'Logs' is reserved"),
        (broken(["sessions", 7], {"sensor": "mpu", "raw": "x"}), "sessions: key 7 must be a string"),
        (broken(["sensors", "S1"], {"format": "beedata"}), None),
        (broken(["sessions", "s1", "warmup"], float("nan")), "sessions.s1.warmup: nan is not a finite number"),
        (broken(["sensors", "mpu", "rate_hz"], float("inf")), "sensors.mpu.rate_hz: inf is not a finite number"),
        (broken(["sensors", "mpu", "gravity"], float("-inf")), "sensors.mpu.gravity: -inf is not a finite number"),
        (broken(["sessions", "s1", "raw"], "raw"), "sessions.s1.raw: raw is a directory, expected a regular file"),
        (broken(["sessions", "s1", "raw"], "raw/{session}.log"), "sessions.s1.raw: 'raw/{session}.log' holds braces"),
        (broken(["sessions", "s1", "raw"], "raw/<resources>.log"), "holds braces, angle brackets"),
        (broken(["sessions", "s1", "label"], "x" * 200_000), "sessions.s1.label: longer than 1,000 characters"),
        (broken(["qc"], {"policy": {"gap": "fail"}}), "qc.policy: unknown name 'gap'"),
        (broken(["fit"], {"methods": ["least-squares"]}), "fit.methods.0"),
        (broken(["allan"], {"taus": "weekly"}), "allan.taus"),
        (
            broken(["allan"], {"taus": True}),
            "allan.taus: true is not valid, expected one of 'octave', 'decade', 'all' or an integer in [1, 100]",
        ),
        (
            broken(["sessions", "s1", "warmup"], {1, 2}),
            "sessions.s1.warmup: {1, 2} is not valid, expected a number in [0, 1000000000] or 'auto'",
        ),
        (broken(["sensors", "csv1"], {"format": "csv"}), "sensors.csv1.columns: required for format csv"),
    ],
)
def test_bad_config_gives_one_line_naming_the_key(repo, monkeypatch, cfg, message):
    monkeypatch.chdir(repo)
    if message is None:  # ids differing only in case would share a folder on some file systems
        cfg["sensors"]["MPU"] = cfg["sensors"]["mpu"]
        message = "ids 'mpu' and 'MPU' differ only in case"
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_good_config_and_settings(repo, monkeypatch):
    monkeypatch.chdir(repo)
    validate(GOOD)
    settings = session_settings(GOOD, "s1")
    assert settings["warmup"] == "auto" and settings["taus"] == 10 and settings["sensor"]["format"] == "mpu6050-serial"


def test_reading_a_config_outside_a_project_says_how_to_start_one(tmp_path):
    with pytest.raises(ConfigError) as err:
        read_yaml(tmp_path / "config.yaml")
    assert str(err.value) == (
        f"{tmp_path / 'config.yaml'}: no such file; run in a project's folder, or start one with `allanflow init DIR`"
    )


def test_a_fifo_is_refused_by_name(tmp_path):
    os.mkfifo(tmp_path / "pipe.log")
    cfg = broken(["sessions", "s1", "raw"], "pipe.log")
    with pytest.raises(ConfigError, match="sessions.s1.raw: pipe.log is a FIFO, expected a regular file"):
        validate(cfg, base_dir=tmp_path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "sensors: {m: {format: csv}}\nsessions:\n  a: {sensor: m, raw: x}\n  a: {sensor: m, raw: y}\n",
            "config.yaml:4: duplicate key 'a'",
        ),
        (
            "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
            + "".join(f"{n}: &{n} [{', '.join([f'*{p}'] * 10)}]\n" for p, n in zip("abcdefgh", "bcdefghi")),
            "expands to more than 200,000 values",
        ),
        ("a: &a {x: 1}\nb: &b [*a]\nc: [*a, *b, *b]\n", None),
        ("sessions: 1: 2: [\n", "cannot read the config"),
        ("sensors:\n\tm: 1\n", "config.yaml:2: cannot read the config (while scanning for the next token found"),
        ("qc: " + "[" * 5000 + "]" * 5000 + "\n", "cannot read the config (nested too deeply for a config)"),
    ],
)
def test_config_files_are_read_strictly(tmp_path, text, message):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    if message is None:
        assert read_yaml(path)["c"][0] == {"x": 1}
        return
    started = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        read_yaml(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert time.perf_counter() - started < 5  # an alias bomb is refused without being expanded


PROJECT = """\
sensors:
  mpu:
    format: mpu6050-serial
    accel_range_g: 2
sessions:
  s1:
    sensor: mpu
    raw: raw/mpu6050_a.log.gz
"""


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("gz\n", "gz\n    lable: x\n", "9: unknown key 'lable' under sessions.s1 (did you mean 'label'?)"),
        ("raw: raw/mpu6050_a.log.gz", "raw: raw/missing.log", "8: sessions.s1.raw: file not found: raw/missing.log"),
        ("sensor: mpu", "sensor: nope", "7: sessions.s1.sensor: unknown sensor 'nope'"),
        ("accel_range_g: 2", "accel_range_g: 3", "4: sensors.mpu.accel_range_g: 3 is not one of [2, 4, 8, 16]"),
        ("    format: mpu6050-serial\n", "", "2: sensors.mpu: 'format' is a required property"),
        ("  s1:", "  s 1:", "6: sessions: id 's 1' may only hold"),
        ("gz\n", "gz\nqc:\n  policy: {gap: fail}\n", "10: qc.policy: unknown name 'gap'"),
        (
            "gz\n",
            "gz\nfit:\n  methods:\n    - ieee\n    - least-squares\n",
            "12: fit.methods.1: 'least-squares' is not",
        ),
        ("gz\n", "gz\n    warmup: .nan\n", "9: sessions.s1.warmup: nan is not a finite number"),
    ],
)
def test_a_bad_config_file_names_the_line_of_the_key(repo, tmp_path, monkeypatch, old, new, message):
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    path.write_text(PROJECT.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        load(path)
    assert str(err.value).startswith(f"{path}:{message}")


def test_every_problem_of_a_tier_is_told_at_once_each_on_its_line(repo, tmp_path, monkeypatch):
    """A config is checked whole: each session's sensor and raw file and each sensor's cross-checks, in
    the file's order, each problem on a line of its own with the line of its key."""
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    text = PROJECT.replace("raw/mpu6050_a.log.gz", "raw/missing.log").replace(
        "sessions:\n", "  phone:\n    format: csv\nsessions:\n"
    )
    more = "  s2:\n    sensor: imx\n    raw: raw/mpu6050_a.log.gz\n  s3:\n    sensor: mpu\n    raw: raw/gone.log\n"
    path.write_text(text + more)
    with pytest.raises(ConfigError) as err:
        load(path)
    assert str(err.value).splitlines() == [
        f"{path}:5: sensors.phone.columns: required for format csv (or a preset:)",
        f"{path}:10: sessions.s1.raw: file not found: raw/missing.log",
        f"{path}:12: sessions.s2.sensor: unknown sensor 'imx' (known: mpu, phone)",
        f"{path}:16: sessions.s3.raw: file not found: raw/gone.log",
    ]


def test_every_bad_id_key_and_number_is_told_before_the_schema_is_asked(repo, tmp_path, monkeypatch):
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    bad = "  S1:\n    sensor: mpu\n    raw: raw/mpu6050_a.log.gz\n    warmup: .inf\n  12:\n    sensor: mpu\n"
    path.write_text(PROJECT.replace("  mpu:", "  m p u:").replace("gz\n", "gz\n    lable: x\n") + bad)
    with pytest.raises(ConfigError) as err:
        load(path)
    assert [line.removeprefix(f"{path}:") for line in str(err.value).splitlines()] == [
        "2: sensors: id 'm p u' may only hold A-Z a-z 0-9 _ . - (at most 64, not starting with . or -)",
        "10: sessions: ids 's1' and 'S1' differ only in case (one folder)",
        "13: sessions.S1.warmup: inf is not a finite number",
        "14: sessions: key 12 must be a string (quote it)",
    ]  # and not yet the schema's unknown key 'lable' (line 9) nor the unknown sensor


def test_the_schemas_problems_are_told_together_before_the_files_are_looked_for(repo, tmp_path, monkeypatch):
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    path.write_text(PROJECT.replace("raw/mpu6050_a.log.gz", "raw/missing.log") + "    lable: x\n    warmup: -5\n")
    with pytest.raises(ConfigError) as err:
        load(path)
    assert [line.split(": ", 2)[1:] for line in str(err.value).splitlines()] == [
        ["unknown key 'lable' under sessions.s1 (did you mean 'label'?)"],
        ["sessions.s1.warmup", "-5 is out of range, expected a number in [0, 1000000000] or 'auto'"],
    ]


@pytest.mark.parametrize(("n", "count"), [(11, "1 more problem"), (12, "2 more problems")])
def test_past_ten_problems_the_rest_are_counted(repo, monkeypatch, n, count):
    monkeypatch.chdir(repo)
    cfg = copy.deepcopy(GOOD)
    cfg["sessions"] |= {f"m{i:02d}": {"sensor": "mpu", "raw": f"raw/m{i:02d}.log"} for i in range(n)}
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    lines = located(err.value, []).splitlines()
    assert lines[:2] == [
        "config: sessions.m00.raw: file not found: raw/m00.log",
        "config: sessions.m01.raw: file not found: raw/m01.log",
    ]
    assert len(lines) == 11 and lines[-1] == f"config: {count} (fix these and run again)"


@pytest.mark.parametrize(
    ("key", "shown"), [("yes", "True"), ("~", "None"), ("1.5", "1.5"), ("2024-01-01", "datetime.date(2024, 1, 1)")]
)
def test_a_session_id_yaml_reads_as_no_text_is_named_with_its_line(repo, tmp_path, monkeypatch, key, shown):
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    path.write_text(PROJECT + f"  {key}:\n    sensor: mpu\n    raw: raw/mpu6050_a.log.gz\n")
    with pytest.raises(ConfigError) as err:
        load(path)
    assert str(err.value) == f"{path}:9: sessions: key {shown} must be a string (quote it)"


def test_the_line_is_that_of_the_last_file_holding_the_key(repo, tmp_path, monkeypatch):
    """As Snakemake merges them: a later config file (--configfile) overrides an earlier one; a value
    only on the command line (--config) is in no file and keeps the message as it was."""
    monkeypatch.chdir(repo)
    first, second = tmp_path / "config.yaml", tmp_path / "bench.yaml"
    first.write_text(PROJECT)
    second.write_text("sessions:\n  s1:\n    warmup: -5\n")
    cfg = copy.deepcopy(GOOD)
    cfg["sessions"]["s1"]["warmup"] = -5
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    assert located(err.value, [first, second]).startswith(f"{second}:3: sessions.s1.warmup: -5 is out of range")
    assert located(err.value, [first]) == str(err.value)
    assert str(err.value).startswith("config: sessions.s1.warmup")


@pytest.mark.parametrize(
    "command_line",
    [{"sessions": {"s1": {"raw": "raw/missing.log"}}}, {"sessions": {"s1": "x"}}, {"sessions": "x"}],
)
def test_a_key_the_command_line_sets_names_no_file_line(repo, tmp_path, monkeypatch, command_line):
    """--config overrides every file: a key it sets (or a key path it replaces) is not where the file
    holds it, so no file line is named."""
    monkeypatch.chdir(repo)
    path = tmp_path / "config.yaml"
    path.write_text(PROJECT)
    with pytest.raises(ConfigError) as err:
        validate(broken(["sessions", "s1", "raw"], "raw/missing.log"))
    assert located(err.value, [path], command_line) == str(err.value)
    assert located(err.value, [path], {"qc": {"gap_factor": 2}}).startswith(f"{path}:8: sessions.s1.raw")


def test_a_merge_key_on_the_path_names_no_file_line(repo, tmp_path, monkeypatch):
    """`<<:` may bring the key in from elsewhere: its line in this file, or an earlier one, is unknown."""
    monkeypatch.chdir(repo)
    first, second = tmp_path / "config.yaml", tmp_path / "bench.yaml"
    first.write_text(PROJECT)
    second.write_text("base: &base {raw: raw/missing.log}\nsessions:\n  s1:\n    <<: *base\n")
    with pytest.raises(ConfigError) as err:
        validate(broken(["sessions", "s1", "raw"], "raw/missing.log"))
    assert located(err.value, [first, second]) == str(err.value)


def test_defaults_come_from_the_schema_and_each_stage_gets_its_slice(repo, monkeypatch):
    monkeypatch.chdir(repo)
    config = resolved(GOOD)
    assert config["qc"]["min_kept_s"] == 600 and config["fit"]["seed"] == 0 and config["allan"]["kinds"] == []
    assert config["limits"]["max_line_bytes"] == 1 << 20 and config["sessions"]["s1"]["warmup"] == "auto"
    fit = stage_settings(config, "s1", "fit")
    assert set(fit) == {"session", "sensor_id", "fit"}
    assert "qc" not in stage_settings(config, "s1", "ingest") and "fit" not in stage_settings(config, "s1", "checks")
    assert set(stage_settings(config, "s1", "allan")) == {"session", "sensor_id", "taus", "kinds"}


def test_session_settings_carry_min_kept_s_rostopic_and_export(repo):
    cfg = copy.deepcopy(GOOD)
    cfg["qc"] = {"min_kept_s": 900, "gap_factor": 3}
    cfg["sessions"]["s1"] |= {"min_kept_s": 120, "rostopic": "/bench/imu"}
    cfg["export"] = {"inflate_noise": 10}
    cfg["fail_run_on"] = "warn"
    validate(cfg, base_dir=repo)
    settings = session_settings(cfg, "s1")
    assert settings["qc"]["min_kept_s"] == 120 and settings["qc"]["gap_factor"] == 3 and cfg["qc"]["min_kept_s"] == 900
    assert settings["rostopic"] == "/bench/imu" and settings["export"] == {"inflate_noise": 10, "inflate_walk": 1.0}
    assert session_settings(GOOD, "s1")["rostopic"] == "/imu0"


def test_csv_preset_replaces_columns_and_is_csv_only(repo):
    cfg = copy.deepcopy(GOOD)
    cfg["sensors"]["phone"] = {"format": "csv", "preset": "phyphox", "datasheet": {"accel": {"N": 150}}}
    validate(cfg, base_dir=repo)
    cfg["sensors"]["mpu"]["preset"] = "arduino"
    with pytest.raises(ConfigError, match=r"sensors\.mpu\.preset: only for format csv"):
        validate(cfg, base_dir=repo)
