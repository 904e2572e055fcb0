"""Ingest of ``format: rosbag``: sensor_msgs/msg/Imu messages of a ROS 1 ``.bag``, a ROS 2 bag folder
(sqlite3 or MCAP storage) or a single ``.mcap``/``.db3`` file, read with ``rosbags`` (no ROS install).

Every message on the IMU topic is either a sample or a reject with a reason, so
``n_samples + n_rejects == n_lines``, where a "line" is a message: ``samples.line`` and ``rejects.line``
hold its 1-based index among the topic's messages, in the bag's order.

Messages are read chunk by chunk (MCAP through :mod:`allanflow.ingest.mcap_chunks`, ROS 1 through
:mod:`allanflow.ingest.ros1_chunks`, anything else through rosbags' message loop) and decoded in batches with
numpy (:mod:`allanflow.ingest.imu_messages`). Memory is bounded by the batch size, whatever the bag's length.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from allanflow import errors
from allanflow.errors import IngestError
from allanflow.ingest.imu_messages import (
    ACCEL,
    ACCEL_COV,
    GYRO,
    GYRO_COV,
    IMU_TYPE,
    LOST,
    MALFORMED,
    Decoded,
    concat,
    decode_batch,
    decode_chunk,
    empty_decoded,
    reference_decoder,
)

BATCH_MESSAGES = 1 << 16  # messages decoded together
FRAME_ROWS = 1 << 20  # samples handed on together
NO_DATA = -1.0  # covariance[0] == -1: "no estimate of this quantity" (sensor_msgs/Imu)
_NEVER = np.iinfo(np.int64).min
ACCEL_NO_DATA, GYRO_NO_DATA, ACCEL_NAN, GYRO_NAN, ZERO, FAR, BACKWARDS, REPEATED = range(3, 11)  # after MALFORMED, LOST


# --- opening a bag and choosing the topic -------------------------------------------------------------


def open_bag(path: Path):
    """An open ``AnyReader`` on a ROS 1 .bag, a ROS 2 bag folder or a single .mcap/.db3 file."""
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise IngestError(f"{path}: cannot read (no such file or folder)")
    reader = AnyReader([path])
    reader.open()
    return reader


def storage_of(path: Path, reader) -> str:
    if not reader.is2:
        return "ros1 bag"
    if path.is_dir():
        found = {p.suffix for p in path.iterdir()}
        return "ros2 bag (mcap)" if ".mcap" in found else "ros2 bag (sqlite3)"
    return "ros2 bag (mcap)" if path.suffix == ".mcap" else "ros2 bag (sqlite3)"


def choose_topic(topics: dict, wanted: str | None, path: Path) -> str:
    """The IMU topic: the configured one, else the only sensor_msgs/msg/Imu topic of the bag."""
    listing = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items())) or "none"
    if wanted is not None:
        if wanted not in topics:
            raise IngestError(f"{path}: no topic {wanted!r} (sensor's topic:); the bag has {listing}")
        if topics[wanted].msgtype != IMU_TYPE:
            raise IngestError(f"{path}: topic {wanted!r} is {topics[wanted].msgtype}, expected {IMU_TYPE}")
        return wanted
    imu = sorted(name for name, info in topics.items() if info.msgtype == IMU_TYPE)
    if len(imu) == 1:
        return imu[0]
    if not imu:
        raise IngestError(f"{path}: no {IMU_TYPE} topic; the bag has {listing}")
    raise IngestError(f"{path}: {len(imu)} {IMU_TYPE} topics ({', '.join(imu)}): set the sensor's topic:")


def decoded_batches(reader, topic: str, reference: Callable) -> Iterator[tuple[Decoded, np.ndarray]]:
    """(decoded messages, receive times in ns) of the topic in the bag's order, about BATCH_MESSAGES at
    a time: chunk by chunk with numpy for plain MCAP, else through ``rosbags``' message loop."""
    from allanflow.ingest import mcap_chunks

    fast = mcap_chunks.storages(reader, topic)
    if fast is None:
        connections = [c for c in reader.connections if c.topic == topic]
        read = 0
        for raw, receive in message_batches(reader, connections):
            read += len(raw)
            yield decode_batch(raw, reader.is2, reference), np.asarray(receive, dtype=np.int64)
        missing = sum(c.msgcount for c in connections) - read
        if missing > 0:  # where they were is unknown: they are counted after the last message read
            yield empty_decoded(missing, LOST), np.zeros(missing, dtype=np.int64)
        return
    chunks = (
        (
            mcap_chunks.chunk_messages(mcap_chunks.chunk_bytes(part, chunk), channels),
            sum(chunk.channel_count.get(i, 0) for i in channels),
        )
        for part, channels, chunks in fast
        for chunk in chunks
    )
    yield from chunked_batches(chunks, reference, ros2=True)


