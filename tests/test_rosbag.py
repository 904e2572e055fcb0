"""format: rosbag: Imu messages of ROS 1, ROS 2 sqlite3 and ROS 2 MCAP bags written by rosbags' own
writers, with planted faults; every message a sample or a reject with its reason."""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import polars as pl
import pytest
from allanflow.errors import ConfigError, IngestError
from allanflow.files import read_table
from allanflow.ingest import imu_messages, mcap_chunks, raw_logs, ros1_chunks, rosbag
from allanflow.ingest.bag_writer import write_imu_bag
from allanflow.runtime.config import validate
from hypothesis import given, settings
from hypothesis import strategies as st

N = 3000
T0_NS = 1_700_000_000_123_456_789
STEP_NS = 2_500_000  # 400 Hz
STORAGES = {"ros1": "imu.bag", "sqlite3": "imu_sqlite", "mcap": "imu_mcap", "mcap-file": "imu.mcap"}
AXES6 = ["ax", "ay", "az", "gx", "gy", "gz"]


def _other_frame_message(storage: str, stamp_ns: int, value: float) -> bytes:
    """A valid Imu message with a longer frame_id (another length and layout) from rosbags' serializer."""
    from rosbags.typesys import Stores, get_typestore

    ros2 = storage != "ros1"
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = t["std_msgs/msg/Header"](
        stamp=stamp, frame_id="imu_link_with_a_longer_name", **({} if ros2 else {"seq": 0})
    )
    v = t["geometry_msgs/msg/Vector3"]
    msg = t["sensor_msgs/msg/Imu"](
        header=header,
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=v(x=value, y=-value, z=0.5 * value),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=v(x=value, y=2 * value, z=9.8),
        linear_acceleration_covariance=np.zeros(9),
    )
    return bytes(store.serialize_cdr(msg, rosbag.IMU_TYPE) if ros2 else store.serialize_ros1(msg, rosbag.IMU_TYPE))


def planted(storage: str) -> dict:
    """Messages with faults at known places, and what each should become (reason or sample)."""
    rng = np.random.default_rng(7)
    receive = T0_NS + 1_000_000 + np.arange(N, dtype=np.int64) * STEP_NS
    stamp = T0_NS + np.arange(N, dtype=np.int64) * STEP_NS + rng.integers(-50_000, 50_000, N)
    accel = rng.normal(0.0, 0.02, (N, 3)) + [0.1, -0.2, 9.80665]
    gyro = rng.normal(0.0, 0.001, (N, 3))
    accel_cov0, gyro_cov0 = np.full(N, 0.01), np.full(N, 0.0001)
    accel[100, 1] = np.nan
    gyro[200, 2] = np.inf
    accel_cov0[300] = -1.0
    gyro_cov0[400] = -1.0
    stamp[500] = stamp[499]  # repeated
    stamp[600] = stamp[599] - 3 * STEP_NS  # out of order
    stamp[601:604] = stamp[598] - np.arange(3)  # three more behind the latest usable time
    stamp[700] = 0
    stamp[800] = stamp[801]  # the next one then repeats it
    stamp[1100] += 3600 * 10**9  # an hour in the future: not believed, and no reason to reject what follows
    stamp[1200] -= 6 * 10**9  # six seconds behind
    replace = {900: b"\x00\x01\x00\x00truncated", 1000: _other_frame_message(storage, int(stamp[1000]), 0.25)}
    accel[1000] = [0.25, 0.5, 9.8]
    gyro[1000] = [0.25, -0.25, 0.125]
    return {
        "receive": receive,
        "stamp": stamp,
        "accel": accel,
        "gyro": gyro,
        "accel_cov0": accel_cov0,
        "gyro_cov0": gyro_cov0,
        "replace": replace,
    }


