"""allanflow add: a session (and a sensor) into config.yaml as a round trip, checked like the workflow."""

from __future__ import annotations

import gzip
import shutil
import subprocess
import sys

import pytest
import yaml
from allanflow.errors import ConfigError
from allanflow.runtime.config import validate
from allanflow.runtime.config_edit import add_session, session_id_of
from conftest import REPO

DEMO_RAW = tuple(sorted(path.name for path in (REPO / "raw").iterdir()))


@pytest.fixture
def project(tmp_path):
    shutil.copy(REPO / "config.yaml", tmp_path / "config.yaml")
    (tmp_path / "raw").mkdir()
    for name in (*DEMO_RAW, "unit_c.log.gz"):
        (tmp_path / "raw" / name).write_bytes(b"")
    return tmp_path


def test_new_session_joins_the_sessions_with_every_comment_kept(project):
    config = project / "config.yaml"
    before = config.read_text()
    assert add_session(config, "raw/unit_c.log.gz", "mpu6050", warmup="1800", label="bench 2, unit C") == "unit_c"
    head, tail = before.split("\nallan:")
    block = "  unit_c:\n    sensor: mpu6050\n    raw: raw/unit_c.log.gz\n    warmup: 1800\n    label: bench 2, unit C\n"
    assert config.read_text() == head.rstrip("\n") + "\n" + block + "\nallan:" + tail
    assert yaml.safe_load(config.read_text())["sessions"]["unit_c"]["warmup"] == 1800


def test_a_new_sensor_goes_at_the_end_of_the_sensors(project):
    config = project / "config.yaml"
    before = config.read_text()
    add_session(config, "raw/unit_c.log.gz", "rosimu", session="run7", new_sensor={"format": "rosbag", "topic": "/imu"})
    text = config.read_text()
    assert "\n  rosimu:\n    format: rosbag\n    topic: /imu\n\nsessions:" in text
    assert text.index("\n  a302ex:") < text.index("\n  rosimu:")  # after the last sensor
    assert all(line in text.splitlines() for line in before.splitlines())


def test_a_wrong_value_gets_the_workflows_error_and_leaves_the_file(project):
    config = project / "config.yaml"
    before = config.read_bytes()
    with pytest.raises(ConfigError) as raised:
        add_session(config, "raw/unit_c.log.gz", "mpu6050", warmup="-5")
    wanted = yaml.safe_load(before)
    wanted["sessions"] = {"unit_c": {"sensor": "mpu6050", "raw": "raw/unit_c.log.gz", "warmup": -5}}
    with pytest.raises(ConfigError) as workflow:
        validate(wanted, project)
    assert (
        str(raised.value)
        == str(workflow.value)
        == "config: sessions.unit_c.warmup: -5 is out of range, expected a number in [0, 1000000000] or 'auto'"
    )
    assert config.read_bytes() == before


@pytest.mark.parametrize(
    ("raw", "kwargs", "message"),
    [
        (
            "raw/unit_c.log.gz",
            {"sensor": "nope"},
            "config: sessions.unit_c.sensor: unknown sensor 'nope' (known: a302ex, mpu6050); give --format to add it",
        ),
        (
            "raw/unit_c.log.gz",
            {"sensor": "mpu6050", "session": "mpu6050_a"},
            "config: sessions.mpu6050_a: exists already (choose another --session)",
        ),
        ("raw/missing.log", {"sensor": "mpu6050"}, "config: sessions.missing.raw: file not found: raw/missing.log"),
        (
            "raw/unit_c.log.gz",
            {"sensor": "mpu6050", "session": "bad id"},
            "config: sessions: id 'bad id' may only hold A-Z a-z 0-9 _ . - (at most 64, not starting with . or -)",
        ),
        (
            "raw/unit_c.log.gz",
            {"sensor": "x", "new_sensor": {"format": "csv"}},
            "config: sensors.x.columns: required for format csv (or a preset:)",
        ),
    ],
)
def test_problems_are_one_line_and_change_nothing(project, raw, kwargs, message):
    config = project / "config.yaml"
    before = config.read_bytes()
    with pytest.raises(ConfigError) as raised:
        add_session(config, raw, **kwargs)
    assert str(raised.value) == message
    assert config.read_bytes() == before


PHONE = {"format": "csv", "columns": {"t": "time_s", "ax": "ax", "ay": "ay", "az": "az"}}