def ros1_batches(bag, topic: str, chunks: list, bio) -> Iterator[tuple[Decoded, np.ndarray]]:
    """(decoded messages, receive times) of a ROS 1 bag's topic through :mod:`allanflow.ingest.ros1_chunks`."""
    from allanflow.ingest import ros1_chunks

    ids = {cid for cid, conn in bag.connections.items() if conn.topic == topic}
    conn = bag.connections[min(ids)]
    reference = reference_decoder(ros1_chunks.Reference(conn.msgdef, conn.msgtype))
    pieces = (
        (
            ros1_chunks.chunk_messages(ros1_chunks.chunk_bytes(bag, chunk, bio), ids),
            sum(chunk.counts.get(i, 0) for i in ids),
        )
        for chunk in chunks
    )
    yield from chunked_batches(pieces, reference, ros2=False)


def chunked_batches(chunks, reference: Callable, ros2: bool) -> Iterator[tuple[Decoded, np.ndarray]]:
    """Chunks given as (their message pieces, the count the bag's index gives them) -> batches of about
    BATCH_MESSAGES decoded messages and their receive times."""
    pending: list[tuple[Decoded, np.ndarray]] = []
    for pieces, expected in chunks:
        pending.append(decode_chunk(pieces, reference, expected, ros2))
        if sum(p[1].size for p in pending) >= BATCH_MESSAGES:
            yield concat(pending)
            pending = []
    if pending:
        yield concat(pending)


def message_batches(reader, connections) -> Iterator[tuple[list[bytes], list[int]]]:
    """(serialized messages, receive times in ns) of the given connections, BATCH_MESSAGES at a time."""
    raw: list[bytes] = []
    receive: list[int] = []
    messages = reader.readers[0].messages if len(reader.readers) == 1 else reader.messages  # no merge of one
    for _, timestamp, data in messages(connections=connections):
        raw.append(data)
        receive.append(timestamp)
        if len(raw) == BATCH_MESSAGES:
            yield raw, receive
            raw, receive = [], []
    if raw:
        yield raw, receive


# --- samples and rejects --------------------------------------------------------------------------------


@dataclass
class _Stream:
    """The accounting carried from batch to batch: message count, the latest usable time, the time
    origin, whether the bag has gyro data, samples waiting to be handed on, and the events."""

    time_source: str
    n_messages: int = 0
    latest_ns: int = _NEVER
    origin_ns: int | None = None
    gyro: bool | None = None
    offset_ns: int | None = None  # usual header stamp - receive time
    pending: list[dict] = field(default_factory=list)
    pending_rows: int = 0
    n_samples: int = 0
    n_rejects: int = 0
    first_reject: tuple[int, str, str] | None = None
    backwards: list[int] = field(default_factory=list)
    repeats: list[int] = field(default_factory=list)
    steps: list[tuple[float, int]] = field(default_factory=list)
    t_last: float | None = None


STAMP_SLACK_NS = 5_000_000_000  # a header stamp this far off the receive clock's usual offset is not believed