def expected_reasons(data: dict) -> list[str | None]:
    """The reason of every message (None: a sample), worked out one message at a time."""
    texts = rosbag.reason_texts("header.stamp")
    latest, out = -math.inf, []
    for i in range(N):
        accel, gyro, stamp = data["accel"][i], data["gyro"][i], int(data["stamp"][i])
        reason = None
        if i == 900:
            reason = texts[rosbag.MALFORMED]
        elif data["accel_cov0"][i] == -1:
            reason = texts[rosbag.ACCEL_NO_DATA]
        elif data["gyro_cov0"][i] == -1:
            reason = texts[rosbag.GYRO_NO_DATA]
        elif not np.isfinite(accel).all():
            reason = texts[rosbag.ACCEL_NAN]
        elif not np.isfinite(gyro).all():
            reason = texts[rosbag.GYRO_NAN]
        elif stamp == 0:
            reason = texts[rosbag.ZERO]
        elif abs(stamp - int(data["receive"][i]) + 1_000_000) > 5e9:  # the bag's usual offset is -1 ms
            reason = texts[rosbag.FAR]
        elif stamp < latest:
            reason = texts[rosbag.BACKWARDS]
        elif stamp == latest:
            reason = texts[rosbag.REPEATED]
        if reason is None or reason in (texts[rosbag.BACKWARDS], texts[rosbag.REPEATED]):
            latest = max(latest, stamp)
        out.append(reason)
    return out


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("bags")
    out = {}
    for storage, name in STORAGES.items():
        data = planted(storage)
        write_imu_bag(
            folder / name,
            storage,
            data["receive"],
            data["stamp"],
            data["accel"],
            data["gyro"],
            accel_cov0=data["accel_cov0"],
            gyro_cov0=data["gyro_cov0"],
            replace=data["replace"],
            other_topics=("/rosout_text",),
        )
        out[storage] = (folder / name, data)
    return out


def _run(raw, tmp_path, sensor: dict) -> tuple[pl.DataFrame, pl.DataFrame, dict]:
    samples, rejects = tmp_path / "samples.parquet", tmp_path / "rejects.csv"
    meta = raw_logs.run(str(raw), {"sensor": sensor, "session": "s"}, str(samples), str(rejects))
    assert meta["status"] == "pass", meta.get("reason")
    table, stored = read_table(samples)
    return table, pl.read_csv(rejects), stored


@pytest.mark.parametrize("storage", list(STORAGES))
def test_every_message_is_a_sample_or_a_reject_with_its_reason(bags, storage, tmp_path):
    raw, data = bags[storage]
    samples, rejects, meta = _run(raw, tmp_path, {"format": "rosbag"})
    reasons = expected_reasons(data)
    assert meta["n_lines"] == N == meta["n_samples"] + meta["n_rejects"] == samples.height + rejects.height
    assert meta["topic"] == "/imu/data" and meta["dialect"].startswith("ros1" if storage == "ros1" else "ros2")
    assert rejects["line"].to_list() == [i + 1 for i, r in enumerate(reasons) if r is not None]
    assert rejects["reason"].to_list() == [r for r in reasons if r is not None]
    kept = np.array([i for i, r in enumerate(reasons) if r is None])
    assert samples["line"].to_list() == (kept + 1).tolist()
    assert np.array_equal(samples["ax"].to_numpy(), data["accel"][kept, 0])
    assert np.array_equal(samples["gz"].to_numpy(), data["gyro"][kept, 2])
    t = (data["stamp"][kept] - data["stamp"][kept[0]]) / 1e9
    assert np.array_equal(samples["t"].to_numpy(), t)
    assert meta["discontinuities"]["repeats"] == [
        i + 1 for i, r in enumerate(reasons) if r and r.startswith("repeated")
    ]
    assert meta["rate_hz"] == pytest.approx(400.0, rel=1e-3)


def test_the_same_samples_as_csv_give_identical_columns(bags, tmp_path):
    raw, data = bags["mcap"]
    from_bag, _, _ = _run(raw, tmp_path / "bag", {"format": "rosbag"})
    csv = tmp_path / "same.csv"
    with open(csv, "w") as out:
        out.write("t,ax,ay,az,gx,gy,gz\n")
        for row in from_bag.select("t", *AXES6).iter_rows():
            out.write(",".join(repr(v) for v in row) + "\n")
    sensor = {"format": "csv", "columns": {"t": "t", **{a: a for a in AXES6}}, "time_unit_s": 1.0}
    from_csv, rejects, _ = _run(csv, tmp_path / "csv", sensor)
    assert rejects.height == 0
    assert from_csv.columns == from_bag.columns
    for column in ("t", *AXES6):
        assert from_csv[column].to_numpy().tobytes() == from_bag[column].to_numpy().tobytes(), column
    assert (from_csv["line"] - 1).to_list() == list(range(1, from_bag.height + 1))  # the CSV's header is line 1


@pytest.mark.parametrize("storage", list(STORAGES))
def test_a_bags_topic_is_checked_from_its_index_as_ingest_would(bags, storage, monkeypatch):
    """What ``allanflow add`` reads of a bag: the topic, from the index, without reading a message."""
    raw, _ = bags[storage]
    for reader in ("decoded_batches", "ros1_batches", "message_batches"):
        monkeypatch.setattr(rosbag, reader, None)  # a message read would call one of them
    assert raw_logs.check_layout(raw, {"format": "rosbag", "topic": "/imu/data"}) == []
    with pytest.raises(IngestError, match=r"no topic '/imu/raw' \(sensor's topic:\); the bag has .*/imu/data"):
        raw_logs.check_layout(raw, {"format": "rosbag", "topic": "/imu/raw"})