@pytest.mark.parametrize(
    ("text", "sensor", "message"),
    [
        (
            b"time_s,ax,ay,az\n0,0,0,9.8\n0.01,0,0,9.8\n",
            PHONE | {"columns": PHONE["columns"] | {"t": "time"}},
            "raw/phone.csv:1: header lacks column(s) time named in the sensor's columns (it has time_s, ax, ay, az); the config is unchanged",
        ),
        (b"\x1f\x8b\x08\x00broken", PHONE, "raw/phone.csv: broken gzip stream"),
        (b"\x00" * 4096, PHONE, "raw/phone.csv: binary file, expected a text log (csv)"),
        (
            b"a/g:\t1\t2\t16384\t4\t5\t6\n" * 3,
            {"format": "mpu6050-serial"},
            "raw/phone.csv: no time column in the log and no rate_hz in the sensor config",
        ),
    ],
)
def test_a_log_its_sensor_cannot_read_is_refused_now(project, text, sensor, message):
    """The log's first lines are read as ingest reads them: a column named wrong is one line now, not a
    failed session after the run."""
    config = project / "config.yaml"
    before = config.read_bytes()
    (project / "raw" / "phone.csv").write_bytes(text)
    with pytest.raises(ConfigError) as raised:
        add_session(config, "raw/phone.csv", "phone", new_sensor=sensor)
    assert str(raised.value).startswith(message) and "\n" not in str(raised.value)
    assert config.read_bytes() == before


@pytest.mark.parametrize(
    ("text", "warned"),
    [
        (b"time_s,ax,ay,az\n", True),
        (b"time_s,ax,ay,az\n\n", True),
        (b"time_s,ax,ay,az\n0,0,0,9.8\n", False),
        (b"time_s,ax,ay,az\n0,0,0,9.8", False),  # a last line without its line end
    ],
)
def test_a_log_of_a_header_alone_is_added_with_a_warning(project, caplog, text, warned):
    """A recording not started yet (or cut before its first sample) is taken, as an empty log is, but
    said: its session would fail."""
    (project / "raw" / "phone.csv").write_bytes(text)
    with caplog.at_level("WARNING", logger="allanflow"):
        assert add_session(project / "config.yaml", "raw/phone.csv", "phone", new_sensor=PHONE) == "phone"
    notes = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert notes == (
        ["raw/phone.csv: a header and no data line yet; its session fails unless the log grows"] if warned else []
    )


@pytest.mark.parametrize(
    ("body", "note"),
    [
        (b"# logger v2\n# calibrating\n", "none of the 2 lines after the header reads as data (line 2: comment or"),
        (b"\nFIFO overflow!\n", "the line after the header does not read as data (line 3: 1 fields, expected 4)"),
        (b"x\n" * 5000 + b"0,0,0,9.8\n", None),  # a sample after 5,000 garbage lines: no note
    ],
)
def test_a_log_of_no_line_that_reads_as_data_is_added_with_a_warning_naming_one(project, caplog, body, note):
    (project / "raw" / "phone.csv").write_bytes(b"time_s,ax,ay,az\n" + body)
    with caplog.at_level("WARNING", logger="allanflow"):
        add_session(project / "config.yaml", "raw/phone.csv", "phone", new_sensor=PHONE)
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    if note is None:
        assert warnings == []
        return
    (warning,) = warnings
    assert warning.startswith(f"raw/phone.csv: {note}") and warning.endswith("its session fails unless the log grows")