def _reasons(decoded: Decoded, time_ns: np.ndarray, receive_ns: np.ndarray, stream: _Stream) -> np.ndarray:
    """Reason code per message (0: a sample; see reason_texts). Updates the carried time state."""
    f = decoded.floats
    gyro_no_data = f[:, GYRO_COV] == NO_DATA
    if stream.gyro is None:  # a bag whose IMU does not measure rates says so in (most of) its first batch
        read = decoded.damage == 0
        stream.gyro = bool(np.mean(gyro_no_data[read]) < 0.5) if read.any() else True
    code = np.zeros(f.shape[0], dtype=np.int8)
    code[:] = decoded.damage
    tests = {
        ACCEL_NO_DATA: f[:, ACCEL_COV] == NO_DATA,
        GYRO_NO_DATA: gyro_no_data & stream.gyro,
        ACCEL_NAN: ~np.isfinite(f[:, ACCEL : ACCEL + 3]).all(axis=1),
        GYRO_NAN: ~np.isfinite(f[:, GYRO : GYRO + 3]).all(axis=1) & stream.gyro,
        ZERO: time_ns == 0,
    }
    for number, failed in tests.items():
        code[(code == 0) & failed] = number
    if stream.time_source == "header":
        _far_stamps(code, time_ns - receive_ns, stream)
    usable = np.where(code == 0, time_ns, _NEVER)
    before = np.maximum.accumulate(np.concatenate([[stream.latest_ns], usable]))[:-1]
    code[(code == 0) & (usable < before)] = BACKWARDS
    code[(code == 0) & (usable == before)] = REPEATED
    stream.latest_ns = int(max(stream.latest_ns, usable.max(initial=_NEVER)))
    return code


def _far_stamps(code: np.ndarray, offset_ns: np.ndarray, stream: _Stream) -> None:
    """Mark stamps far off the usual offset between the stamps and the receive clock: one stamp in the
    far future would otherwise make every later message "backwards". The usual offset is the median of
    the previous batch's (a clock step is followed after one batch)."""
    ok = code == 0
    if not ok.any():
        return
    if stream.offset_ns is None:
        stream.offset_ns = int(np.median(offset_ns[ok]))
    code[ok & (np.abs(offset_ns - stream.offset_ns) > STAMP_SLACK_NS)] = FAR
    stream.offset_ns = int(np.median(offset_ns[ok]))


def reason_texts(time_name: str) -> dict[int, str]:
    """The reject reason of each code, for the time source's name (header.stamp or receive time)."""
    return {
        MALFORMED: "malformed Imu message",
        LOST: "unreadable: counted by the bag's index, not readable from its data (damaged bag)",
        ACCEL_NO_DATA: "linear_acceleration_covariance[0] = -1 (no acceleration data)",
        GYRO_NO_DATA: "angular_velocity_covariance[0] = -1 (no angular velocity data)",
        ACCEL_NAN: "linear_acceleration not finite",
        GYRO_NAN: "angular_velocity not finite",
        ZERO: f"{time_name} is zero"
        + (" (time_source: receive uses the receive time)" if time_name == "header.stamp" else ""),
        FAR: f"{time_name} more than {STAMP_SLACK_NS / 1e9:g} s off the receive clock (usual offset)",
        BACKWARDS: f"{time_name} went backwards",
        REPEATED: f"repeated {time_name}",
    }


def _reject_text(code: int, stamp_ns: int, receive_ns: int) -> str:
    """A reject's text column: the message's two times, exact to the nanosecond."""
    if code == LOST:
        return ""
    return (
        f"stamp {stamp_ns // 10**9}.{stamp_ns % 10**9:09d} s, received {receive_ns // 10**9}.{receive_ns % 10**9:09d} s"
    )