@pytest.mark.parametrize("name", ["imu.mcap", "imu.bag", "recording"])
def test_a_bag_add_cannot_open_yet_is_added_with_a_note(tmp_path, caplog, name):
    """As a text log not written yet: a bag being recorded (an MCAP without its footer, a ROS 2 folder
    without its metadata.yaml) gets its index when it is closed; the run says whether it is a bag."""
    from allanflow.runtime.config_edit import add_session

    (tmp_path / "raw").mkdir()
    raw = tmp_path / "raw" / name
    raw.mkdir() if name == "recording" else raw.write_text("t,ax,ay,az\n0,0,0,9.8\n")
    config = tmp_path / "config.yaml"
    config.write_text("sensors: {}\nsessions: {}\n")
    with caplog.at_level("WARNING", logger="allanflow"):
        add_session(config, f"raw/{name}", "imu", new_sensor={"format": "rosbag"})
    (note,) = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert note.startswith(f"raw/{name}: cannot read it as a ROS bag yet (") and note.endswith("once it is closed")
    assert "raw: raw/" + name in config.read_text()


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_numpy_chunk_readers_equal_rosbags_message_loop(bags, storage, tmp_path, monkeypatch):
    raw, _ = bags[storage]
    fast = _run(raw, tmp_path / "fast", {"format": "rosbag"})
    monkeypatch.setattr(mcap_chunks, "storages", lambda reader, topic: None)
    monkeypatch.setattr(ros1_chunks, "open_bag", lambda path: None)
    slow = _run(raw, tmp_path / "slow", {"format": "rosbag"})
    assert fast[0].equals(slow[0]) and fast[1].equals(slow[1])
    assert fast[2] == slow[2]


def test_receive_time_as_the_time_source(bags, tmp_path):
    raw, data = bags["sqlite3"]
    samples, rejects, meta = _run(raw, tmp_path, {"format": "rosbag", "time_source": "receive"})
    assert meta["clock"] == "receive time"
    assert not any("stamp" in r for r in rejects["reason"].to_list())  # stamps are not looked at
    assert samples.height + rejects.height == N
    first = samples["line"][0] - 1
    assert np.array_equal(
        samples["t"].to_numpy(), (data["receive"][samples["line"].to_numpy() - 1] - data["receive"][first]) / 1e9
    )


def test_topic_choice_and_its_errors(tmp_path):
    n = 10
    times = T0_NS + np.arange(n, dtype=np.int64) * STEP_NS
    zeros = np.zeros((n, 3))
    one = write_imu_bag(tmp_path / "one.mcap", "mcap-file", times, times, zeros + 9.8, zeros, other_topics=("/text",))
    with pytest.raises(
        IngestError,
        match=r"no topic '/imu' \(sensor's topic:\); the bag has /imu/data \(sensor_msgs/msg/Imu\), /text \(std_msgs/msg/String\)",
    ):
        raw_logs.ingest(one, {"format": "rosbag", "topic": "/imu"})
    with pytest.raises(IngestError, match="topic '/text' is std_msgs/msg/String, expected sensor_msgs/msg/Imu"):
        raw_logs.ingest(one, {"format": "rosbag", "topic": "/text"})
    assert raw_logs.ingest(one, {"format": "rosbag", "topic": "/imu/data"}).samples.height == n
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "two", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic in ("/imu_left", "/imu_right"):
            writer.add_connection(topic, rosbag.IMU_TYPE, typestore=store)
    with pytest.raises(
        IngestError, match=r"2 sensor_msgs/msg/Imu topics \(/imu_left, /imu_right\): set the sensor's topic:"
    ):
        raw_logs.ingest(tmp_path / "two", {"format": "rosbag"})
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(IngestError, match="junk.bag: cannot read as a ROS bag"):
        raw_logs.ingest(tmp_path / "junk.bag", {"format": "rosbag"})


def test_a_bag_without_gyro_data_gives_accelerometer_samples(tmp_path):
    n = 50
    times = T0_NS + np.arange(n, dtype=np.int64) * STEP_NS
    bag = write_imu_bag(
        tmp_path / "acc.bag", "ros1", times, times, np.zeros((n, 3)) + 9.8, np.zeros((n, 3)), gyro_cov0=-1.0
    )
    result = raw_logs.ingest(bag, {"format": "rosbag"})
    assert result.samples.columns == ["t", "ax", "ay", "az", "line"] and result.meta["channels"] == ["ax", "ay", "az"]
    assert result.samples.height == n and not result.rejects