def test_a_gzip_log_cut_short_is_added_with_a_warning_naming_the_line(project, caplog):
    whole = gzip.compress(b"time_s,ax,ay,az\n" + b"".join(b"%d,0,0,9.8\n" % i for i in range(2000)))
    (project / "raw" / "phone.csv.gz").write_bytes(whole[: len(whole) // 2])  # no end marker, no CRC
    with caplog.at_level("WARNING", logger="allanflow"):
        add_session(project / "config.yaml", "raw/phone.csv.gz", "phone", new_sensor=PHONE)
    (note,) = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert note.startswith("raw/phone.csv.gz: the gzip stream breaks off at line ") and "the lines before it" in note


def test_a_gzip_log_cut_before_its_first_sample_says_both(project, caplog):
    whole = gzip.compress(b"time_s,ax,ay,az\n0,0,0,9.8\n")
    (project / "raw" / "phone.csv.gz").write_bytes(whole[:-12])  # the data line cut, no end marker
    with caplog.at_level("WARNING", logger="allanflow"):
        add_session(project / "config.yaml", "raw/phone.csv.gz", "phone", new_sensor=PHONE)
    notes = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert [n.split(";")[0].split(" without")[0] for n in notes] == [
        "raw/phone.csv.gz: the gzip stream breaks off at line 2",
        "raw/phone.csv.gz: a header and no data line yet",
    ]


def test_a_log_that_cannot_be_read_is_one_line(project, monkeypatch):
    (project / "raw" / "phone.csv").write_bytes(b"time_s,ax,ay,az\n0,0,0,9.8\n")

    def refused(*_args, **_kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("allanflow.ingest.lines.os.open", refused)
    with pytest.raises(ConfigError) as raised:
        add_session(project / "config.yaml", "raw/phone.csv", "phone", new_sensor=PHONE)
    assert str(raised.value) == "raw/phone.csv: cannot be read (Permission denied; the config is unchanged)"


def test_a_log_its_sensor_reads_is_added(project):
    (project / "raw" / "phone.csv").write_bytes(b"time_s,ax,ay,az\n0,0,0,9.8\n0.01,0,0,9.8\n")
    assert add_session(project / "config.yaml", "raw/phone.csv", "phone", new_sensor=PHONE) == "phone"


def test_the_command_line_prints_one_line(project):
    run = [sys.executable, "-m", "allanflow.cli", "add", "raw/unit_c.log.gz", "--sensor", "mpu6050", "--warmup", "soon"]
    done = subprocess.run(run, cwd=project, capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "allanflow: config: sessions.unit_c.warmup: 'soon' is not valid, expected a number in [0, 1000000000] or 'auto'"
    ]
    done = subprocess.run(run[:-1] + ["auto"], cwd=project, capture_output=True, text=True)
    assert done.returncode == 0 and "added session unit_c" in done.stdout


@pytest.mark.parametrize(
    ("raw", "session"),
    [
        ("raw/mpu_3.log.gz", "mpu_3"),
        ("raw/run1", "run1"),
        ("raw/run1/", "run1"),
        ("a.b.csv", "a.b"),
        ("x.mcap", "x"),
        ("static.bag", "static"),
        ("data.parquet", "data.parquet"),
        ("raw/Raw Data.csv", "Raw_Data"),  # phyphox's file name
        ("raw/Accelerometer (2).csv", "Accelerometer_2_"),
        ("raw/.hidden.log", "hidden"),
        ("raw/Üben.csv", "_ben"),
    ],
)
def test_the_default_session_id_is_the_file_stem(raw, session):
    assert session_id_of(raw) == session


def test_empty_sections_take_their_first_entries_in_block_style(tmp_path):
    config = tmp_path / "config.yaml"
    config.write_text("# mine\nsensors: {}\nsessions:\nallan: {taus: 5}\n")
    (tmp_path / "run.csv").write_text("")
    add_session(config, "run.csv", "phone", new_sensor={"format": "csv", "preset": "phyphox"})
    assert config.read_text() == (
        "# mine\nsensors:\n  phone:\n    format: csv\n    preset: phyphox\n"
        "sessions:\n  run:\n    sensor: phone\n    raw: run.csv\nallan: {taus: 5}\n"
    )


# `allanflow add` of a session with a new MPU6050 sensor, "bench", in the project's folder
ADD = [sys.executable, "-m", "allanflow.cli", "add", "raw/unit_c.log.gz"]
ADD_NEW_SENSOR = [*ADD, "--sensor", "bench", "--format", "mpu6050-serial"]


def test_datasheet_values_reach_the_new_sensor_in_engineers_units(project):
    run = [
        *ADD_NEW_SENSOR,
        "--datasheet",
        "accel.N=400",
        "--datasheet",
        "gyro.N=0.005",
        "--datasheet",
        "gyro.B=3.5",
    ]
    done = subprocess.run(run, cwd=project, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    sensor = yaml.safe_load((project / "config.yaml").read_text())["sensors"]["bench"]
    assert sensor["datasheet"] == {"accel": {"N": 400.0}, "gyro": {"N": 0.005, "B": 3.5}}


@pytest.mark.parametrize(
    ("pair", "message"),
    [
        ("accel.X=1", "--datasheet 'accel.X=1': give KIND.TERM=VALUE, KIND accel or gyro, TERM one of Q N B K R"),
        ("mag.N=1", "--datasheet 'mag.N=1': give KIND.TERM=VALUE, KIND accel or gyro, TERM one of Q N B K R"),
        ("accel.N", "--datasheet 'accel.N': give KIND.TERM=VALUE, KIND accel or gyro, TERM one of Q N B K R"),
        ("accel.N=lots", "--datasheet 'accel.N=lots': 'lots' is not a number"),
        ("gyro.B=-1", "config: sensors.bench.datasheet.gyro.B: -1.0 is out of range, expected a number in (0, inf)"),
    ],
)
def test_a_wrong_datasheet_value_is_one_line_and_changes_nothing(project, pair, message):
    config = project / "config.yaml"
    before = config.read_bytes()
    run = [
        *ADD_NEW_SENSOR,
        "--datasheet",
        pair,
    ]
    done = subprocess.run(run, cwd=project, capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"allanflow: {message}"]
    assert config.read_bytes() == before