def _feed(stream: _Stream, decoded: Decoded, receive_ns: np.ndarray, on_samples, on_rejects) -> None:
    time_ns = decoded.stamp_ns if stream.time_source == "header" else receive_ns
    code = _reasons(decoded, time_ns, receive_ns, stream)
    index = stream.n_messages + 1 + np.arange(code.size)
    stream.n_messages += code.size
    _reject(stream, decoded, receive_ns, code, index, on_rejects)
    kept = code == 0
    if not kept.any():
        return
    if stream.origin_ns is None:
        stream.origin_ns = int(time_ns[kept][0])
    t = (time_ns[kept] - stream.origin_ns) / 1e9
    steps = np.diff(t if stream.t_last is None else np.concatenate([[stream.t_last], t]))
    if steps.size:
        stream.steps.append((float(np.median(steps)), steps.size))
    stream.t_last = float(t[-1])
    columns = {"t": t} | {a: decoded.floats[kept, ACCEL + k] for k, a in enumerate(("ax", "ay", "az"))}
    if stream.gyro:
        columns |= {a: decoded.floats[kept, GYRO + k] for k, a in enumerate(("gx", "gy", "gz"))}
    stream.pending.append(columns | {"line": index[kept]})
    stream.pending_rows += t.size
    stream.n_samples += t.size
    if stream.pending_rows >= FRAME_ROWS:
        _flush(stream, on_samples)


def _reject(stream: _Stream, decoded: Decoded, receive_ns, code, index, on_rejects) -> None:
    bad = np.flatnonzero(code)
    if not bad.size:
        return
    texts = reason_texts("header.stamp" if stream.time_source == "header" else "receive time")
    rows = [
        (int(index[i]), texts[code[i]], _reject_text(code[i], int(decoded.stamp_ns[i]), int(receive_ns[i])))
        for i in bad.tolist()
    ]
    stream.backwards += index[bad[code[bad] == BACKWARDS]].tolist()
    stream.repeats += index[bad[code[bad] == REPEATED]].tolist()
    stream.n_rejects += len(rows)
    stream.first_reject = stream.first_reject or rows[0]
    on_rejects(rows)


def _flush(stream: _Stream, on_samples) -> None:
    if not stream.pending:
        return
    names = stream.pending[0].keys()
    on_samples(pl.DataFrame({name: np.concatenate([part[name] for part in stream.pending]) for name in names}))
    stream.pending, stream.pending_rows = [], 0


def ingest_stream(path: str | Path, sensor: dict, on_samples, on_rejects) -> dict:
    """Read the sensor's IMU topic of a bag, handing samples (DataFrames of t, ax.., gx.., line) to
    ``on_samples`` and rejects (message index, reason, text) to ``on_rejects``; returns the metadata in
    the keys of the text formats' ingest."""
    path = Path(path)
    broken = _library_errors()
    stream = _Stream(sensor.get("time_source", "header"))
    written = _Outputs(on_samples, on_rejects)
    with _source(path, sensor, broken) as (topic, dialect, batches):
        try:
            for decoded, receive in batches:
                _feed(stream, decoded, receive, written.samples, written.rejects)
        except broken as err:
            if written.failed or machine_fault(err):
                raise
            raise IngestError(
                f"{path}: broken bag after message {stream.n_messages} of {topic} ({' '.join(str(err).split())[:200]})"
            ) from None
        _flush(stream, on_samples)
    return _meta(path, sensor, stream, topic, dialect)


def check_bag(path: str | Path, sensor: dict) -> list[str]:
    """Raise the IngestError ingest would raise on the sensor's topic (not in the bag, not an Imu topic,
    or no ``topic:`` where the bag has none or several), from the bag's index alone: no message is read.
    A bag that cannot be opened is a note, as a text log not written yet is: a bag being recorded gets
    its index when it is closed."""
    from allanflow.ingest import ros1_chunks

    path = Path(path)
    bag = ros1_chunks.open_bag(path) if path.suffix == ".bag" and path.is_file() else None
    if bag is not None:
        choose_topic(bag.topics, sensor.get("topic"), path)
        return []
    try:
        reader = open_bag(path)
    except _library_errors() as err:
        if machine_fault(err):
            raise
        why = " ".join(str(err).split())[:200]
        return [f"cannot read it as a ROS bag yet ({why}); a bag still being recorded is read once it is closed"]
    try:
        choose_topic(reader.topics, sensor.get("topic"), path)
    finally:
        reader.close()
    return []