def test_all_stamps_zero_is_a_clear_failure(tmp_path):
    n = 20
    times = T0_NS + np.arange(n, dtype=np.int64) * STEP_NS
    bag = write_imu_bag(
        tmp_path / "z.mcap", "mcap-file", times, np.zeros(n, dtype=np.int64), np.zeros((n, 3)), np.zeros((n, 3))
    )
    with pytest.raises(
        IngestError,
        match=r"none of the 20 messages on /imu/data is a usable sample \(first reject, message 1: header.stamp is zero \(time_source: receive",
    ):
        raw_logs.ingest(bag, {"format": "rosbag"})
    assert raw_logs.ingest(bag, {"format": "rosbag", "time_source": "receive"}).samples.height == n


def test_config_takes_a_ros2_bag_folder_and_checks_the_new_keys(bags, tmp_path):
    raw, _ = bags["mcap"]
    config = {
        "sensors": {"imu": {"format": "rosbag", "topic": "/imu/data", "time_source": "header"}},
        "sessions": {"run1": {"sensor": "imu", "raw": str(raw)}},
    }
    validate(config)
    config["sensors"]["imu"]["time_source"] = "bag"
    with pytest.raises(ConfigError, match="sensors.imu.time_source"):
        validate(config)


class _Reference:
    def __init__(self, ros2: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
        self.ros2 = ros2

    def deserialize(self, raw, msgtype):
        return self.store.deserialize_cdr(raw, msgtype) if self.ros2 else self.store.deserialize_ros1(raw, msgtype)


@settings(max_examples=60, deadline=None)
@given(
    ros2=st.booleans(),
    frame_ids=st.lists(st.text(alphabet="abc_/01é", max_size=12), min_size=1, max_size=6),
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=6, max_size=6),
    sec=st.integers(min_value=0, max_value=2**31 - 1),
    nanosec=st.integers(min_value=0, max_value=999_999_999),
)
def test_numpy_decoding_equals_the_rosbags_deserializer(ros2, frame_ids, values, sec, nanosec):
    reference = _Reference(ros2)
    t = reference.store.types
    messages = []
    for k, frame_id in enumerate(frame_ids):
        stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=(nanosec + k) % 10**9)
        header = t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **({} if ros2 else {"seq": k}))
        v = t["geometry_msgs/msg/Vector3"]
        msg = t["sensor_msgs/msg/Imu"](
            header=header,
            orientation=t["geometry_msgs/msg/Quaternion"](x=values[0], y=1.0, z=2.0, w=3.0),
            orientation_covariance=np.arange(9.0),
            angular_velocity=v(x=values[0], y=values[1], z=values[2]),
            angular_velocity_covariance=np.full(9, values[5]),
            linear_acceleration=v(x=values[3], y=values[4], z=values[5]),
            linear_acceleration_covariance=np.arange(9.0) - 1,
        )
        messages.append(
            bytes(
                reference.store.serialize_cdr(msg, rosbag.IMU_TYPE)
                if ros2
                else reference.store.serialize_ros1(msg, rosbag.IMU_TYPE)
            )
        )
    decode = imu_messages.reference_decoder(reference)
    fast = imu_messages.decode_batch(messages, ros2, reference=None)
    for k, raw in enumerate(messages):
        stamp, floats = decode(raw)
        assert fast.stamp_ns[k] == stamp and fast.damage[k] == 0
        assert np.array_equal(fast.floats[k], floats, equal_nan=True)


