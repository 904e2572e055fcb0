"""allanflow init: a project anywhere, whose config's examples are valid and whose sessions `allanflow add`
describes from the command line (the run itself from a non-editable install: tests/test_package.py)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import yaml
from allanflow.cli import main, parser
from allanflow.errors import ConfigError
from allanflow.runtime.config import validate
from allanflow.runtime.config_edit import new_sensor, parse_columns
from allanflow.runtime.project import CONFIG, init_project, packaged_snakefile
from conftest import REPO

# an example's lines in the template: "# id:" or "#   key: value" (the prose comments start with a capital)
EXAMPLE_LINE = re.compile(r"^  # ([a-z0-9_]+:.*|  .*)$")


def examples(section: str) -> dict:
    """The commented-out examples of a section of the template, uncommented and read as YAML."""
    body = CONFIG.split(f"\n{section}:\n", 1)[1].split("\n\n", 1)[0]
    lines = ["  " + m.group(1) for m in map(EXAMPLE_LINE.match, body.splitlines()) if m]
    return yaml.safe_load("\n".join(lines))


def test_init_writes_a_project_that_runs_the_installed_workflow(tmp_path):
    folder = tmp_path / "my project"
    written = init_project(folder)
    names = sorted(str(path.relative_to(folder)) for path in written)
    assert names == [
        ".gitignore",
        "Snakefile",
        "config.yaml",
        "profiles/default/config.yaml",
        "profiles/slurm/config.yaml",
        "raw",
    ]
    assert (folder / ".gitignore").read_text().splitlines()[1:] == ["results/", ".snakemake/"]
    assert (folder / "raw").is_dir() and not list((folder / "raw").iterdir())
    assert yaml.safe_load((folder / "config.yaml").read_text()) == {"sensors": None, "sessions": None}
    assert (folder / "profiles/default/config.yaml").read_bytes() == (
        REPO / "profiles/default/config.yaml"
    ).read_bytes()
    snakefile = (folder / "Snakefile").read_text()
    assert "include: packaged_snakefile()" in snakefile and "rule " in snakefile and "shell:" not in snakefile
    assert packaged_snakefile() == str(REPO / "Snakefile")  # an editable install runs its checkout's workflow
    formatted = subprocess.run(["snakefmt", "--check", str(folder / "Snakefile")], capture_output=True, text=True)
    assert formatted.returncode == 0, formatted.stderr


def test_init_never_overwrites(tmp_path):
    init_project(tmp_path)
    (tmp_path / "config.yaml").write_text("mine\n")
    with pytest.raises(ConfigError, match=r"^init: .*config.yaml exists already \(init never overwrites"):
        init_project(tmp_path)
    assert (tmp_path / "config.yaml").read_text() == "mine\n"


def test_the_template_has_a_valid_example_sensor_of_each_kind(tmp_path):
    sensors = examples("sensors")
    kinds = sorted(
        s["format"] + (f" preset {s['preset']}" if "preset" in s else "") + (" columns" if "columns" in s else "")
        for s in sensors.values()
    )
    assert kinds == ["beedata", "csv columns", "csv preset phyphox", "mpu6050-serial", "rosbag"]
    (tmp_path / "log").write_text("")
    (tmp_path / "bag").mkdir()
    for sid, sensor in sensors.items():
        raw = "bag" if sensor["format"] == "rosbag" else "log"
        validate({"sensors": {sid: sensor}, "sessions": {"s": {"sensor": sid, "raw": raw}}}, tmp_path)
    sessions = examples("sessions")
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "bench_1.log.gz").write_text("")
    validate({"sensors": sensors, "sessions": sessions}, tmp_path)


def add(*args: str) -> int:
    return main(["add", *args], forward=False)


def test_add_fills_a_fresh_project_before_its_examples(tmp_path, capsys):
    init_project(tmp_path)
    (tmp_path / "raw" / "run1.csv").write_text("")
    (tmp_path / "raw" / "run2.csv").write_text("")
    config = str(tmp_path / "config.yaml")
    columns = "t=time_ms,ax=AcX,ay=AcY,az=AcZ,gx=GyX,gy=GyY,gz=GyZ"
    assert (
        add(
            f"{tmp_path}/raw/run1.csv",
            "--sensor",
            "logger",
            "--columns",
            columns,
            "--time-unit-s",
            "0.001",
            "--accel-unit",
            "g",
            "--gyro-unit",
            "deg/s",
            "--format",
            "csv",
            "--warmup",
            "60",
            "--config",
            config,
        )
        == 0
    )
    assert (
        add(
            "raw/run2.csv",
            "--sensor",
            "phone",
            "--preset",
            "phyphox",
            "--min-kept-s",
            "300",
            "--label",
            "desk",
            "--config",
            config,
        )
        == 0
    )
    assert capsys.readouterr().out.splitlines()[-1] == f"{config}: added session run2 (raw/run2.csv, sensor phone)"
    text = (tmp_path / "config.yaml").read_text()
    assert yaml.safe_load(text) == {
        "sensors": {
            "logger": {
                "format": "csv",
                "columns": parse_columns(columns),
                "time_unit_s": 0.001,
                "accel_unit": "g",
                "gyro_unit": "deg/s",
            },
            "phone": {"format": "csv", "preset": "phyphox"},
        },
        "sessions": {
            "run1": {"sensor": "logger", "raw": "raw/run1.csv", "warmup": 60},
            "run2": {"sensor": "phone", "raw": "raw/run2.csv", "label": "desk", "min_kept_s": 300.0},
        },
    }
    # every line of the template is still there, the new entries above each section's examples
    assert [line for line in text.splitlines() if line.lstrip().startswith("#")] == [
        line for line in CONFIG.splitlines() if line.lstrip().startswith("#")
    ]
    assert text.index("  logger:\n    format: csv") < text.index("  # mpu6050:") < text.index("\nsessions:")
    assert text.index("  run2:") < text.index("  # bench_1:") and text.endswith("\n")


@pytest.mark.parametrize(
    ("options", "sensor"),
    [
        (["--preset", "sensor-logger"], {"format": "csv", "preset": "sensor-logger"}),
        (
            ["--format", "csv", "--columns", "ax=a, ay=b", "--rate-hz", "100", "--decimal", ","],
            {"format": "csv", "columns": {"ax": "a", "ay": "b"}, "rate_hz": 100.0, "decimal": ","},
        ),
        (
            ["--format", "rosbag", "--topic", "/imu/data", "--time-source", "receive"],
            {"format": "rosbag", "topic": "/imu/data", "time_source": "receive"},
        ),
        (
            [
                "--format",
                "mpu6050-serial",
                "--dialect",
                "numbers",
                "--time-unit",
                "us",
                "--accel-range-g",
                "4",
                "--gyro-range-dps",
                "500",
                "--gravity",
                "9.81",
                "--model",
                "bench",
            ],
            {
                "format": "mpu6050-serial",
                "dialect": "numbers",
                "time_unit": "us",
                "accel_range_g": 4,
                "gyro_range_dps": 500,
                "gravity": 9.81,
                "model": "bench",
            },
        ),
        ([], None),
    ],
)
def test_the_sensor_options_are_the_config_keys(options, sensor):
    assert new_sensor(parser().parse_args(["add", "raw/x", "--sensor", "s", *options])) == sensor


def test_a_column_name_may_hold_commas_and_spaces():
    assert parse_columns("t=Time (s),ax=Acceleration x, m/s^2 ,temp=T") == {
        "t": "Time (s)",
        "ax": "Acceleration x, m/s^2",
        "temp": "T",
    }
    for bad, message in [
        ("x=a", "'x=a' is not QUANTITY=NAME"),
        ("ax=", "'ax=' is not"),
        ("ax=a,ax=b", "ax given twice"),
        ("t=t,ax=ax,foo=ay", "unknown quantity 'foo' in 't=t,ax=ax,foo=ay', expected one of t, ax,"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            parse_columns(bad)


def test_options_for_a_sensor_the_config_has_must_agree(tmp_path):
    init_project(tmp_path)
    for name in ("a.log", "b.log", "c.log"):
        (tmp_path / "raw" / name).write_text("")
    config = str(tmp_path / "config.yaml")
    assert (
        add("raw/a.log", "--sensor", "m", "--format", "mpu6050-serial", "--accel-range-g", "4", "--config", config) == 0
    )
    assert (
        add("raw/b.log", "--sensor", "m", "--format", "mpu6050-serial", "--accel-range-g", "4", "--config", config) == 0
    )
    before = (tmp_path / "config.yaml").read_text()
    with pytest.raises(ConfigError, match=r"^config: sensors.m.accel_range_g: is 4 in the config, not 8 \(edit"):
        from allanflow.runtime.config_edit import add_session

        add_session(config, "raw/c.log", "m", new_sensor={"format": "mpu6050-serial", "accel_range_g": 8})
    assert (tmp_path / "config.yaml").read_text() == before


def test_outside_a_project_add_says_to_init(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "allanflow.cli", "add", "log.csv", "--sensor", "s"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "allanflow: config.yaml: no such file; start a project with `allanflow init DIR` and run `allanflow add` "
        "in DIR (or give --config)"
    ]


def test_a_project_without_sessions_says_what_to_add(tmp_path):
    init_project(tmp_path)
    done = subprocess.run(["snakemake", "-n"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert (
        "config.yaml: no sessions yet; add one with `allanflow add raw/FILE --sensor ID --format FORMAT`" in done.stderr
    )
    assert "Traceback" not in done.stderr


def test_add_offers_every_key_that_describes_a_log(capsys):
    from allanflow.runtime.config import schema
    from allanflow.runtime.config_edit import SENSOR_KEYS, SESSION_KEYS

    properties = schema()["properties"]
    sensor = set(properties["sensors"]["additionalProperties"]["properties"])
    session = set(properties["sessions"]["additionalProperties"]["properties"])
    assert set(SENSOR_KEYS) == sensor - {"study"}  # every key of a sensor but its study, which only reports use
    assert set(SESSION_KEYS) == session - {"sensor", "raw", "warmup", "label"}  # the positional and named ones
    with pytest.raises(SystemExit):
        parser().parse_args(["add", "--help"])
    options = set(re.findall(r"--[a-z-]+", capsys.readouterr().out))
    wanted = set(SENSOR_KEYS) | set(SESSION_KEYS) | {"warmup", "label", "sensor", "session", "config"}
    assert {"--" + key.replace("_", "-") for key in wanted} <= options