class _Outputs:
    """The stage's writers, remembering whether one failed: what goes wrong while writing (a full disk,
    a file size limit) is never the bag's fault, whatever the error's type."""

    def __init__(self, on_samples, on_rejects) -> None:
        self.on_samples, self.on_rejects, self.failed = on_samples, on_rejects, False

    def samples(self, frame) -> None:
        self._call(self.on_samples, frame)

    def rejects(self, rows) -> None:
        self._call(self.on_rejects, rows)

    def _call(self, write, value) -> None:
        try:
            write(value)
        except BaseException:
            self.failed = True
            raise


def machine_fault(err: BaseException) -> bool:
    """Whether a reader's error is the machine's (:func:`allanflow.errors.machine_fault`, or sqlite out of
    memory or temporary space): the job then fails and a rerun, once it is fixed, reads the bag."""
    import apsw

    return errors.machine_fault(err) or isinstance(err, apsw.NoMemError | apsw.FullError)


@contextmanager
def _source(path: Path, sensor: dict, broken: tuple):
    """(topic, dialect, batches) of the bag: ROS 1 through ros1fast where it applies, everything else
    through rosbags' AnyReader (MCAP storage then through mcapfast)."""
    from allanflow.ingest import ros1_chunks

    bag = ros1_chunks.open_bag(path) if path.suffix == ".bag" and path.is_file() else None
    if bag is not None:
        topic = choose_topic(bag.topics, sensor.get("topic"), path)
        chunks = ros1_chunks.chunks_of(bag, topic)
        if chunks is not None:
            with open(path, "rb") as bio:
                yield topic, "ros1 bag", ros1_batches(bag, topic, chunks, bio)
            return
    try:
        reader = open_bag(path)
    except broken as err:
        if machine_fault(err):
            raise
        raise IngestError(f"{path}: cannot read as a ROS bag ({' '.join(str(err).split())[:200]})") from None
    try:
        topic = choose_topic(reader.topics, sensor.get("topic"), path)
        yield topic, storage_of(path, reader), decoded_batches(reader, topic, reference_decoder(reader))
    finally:
        reader.close()


def _library_errors() -> tuple[type[Exception], ...]:
    """What rosbags and its storage libraries raise on a damaged or unreadable bag."""
    import apsw
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.typesys import TypesysError

    return (AnyReaderError, Ros1Error, Ros2Error, TypesysError, apsw.Error, OSError, EOFError, ValueError)


def _meta(path: Path, sensor: dict, stream: _Stream, topic: str, dialect: str) -> dict:
    from allanflow.stats.robust import weighted_median

    if stream.n_samples == 0:
        detail = (
            f" (first reject, message {stream.first_reject[0]}: {stream.first_reject[1]})"
            if stream.first_reject
            else ""
        )
        raise IngestError(f"{path}: none of the {stream.n_messages} messages on {topic} is a usable sample{detail}")
    rate_hz = 1.0 / weighted_median(*zip(*stream.steps)) if stream.steps else None
    return {
        "format": "rosbag",
        "file": str(path),
        "dialect": dialect,
        "encoding": "ROS 2 CDR" if dialect.startswith("ros2") else "ROS 1 serialization",
        "topic": topic,
        "clock": "header.stamp" if stream.time_source == "header" else "receive time",
        "accel_unit_in": "m/s^2",
        "rate_hz": rate_hz,
        "rate_hz_config": sensor.get("rate_hz"),
        "duration_s": stream.t_last or 0.0,
        "discontinuities": {"wraps": [], "resets": [], "backwards": stream.backwards, "repeats": stream.repeats},
        "channels": ["ax", "ay", "az"] + (["gx", "gy", "gz"] if stream.gyro else []),
        "n_lines": stream.n_messages,
        "n_recognised": 0,
        "n_samples": stream.n_samples,
        "n_rejects": stream.n_rejects,
    }