@settings(max_examples=25, deadline=None)
@given(
    faults=st.lists(
        st.tuples(
            st.integers(0, 199), st.sampled_from(["nan", "acc_flag", "gyro_flag", "repeat", "back", "zero", "far"])
        ),
        max_size=30,
    ),
    storage=st.sampled_from(["ros1", "mcap-file"]),
)
def test_samples_and_rejects_add_up_to_the_messages(tmp_path_factory, faults, storage):
    """Any mix of faults: every message is a sample or a reject, samples' times increase strictly."""
    n = 200
    receive = T0_NS + np.arange(n, dtype=np.int64) * STEP_NS
    stamp, accel, gyro = receive.copy(), np.zeros((n, 3)) + [0, 0, 9.8], np.zeros((n, 3))
    accel_cov0, gyro_cov0 = np.zeros(n), np.zeros(n)
    for i, kind in faults:
        if kind == "nan":
            accel[i, 0] = np.nan
        elif kind == "acc_flag":
            accel_cov0[i] = -1
        elif kind == "gyro_flag":
            gyro_cov0[i] = -1
        elif kind == "repeat" and i:
            stamp[i] = stamp[i - 1]
        elif kind == "back" and i:
            stamp[i] = stamp[i - 1] - 7 * STEP_NS
        elif kind == "zero":
            stamp[i] = 0
        elif kind == "far":
            stamp[i] += 10**12
    bag = tmp_path_factory.mktemp("prop") / ("p.bag" if storage == "ros1" else "p.mcap")
    write_imu_bag(bag, storage, receive, stamp, accel, gyro, accel_cov0=accel_cov0, gyro_cov0=gyro_cov0)
    try:
        result = raw_logs.ingest(bag, {"format": "rosbag"})
    except IngestError as err:
        assert "none of the 200 messages" in str(err)
        return
    lines = sorted(result.samples["line"].to_list() + [r[0] for r in result.rejects])
    assert lines == list(range(1, n + 1))
    assert result.meta["n_samples"] + result.meta["n_rejects"] == n
    assert (result.samples["t"].diff().drop_nulls() > 0).all()


@pytest.mark.slow
def test_a_bag_session_added_by_the_cli_runs_through_the_workflow(tmp_path, repo):
    """allanflow add puts a ROS 2 bag folder into a commented config; Snakemake takes it to a report."""
    root = tmp_path / "project"
    root.mkdir()
    shutil.copy(repo / "Snakefile", root / "Snakefile")
    shutil.copytree(repo / "workflow", root / "workflow", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (root / "raw").mkdir()
    n = 6000  # 20 min at 5 Hz
    rng = np.random.default_rng(3)
    receive = T0_NS + np.arange(n, dtype=np.int64) * 200_000_000
    accel = rng.normal(0.0, 0.01, (n, 3)) + [0.0, 0.0, 9.80665]
    accel[17, 2] = np.nan
    write_imu_bag(
        root / "raw" / "static_run", "mcap", receive, receive - 5_000_000, accel, rng.normal(0.0, 1e-3, (n, 3))
    )
    (root / "config.yaml").write_text(
        "# lab config\nsensors:\n  old:\n    format: csv  # kept\n    columns: {ax: a}\n    rate_hz: 5\n"
        "sessions: {}\n\nallan:\n  taus: 5   # points per decade\nqc:\n  min_kept_s: 300\n"
    )
    add = subprocess.run(
        ["allanflow", "add", "raw/static_run", "--sensor", "rosimu", "--format", "rosbag", "--warmup", "60"],
        cwd=root,
        capture_output=True,
        text=True,
    )
    assert add.returncode == 0, add.stderr
    text = (root / "config.yaml").read_text()
    assert "# lab config" in text and "format: csv  # kept" in text and "taus: 5   # points per decade" in text
    result = subprocess.run(["snakemake", "--cores", "2"], cwd=root, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    rejects = pl.read_csv(root / "results" / "static_run" / "rejects.csv")
    assert rejects["line"].to_list() == [18] and rejects["reason"].to_list() == ["linear_acceleration not finite"]
    qc = json.loads((root / "results" / "static_run" / "qc.json").read_text())
    assert qc["rate_hz"] == pytest.approx(5.0, rel=1e-9) and qc["warmup_s"] == 60
    assert "ros2 bag (mcap)" in (root / "results" / "static_run" / "report.html").read_text()


@pytest.mark.parametrize("storage", ["ros1", "mcap-file"])
def test_a_damaged_chunk_costs_only_its_damaged_messages(tmp_path, storage):
    n = 5000
    times = T0_NS + np.arange(n, dtype=np.int64) * STEP_NS
    bag = tmp_path / ("d.bag" if storage == "ros1" else "d.mcap")
    write_imu_bag(bag, storage, times, times, np.zeros((n, 3)) + 9.8, np.zeros((n, 3)))
    data = bag.read_bytes()
    middle = len(data) // 2
    bag.write_bytes(data[:middle] + b"\x00" * 1000 + data[middle + 1000 :])  # rosbags' writers set no checksum
    result = raw_logs.ingest(bag, {"format": "rosbag"})
    lost = [r for r in result.rejects if r[1].startswith("unreadable")]
    assert result.meta["n_lines"] == n == result.samples.height + len(result.rejects)
    assert 1 <= len(lost) <= 4  # 1000 bytes touch at most 4 messages of 340 bytes; the rest of the chunk is read
