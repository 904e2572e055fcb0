"""The line-accounting table engine behind ingest: raw bytes -> lines -> samples or rejects.

Every line of a file is a sample, a reject (with a reason) or a recognised non-data line. Clean,
delimited files take a fast path: polars parses every line after the header in one go (one row per
line, blank lines included, so row k is line first + k + 1) and only the lines that do not parse
cleanly go through the per-line classifier, which gives each its reason. Other layouts (whitespace
separated, prefixed lines, non-UTF-8 text) go through the per-line classifier entirely.
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import stat
import zlib
from array import array
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import polars as pl
from numpy.lib.stride_tricks import sliding_window_view

from allanflow.errors import IngestError

MAX_REJECT_TEXT = 200
HEAD_LINES = 5000
HEAD_BYTES = 1 << 20
TAIL_LINES = 100  # lines near the end of a chunk found by searching back


CHUNK_BYTES = 16 << 20  # bytes of text per chunk: enough for polars to use both cores, and small enough
# for the buffers of one chunk to be reused for the next (glibc maps a block above 32 MB afresh each time)
CHUNK_LINES = 1 << 20  # lines per chunk at most: a chunk's per-line bookkeeping stays bounded
READ_BYTES = 1 << 20  # bytes read at a time (at most the line limit, so a long line is seen growing)
MAX_LINE_BYTES = 1 << 20  # default of limits.max_line_bytes: a longer line is rejected unread
GZIP_MAGIC = b"\x1f\x8b"
GZIP_READ_BYTES = 1 << 18  # compressed bytes read at a time
GZIP_TEXT_BYTES = 1 << 20  # text inflated at a time at most
# An over-long line is replaced in the stream by this marker, its length and its first bytes (NUL
# bytes cannot be part of a text line, so the marker never meets real data).
TOO_LONG = b"\x00too-long\x00"
TOO_LONG_PREFIX = "line too long"  # the start of such a line's reject reason
# A gzip stream that breaks off without its end marker (a capture stopped mid-write) ends the text there:
# the line it broke off in, whole or not, is replaced by this marker and its first bytes (perhaps none).
TRUNCATED = b"\x00truncated\x00"
TRUNCATED_PREFIX = "the gzip stream breaks off here"  # the start of that line's reject reason
HEAD_TEXT = 4 * MAX_REJECT_TEXT  # bytes of an over-long line kept for its reject's text


def open_raw(path: str | Path):
    """A binary stream of the raw file's text (gunzipped when it starts with the gzip magic).

    Opened without blocking and refused unless it is a regular file, so a FIFO or a device put in
    place of the log after the DAG was built cannot hang the stage. A file that cannot be opened
    (permissions, gone) raises its OSError: the job fails and a rerun, once fixed, reads it.
    """
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # not readable: a fault of the setup, not of the data
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = "a directory" if stat.S_ISDIR(mode) else ("a FIFO" if stat.S_ISFIFO(mode) else "not a regular file")
        raise IngestError(f"{path}: {kind}, expected a regular file")
    os.set_blocking(fd, True)
    handle = os.fdopen(fd, "rb")
    compressed = handle.read(2) == GZIP_MAGIC
    handle.seek(0)
    stream = _Gunzipped(handle) if compressed else handle
    head = _read(stream, 4, path, started=False)
    stream.seek(0)
    codec = wide_text_codec(head)
    return _Utf8Stream(stream, codec) if codec else stream


class _Gunzipped:
    """The text of a gzip file (one member or several, as the serial capture writes), inflated with
    zlib, which checks each member's CRC and length. Where the file ends inside a member (a capture
    stopped mid-write), the reads return the text inflated up to there, then one raises EOFError;
    bytes that are no gzip member raise zlib.error. Closing it closes the file."""

    def __init__(self, handle) -> None:
        self.handle = handle
        self.seek(0)

    def seek(self, offset: int) -> None:
        """Back to the start (``offset`` 0, the only one a text stream needs)."""
        if offset:
            raise ValueError("a gzip stream is only rewound")
        self.handle.seek(0)
        self.member = zlib.decompressobj(wbits=31)  # 31: a gzip header and trailer
        self.leftover = b""  # input not yet inflated: of this member, or after its end
        self.text = bytearray()
        self.ended = self.broken = False

    def read(self, size: int) -> bytes:
        while len(self.text) < size and not self.ended:
            self._inflate()
        if self.broken and not self.text:
            raise EOFError("the file ends inside a gzip member, before its end marker")
        part = bytes(self.text[:size])
        del self.text[:size]
        return part

    def _inflate(self) -> None:
        """Inflate at most GZIP_TEXT_BYTES more of the text (a gzip bomb is never held whole)."""
        data = self.leftover or self.handle.read(GZIP_READ_BYTES)
        if not data:
            self.ended = True
            self.broken = not self.member.eof
            return
        if self.member.eof:  # the member is whole: the next starts after any zero padding
            data = data.lstrip(b"\0")
            self.leftover = b""
            if not data:
                return
            self.member = zlib.decompressobj(wbits=31)
        self.text += self.member.decompress(data, GZIP_TEXT_BYTES)
        self.leftover = self.member.unused_data if self.member.eof else self.member.unconsumed_tail

    def close(self) -> None:
        self.handle.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# byte-order marks of the wide Unicode encodings (Windows tools write UTF-16 LE with one), longest first
WIDE_BOMS = (
    (b"\xff\xfe\x00\x00", "utf-32"),
    (b"\x00\x00\xfe\xff", "utf-32"),
    (b"\xff\xfe", "utf-16"),
    (b"\xfe\xff", "utf-16"),
)


def wide_text_codec(head: bytes) -> str | None:
    """The codec ("utf-16" or "utf-32") of a text that starts with that encoding's byte-order mark."""
    return next((codec for bom, codec in WIDE_BOMS if head.startswith(bom)), None)


class _Utf8Stream:
    """A UTF-16 or UTF-32 stream (byte-order mark first) read as UTF-8: the line engine sees the same
    lines, in the same order and count, as in the UTF-8 file a converter would write. Code units that
    are no character (a lone surrogate) become U+FFFD, so their line is a reject rather than a fault."""

    def __init__(self, stream, codec: str) -> None:
        import codecs

        self.stream, self.codec = stream, codec
        self.decoder = codecs.getincrementaldecoder(codec)(errors="replace")

    def read(self, size: int) -> bytes:
        while True:
            raw = self.stream.read(size)
            text = self.decoder.decode(raw, final=not raw)
            if text or not raw:
                return text.encode("utf-8")

    def close(self) -> None:
        self.stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_pieces(
    path: str | Path, chunk_bytes: int | None = None, max_line_bytes: int | None = None
) -> Iterator[tuple[bytes, np.ndarray]]:
    """The file's text in pieces of at most about ``chunk_bytes`` and CHUNK_LINES lines that each end at
    a line end, so memory stays bounded whatever the file holds; each with the offsets of its LF bytes
    (found a read at a time, while the block is in the processor's cache: several times faster than one
    pass over the piece, and on the reading thread).

    A piece ends after an LF, or after a CR that is not followed by LF, so a CRLF pair is never split.
    A line longer than ``max_line_bytes`` is never held: it becomes a TOO_LONG marker line with its
    length and first bytes (:func:`marker_reason` reads it back). A gzip stream that breaks off after
    some text ends there: its unfinished last line becomes a TRUNCATED marker line.
    """
    path, chunk_bytes, limit = (
        Path(path),
        chunk_bytes or CHUNK_BYTES,
        max_line_bytes or MAX_LINE_BYTES,
    )
    read_bytes = min(READ_BYTES, limit, chunk_bytes)  # a line crossing a read boundary is the only one that can be long
    stream = open_raw(path)
    pending = bytearray()
    tail = 0  # bytes of the unfinished line at the end of pending
    n_lines = 0  # line ends (LF and CR) read since the last piece: the CHUNK_LINES cap
    lf_offsets: list[np.ndarray] = []  # of the LF in pending (never in its unfinished line: an LF ends one)
    long_line: list | None = None  # [first bytes, length so far] of a line being skipped
    held_cr = False  # the last block ended with a CR, which ends a line unless an LF comes next
    with stream:
        started = False  # whether any text was read
        while block := _read(stream, read_bytes, path, started):
            started = True
            if held_cr and block[:1] != b"\n":
                tail = 0  # that CR ended the line: no line is unfinished
            held_cr = False
            start = 0
            end = _first_line_end(block)
            if long_line is not None or tail + (end if end >= 0 else len(block)) > limit:
                if long_line is None:  # the unfinished line has just grown past the limit
                    head = bytes(pending[len(pending) - tail :][:HEAD_TEXT]) if tail else b""
                    head += block[: (end if end >= 0 else len(block))][: HEAD_TEXT - len(head)]
                    long_line = [head, tail]
                    del pending[len(pending) - tail :]
                    tail = 0
                if end < 0:
                    long_line[1] += len(block)
                    continue
                pending += _too_long_line(long_line[0], long_line[1] + end)
                long_line, start = None, end
            lf = np.flatnonzero(np.frombuffer(block, dtype=np.uint8, offset=start) == 10)
            lf_offsets.append(lf + len(pending))
            pending += memoryview(block)[start:]
            has_cr = block.find(b"\r", start) >= 0
            n_lines += lf.size + (count_byte(block, 13, start) if has_cr else 0)
            last = _last_line_end(block, start, has_cr)
            tail = len(block) - start - last if last else tail + len(block) - start
            held_cr = block.endswith(b"\r")
            if (len(pending) >= chunk_bytes or n_lines >= CHUNK_LINES) and len(pending) > tail:
                yield _take(pending, len(pending) - tail, lf_offsets)
                n_lines = 0
        if held_cr:
            tail = 0  # the text's last byte, a CR, ends its last line
        if block is None:  # the gzip stream broke off: its unfinished line, whole or not, is not data
            head = long_line[0] if long_line is not None else bytes(pending[len(pending) - tail :][:HEAD_TEXT])
            del pending[len(pending) - tail :]
            pending += TRUNCATED + head
        elif long_line is not None:
            pending += _too_long_line(long_line[0], long_line[1])
        if pending:
            yield _take(pending, len(pending), lf_offsets)


def count_byte(data: bytes, value: int, start: int = 0) -> int:
    """How often the byte ``value`` occurs in ``data[start:]`` (vectorised: several times bytes.count),
    READ_BYTES at a time so that each comparison's result stays in the processor's cache.

    Parameters
    ----------
    data : bytes
        The text.
    value : int
        The byte (0-255).
    start : int
        The offset (bytes) counting starts at.

    Returns
    -------
    int
        The count.
    """
    view = np.frombuffer(data, dtype=np.uint8, offset=start)
    return sum(int(np.count_nonzero(view[at : at + READ_BYTES] == value)) for at in range(0, view.size, READ_BYTES))


def _byte_offsets(data: bytes, value: int) -> np.ndarray:
    """The offsets of the byte ``value`` in ``data``, found READ_BYTES at a time (see :func:`count_byte`)."""
    return _offsets_where(data, lambda block: block == value)


def _offsets_where(data: bytes, test) -> np.ndarray:
    """The offsets of the bytes of ``data`` where ``test`` (of a uint8 array, elementwise) holds, tested
    READ_BYTES at a time."""
    view = np.frombuffer(data, dtype=np.uint8)
    parts = [np.flatnonzero(test(view[at : at + READ_BYTES])) + at for at in range(0, view.size, READ_BYTES)]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def _take(pending: bytearray, cut: int, lf_offsets: list[np.ndarray]) -> tuple[bytes, np.ndarray]:
    """The first ``cut`` bytes of ``pending``, removed from it (one copy), and the offsets of their LF
    (all of ``lf_offsets``, which is emptied: the bytes past ``cut`` are an unfinished line)."""
    with memoryview(pending) as view, view[:cut] as head:
        piece = bytes(head)
    del pending[:cut]
    offsets = np.concatenate(lf_offsets) if lf_offsets else np.zeros(0, dtype=np.int64)
    lf_offsets.clear()
    return piece, offsets


@contextlib.contextmanager
def read_ahead(items: Iterator, ahead: int = 1) -> Iterator[Iterator]:
    """``items`` produced on a thread ``ahead`` of the consumer (``with read_ahead(items) as produced``):
    reading and counting the next piece of a file overlaps the work on this one (file reads and gunzip
    release the GIL). An exception raised while producing an item is raised where that item would have
    come. However the block ends, the thread has stopped and ``items`` is closed when it is left: a
    generator holding the thread would be finalized by the garbage collector, at any moment and in any
    thread, and its wait for the thread can deadlock with a thread being started."""
    done = object()
    pool = ThreadPoolExecutor(max_workers=1)

    def produced() -> Iterator:
        queued = deque(pool.submit(next, items, done) for _ in range(ahead))
        while (item := queued.popleft().result()) is not done:
            queued.append(pool.submit(next, items, done))
            yield item

    try:
        yield produced()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if hasattr(items, "close"):
            items.close()


@contextlib.contextmanager
def mapped_ahead(function, items: Iterator, workers: int = 2) -> Iterator[Iterator]:
    """``(item, function(item))`` for each of ``items``, in order, with up to ``workers`` calls running at
    once on threads (``with mapped_ahead(parse, stores) as parsed``): polars' reading of one piece of a
    file (which releases the GIL) overlaps the Python and numpy work on another, so that every core
    stays busy. ``items`` is iterated on the consumer's thread. An exception raised by a call, or by
    ``items``, is raised where its item would have come: after the results of every item before it.
    However the block ends, the threads have stopped when it is left."""
    pool = ThreadPoolExecutor(max_workers=workers)
    running: deque = deque()  # (item, its call), in order

    def finished() -> tuple:
        item, call = running.popleft()
        return item, call.result()

    def produced() -> Iterator:
        pending = iter(items)
        while True:
            try:
                item = next(pending)
            except StopIteration:
                break
            except Exception:
                while running:
                    yield finished()
                raise
            running.append((item, pool.submit(function, item)))
            del item  # held by ``running`` until it is handed out, and by the consumer after
            if len(running) == workers:
                yield finished()
        while running:
            yield finished()

    results = produced()
    try:
        yield results
    finally:
        results.close()
        running.clear()
        pool.shutdown(wait=True, cancel_futures=True)


def _read(stream, size: int, path: Path, started: bool) -> bytes | None:
    """The next block of the stream; None where a gzip stream breaks off without its end marker once
    some text was read (``started``; before any, the file is broken)."""
    try:
        return stream.read(size)
    except EOFError as err:
        if not started:
            raise IngestError(f"{path}: broken gzip stream ({err})") from None
        return None
    except zlib.error as err:
        raise IngestError(f"{path}: broken gzip stream ({err})") from None


def _first_line_end(block: bytes) -> int:
    """Index of the first LF or CR of ``block`` (-1 when there is none)."""
    lf, cr = block.find(b"\n"), block.find(b"\r")
    return min(lf, cr) if lf >= 0 and cr >= 0 else max(lf, cr)


def _too_long_line(head: bytes, length: int) -> bytes:
    return TOO_LONG + b"%d\x00" % length + head


def marker_reason(raw: bytes) -> str | None:
    """The reject reason of a line the reader replaced by a marker, an over-long line (TOO_LONG) or the
    line a truncated gzip stream broke off in (TRUNCATED); None for any other line."""
    if raw.startswith(TOO_LONG):
        length = int(raw[len(TOO_LONG) :].split(b"\x00", 1)[0])
        return f"{TOO_LONG_PREFIX} ({length:,} bytes; limits.max_line_bytes)"
    if raw.startswith(TRUNCATED):
        return f"{TRUNCATED_PREFIX}, without its end marker (a truncated file): this line may be cut short"
    return None


def reject_text(raw: bytes, text: str | None) -> str:
    """A rejected line as it goes into rejects.csv: its printable start (a marker line's first bytes)."""
    if raw.startswith(TOO_LONG):
        return printable(raw[len(TOO_LONG) :].split(b"\x00", 1)[1])
    if raw.startswith(TRUNCATED):
        return printable(raw[len(TRUNCATED) :])
    return printable(text if text is not None else raw)


def _last_line_end(data: bytes, start: int = 0, has_cr: bool = True) -> int:
    """Offset (from ``start``) just past the last complete line end of ``data[start:]`` (0 when there is
    none); ``has_cr``: whether that part holds a CR at all."""
    lf = max(data.rfind(b"\n", start) + 1 - start, 0)
    if not has_cr:
        return lf
    cr = data.rfind(b"\r", start + lf, len(data) - 1) + 1  # a lone CR after the last LF, not the final byte
    return max(lf, cr - start if cr else 0)


def _crlf_pairs(data: bytes, lf: np.ndarray) -> np.ndarray | None:
    """Per LF at the offsets ``lf`` of ``data``, whether a CR comes right before it, when every CR of
    ``data`` does so (the line ends of a Windows file); None when a CR ends a line of its own."""
    view = np.frombuffer(data, dtype=np.uint8)
    after_cr = (view[np.maximum(lf - 1, 0)] == 13) & (lf > 0)
    return after_cr if count_byte(data, 13) == np.count_nonzero(after_cr) else None


def _lf_line_ends(data: bytes, crlf_only: bool) -> bytes:
    """``data`` with its CRLF and lone CR line ends as LF; ``crlf_only``: every CR is part of a CRLF pair,
    so the CRs are deleted (one pass, about twice as fast as replacing the pairs)."""
    if crlf_only:
        return data.translate(None, b"\r")
    return data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")


class LineStore:
    """The lines of a text file (BOM removed, LF/CRLF/CR all ending a line), indexed without copying.

    Given the offsets of its LF bytes (as the reader finds them), every line's offsets are known at once,
    and a file whose line ends are all CRLF keeps its bytes (polars reads them as they are; a line's
    text ends before its CR). Otherwise CR and CRLF become LF, the line count is a plain byte count and
    the offsets of every line are only computed when a line past the first HEAD_BYTES is asked for.
    """

    def __init__(
        self,
        data: bytes,
        encoding: str = "utf-8",
        strip_bom: bool = True,
        line_ends: np.ndarray | None = None,
    ) -> None:
        """``line_ends``: the offsets of the LF bytes in ``data`` when the reader knows them."""
        if strip_bom and data.startswith(b"\xef\xbb\xbf"):
            data = data[3:]
            line_ends = None if line_ends is None else line_ends - 3
        after_cr = None  # per LF, whether a CR comes before it, when every CR does so (CRLF line ends)
        if b"\r" in data:
            after_cr = _crlf_pairs(data, _byte_offsets(data, 10) if line_ends is None else line_ends)
            if after_cr is None or line_ends is None:  # a lone CR, or no offsets from the reader: LF ends
                data, line_ends = _lf_line_ends(data, crlf_only=after_cr is not None), None
                after_cr = None
        self.data = data
        self.encoding = encoding
        if line_ends is None:
            self.n_lines = count_byte(data, 10) + (1 if data and not data.endswith(b"\n") else 0)
            self._starts, self._ends = self._offsets(data[:HEAD_BYTES])
            self._complete = len(data) <= HEAD_BYTES
            return
        self._starts, self._ends = self._offsets(data, line_ends, after_cr)
        self.n_lines = self._ends.size
        self._complete = True

    @staticmethod
    def _offsets(
        data: bytes, ends: np.ndarray | None = None, after_cr: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The offsets where each line starts and ends (its LF, or the end of ``data``); ``ends``: the LF's;
        ``after_cr``: per LF, whether a CR before it ends the line's text."""
        if ends is None:
            ends = _byte_offsets(data, 10)
        starts = np.concatenate([[0], ends + 1]) if ends.size else np.zeros(1, dtype=np.int64)
        if after_cr is not None:
            ends = ends - after_cr
        if data and not data.endswith(b"\n"):
            ends = np.append(ends, len(data))
        else:
            starts = starts[:-1]
        return starts, ends

    def __len__(self) -> int:
        return self.n_lines

    def start(self, i: int) -> int:
        """The offset in ``data`` of line i's first byte (0-based)."""
        if i >= self._starts.size and not self._complete:
            self._starts, self._ends = self._offsets(self.data)
            self._complete = True
        return int(self._starts[i])

    def raw(self, i: int) -> bytes:
        if i >= self._ends.size - 1 and not self._complete:
            if self.n_lines - i <= TAIL_LINES:  # the last lines of a chunk: a few searches from the end
                return self._raw_from_end(i)
            self._starts, self._ends = self._offsets(self.data)
            self._complete = True
        return self.data[self._starts[i] : self._ends[i]]

    def line_ends(self) -> np.ndarray:
        """Where each line's text ends in ``data``.

        Returns
        -------
        numpy.ndarray
            Per line (int64 byte offsets): where its line end starts (its CR or LF), or the end of ``data``.
        """
        if not self._complete:
            self._starts, self._ends = self._offsets(self.data)
            self._complete = True
        return self._ends

    def line_starts(self) -> np.ndarray:
        """Where each line starts in ``data`` (int64 byte offsets, one per line)."""
        self.line_ends()
        return self._starts

    def raws(self, indices: np.ndarray) -> list[bytes]:
        """The lines at ``indices``, as :meth:`raw` gives them, looked up in one go.

        Parameters
        ----------
        indices : numpy.ndarray
            0-based line indices (int).

        Returns
        -------
        list of bytes
            Each line's text without its line end, in the order of ``indices``.
        """
        indices = np.asarray(indices, dtype=np.int64)
        if not indices.size:
            return []
        past_head = indices[indices >= self._ends.size - 1] if not self._complete else indices[:0]
        if past_head.size and self.n_lines - int(past_head.min()) <= TAIL_LINES:
            return [self.raw(i) for i in indices.tolist()]
        if past_head.size:
            self._starts, self._ends = self._offsets(self.data)
            self._complete = True
        data = self.data
        return [data[a:b] for a, b in zip(self._starts[indices].tolist(), self._ends[indices].tolist())]

    def _raw_from_end(self, i: int) -> bytes:
        data = self.data
        end = len(data) - 1 if data.endswith(b"\n") else len(data)  # where the last line ends
        for _ in range(self.n_lines - 1 - i):
            end = data.rfind(b"\n", 0, end)
        return data[data.rfind(b"\n", 0, end) + 1 : end]

    def text(self, i: int) -> str | None:
        """Line i (0-based) decoded; None for NUL bytes or bytes invalid in the file's encoding."""
        return self.decode(self.raw(i))

    def decode(self, line: bytes) -> str | None:
        if b"\x00" in line:
            return None
        try:
            return line.decode(self.encoding)
        except UnicodeDecodeError:
            return None

    def head(self, n: int = HEAD_LINES) -> list[bytes]:
        return [
            self.raw(i)
            for i in range(
                min(
                    n,
                    len(self),
                    max(self._ends.size - 1, 0) if not self._complete else n,
                )
            )
        ]

    def choose_encoding(self, candidates: tuple[str, ...]) -> str:
        """The first candidate that decodes the most of the first lines (UTF-8 before GB18030)."""
        head = self.head()
        if _decodes(b"\n".join(head), candidates[0]):  # every line decodes: none can do better
            self.encoding = candidates[0]
            return candidates[0]
        best, best_ok = candidates[0], -1
        for enc in candidates:
            ok = sum(1 for line in head if _decodes(line, enc))
            if ok > best_ok:
                best, best_ok = enc, ok
        self.encoding = best
        return best


def _decodes(line: bytes, encoding: str) -> bool:
    try:
        line.decode(encoding)
    except UnicodeDecodeError:
        return False
    return True


_ESCAPES = {c: f"\\x{c:02x}" for c in (*range(0x20), *range(0x7F, 0xA0))}  # control characters


def printable(text: str | bytes) -> str:
    """A reject's text as it can sit in a CSV cell: control bytes escaped, at most 200 characters."""
    if isinstance(text, bytes):
        text = text[: 4 * MAX_REJECT_TEXT].decode("utf-8", errors="backslashreplace")
    text = text[:MAX_REJECT_TEXT]
    if text.isprintable():
        return text
    text = text.translate(_ESCAPES)
    if text.isprintable():
        return text[:MAX_REJECT_TEXT]
    return "".join(ch if ch.isprintable() else f"\\x{ord(ch):02x}" for ch in text)[:MAX_REJECT_TEXT]


FLOAT_LIMIT = 1e300  # a printed value beyond this (or inf) is a corrupt field, and would overflow in SI
NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
# A serial logger's host timestamp in front of the device's line: ISO 8601 or HH:MM:SS(.mmm), optionally
# in brackets, then an arrow, bar, comma, semicolon, tab or spaces.
HOST_STAMP = re.compile(
    r"^\[?(?P<stamp>\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}:\d{2}(?:\.\d+)?(?:Z|[+-]\d{2}:?\d{2})?"
    r"|\d{2}:\d{2}:\d{2}(?:\.\d{1,6})?)\]?\s*(?:->|>|\||,|;|\t|\s)\s*"
)


def host_seconds(stamp: str) -> float:
    """Seconds of a host timestamp: since the epoch for ISO 8601, since midnight for HH:MM:SS.mmm."""
    if len(stamp) > 8 and stamp[4] == "-":
        moment = datetime.fromisoformat(stamp.replace(" ", "T"))
        if moment.tzinfo is None:
            moment = moment.replace(tzinfo=UTC)
        return moment.timestamp()
    hours, minutes, seconds = stamp.split(":")
    return int(hours) * 3600 + int(minutes) * 60 + float(seconds)


class MidnightUnwrap:
    """Time-of-day stamps made continuous across midnight, chunk by chunk (a jump back of more than
    12 h is a new day)."""

    def __init__(self) -> None:
        self.days_s, self.last = 0.0, None

    def __call__(self, seconds: np.ndarray) -> np.ndarray:
        if seconds.size == 0:
            return seconds
        previous = np.concatenate([[seconds[0] if self.last is None else self.last], seconds[:-1]])
        days = self.days_s + np.cumsum(seconds - previous < -43_200.0) * 86_400.0
        self.days_s, self.last = float(days[-1]), float(seconds[-1])
        return seconds + days


_SPLIT_ANY = re.compile(r"[,\s]+")


@dataclass
class Layout:
    """How data lines of one file are laid out.

    ``fields``: column names of a split line, in order; ``roles``: name -> (quantity, factor) where the
    quantity is t, one of the axes or temp_c and the factor turns the printed value into SI
    (temperature conversion is affine and handled by ``temp_offset``).
    """

    fields: list[str]
    roles: dict[str, tuple[str, float]]
    delimiter: str | None  # None: any run of whitespace or commas
    prefix: str = ""  # a literal each data line starts with (i2cdevlib: "a/g:")
    temp_offset: float = 0.0
    time_unit_s: float | None = None  # factor of the time column, None when there is none
    header: str | None = None  # the header line text, to recognise repeats
    host_time: bool = False  # every data line starts with a host timestamp (HOST_STAMP)
    quoted: bool = False  # fields may be in double quotes (read with Python's CSV reader)
    decimal_comma: bool = False  # values are written 0,123 (the delimiter is then ; or tab)
    literal: str = ""  # the text of the first field on every data line (a prefix read as a field)
    time_origin: int = 0  # an integer subtracted from an integer time column before it becomes a float
    # (nanoseconds since the epoch have 256 ns steps as floats; their offset from the first stamp is exact)

    @property
    def quantities(self) -> list[str]:
        return sorted({q for q, _ in self.roles.values()} | ({"host_t"} if self.host_time else set()))


def split_fields(text: str, layout: Layout) -> list[str]:
    body = text[len(layout.prefix) :] if layout.prefix else text
    body = body.strip()
    if layout.delimiter is None:
        return [p for p in _SPLIT_ANY.split(body) if p]
    if layout.quoted and '"' in body:
        parts = [p.strip() for p in next(csv.reader([body], delimiter=layout.delimiter))]
    else:
        parts = [p.strip() for p in body.split(layout.delimiter)]
    return [p.replace(",", ".") for p in parts] if layout.decimal_comma else parts


class Rejects:
    """Rejected lines, columnar: 1-based line numbers (8 bytes each) and their reasons (a reference to
    one shared string per distinct reason), about 16 bytes a line, so a file of garbage costs little
    memory. The text of a reject is taken from its chunk only when it is written."""

    def __init__(self) -> None:
        self.lines = array("q")
        self.reasons: list[str] = []
        self._shared: dict[str, str] = {}

    def add(self, line: int, reason: str) -> None:
        self.lines.append(line)
        self.reasons.append(self._shared.setdefault(reason, reason))

    def add_many(self, lines: list[int], reasons: list[str]) -> None:
        """Lines (1-based) and their reasons, one each."""
        self.lines.extend(lines)
        shared = self._shared
        self.reasons.extend([shared.setdefault(reason, reason) for reason in reasons])

    def extend(self, other: Rejects) -> None:
        self.lines.extend(other.lines)
        self.reasons.extend(other.reasons)  # already one string per distinct reason there

    def __len__(self) -> int:
        return len(self.lines)

    def sorted(self) -> tuple[np.ndarray, list[str]]:
        """Line numbers ascending (stable) and their reasons."""
        lines = np.frombuffer(self.lines, dtype=np.int64) if len(self.lines) else np.zeros(0, dtype=np.int64)
        order = np.argsort(lines, kind="stable")
        return lines[order], [self.reasons[i] for i in order]

    def __iter__(self):
        lines, reasons = self.sorted()
        return iter(zip(lines.tolist(), reasons))


@dataclass
class Parsed:
    """Result of the table engine: values per quantity (numpy arrays, or polars Series from the fast
    path), their line numbers (1-based, ascending), rejects, the count of recognised non-data lines and
    the lines where the header repeated (device resets)."""

    cols: dict[str, np.ndarray | pl.Series]
    lines: np.ndarray
    rejects: Rejects
    recognised: int
    resets: list[int]


DUPLICATE = "duplicate of the previous line"
HEADER_REPEAT = "header repeated mid-file (device reset?)"


def classify(text: str | None, layout: Layout, index: dict[str, int]):
    """One line: ("sample", values, stripped) | ("recognised",) | ("reject", reason) | ("reset", reason),
    the last a reject that also marks a device reset (the header printed again). A reject's text is
    taken from its chunk when it is written."""
    if text is None:
        return ("reject", "undecodable bytes (baud mismatch or reset?)")
    stripped = text.strip()
    if not stripped:
        return ("recognised",)
    full = stripped
    host_t = None
    if layout.host_time:
        stamp = HOST_STAMP.match(stripped)
        if stamp is None:
            return ("reject", "no host timestamp at the start")
        try:
            host_t = host_seconds(stamp.group("stamp"))
        except ValueError:
            return ("reject", "invalid host timestamp")
        stripped = stripped[stamp.end() :].strip()
    if layout.header is not None and stripped == layout.header:
        return ("reset", HEADER_REPEAT)
    if stripped.startswith("#"):
        return ("reject", "comment or debug message inside data")
    if layout.prefix and not stripped.startswith(layout.prefix):
        return ("reject", f"does not start with {layout.prefix!r}")
    parts = split_fields(stripped, layout)
    if len(parts) != len(layout.fields):
        return ("reject", f"{len(parts)} fields, expected {len(layout.fields)}")
    values = {}
    for name, (quantity, _factor) in layout.roles.items():
        token = parts[index[name]]
        if not NUMBER.match(token):
            return ("reject", f"field {name!r} is not a number: {token[:20]!r}")
        value = _time_value(token, layout) if quantity == "t" else float(token)
        if not -FLOAT_LIMIT < value < FLOAT_LIMIT:  # 1e400 parses to inf: no sensor prints that
            return ("reject", f"field {name!r} is out of range")
        values[quantity] = value
    if host_t is not None:
        values["host_t"] = host_t
    return ("sample", values, full)


def _time_value(token: str, layout: Layout) -> float:
    """A time field as a float, exact for an integer stamp far from zero (see Layout.time_origin)."""
    if layout.time_origin and token.lstrip("+-").isdigit():
        return float(int(token) - layout.time_origin)
    return float(token) - layout.time_origin


KNOWN_VERDICTS = 1 << 12  # distinct non-sample lines whose verdicts parse_lines keeps
LOOKUP_LINES = 1 << 16  # lines looked up at a time by parse_lines (their bytes held at once)


def _lines_in_blocks(store: LineStore, rows: np.ndarray) -> Iterator[tuple[int, bytes]]:
    """(index, raw bytes) of the lines at ``rows``, looked up LOOKUP_LINES at a time."""
    for at in range(0, rows.size, LOOKUP_LINES):
        block = rows[at : at + LOOKUP_LINES]
        yield from zip(block.tolist(), store.raws(block))


def parse_lines(store: LineStore, rows: range | np.ndarray, layout: Layout, duplicates: bool = True) -> Parsed:
    """The per-line classifier over the given 0-based line indices; ``duplicates``: whether a line that
    repeats the previous sample's is a reject (the caller may judge that over all the samples)."""
    quantities = layout.quantities
    index = {name: i for i, name in enumerate(layout.fields)}
    cols: dict[str, list[float]] = {q: [] for q in quantities}
    kept: list[int] = []
    rejected: list[int] = []
    reasons: list[str] = []
    recognised = 0
    resets: list[int] = []
    last = None
    known: dict[bytes, tuple] = {}  # the verdicts of lines other than samples (garbage often repeats)
    for i, raw in _lines_in_blocks(store, np.asarray(rows, dtype=np.int64)):
        verdict = known.get(raw)
        if verdict is None:
            marked = marker_reason(raw)
            verdict = ("reject", marked) if marked else classify(store.decode(raw), layout, index)
            if verdict[0] != "sample" and len(known) < KNOWN_VERDICTS:
                known[raw] = verdict
        kind = verdict[0]
        if kind == "sample":
            if duplicates and verdict[2] == last and layout.time_unit_s is not None:
                # with a timestamp in the line an exact repeat is a logger duplicate; without one it may
                # be a quantized sensor at rest, which the stuck-output check judges instead
                rejected.append(i + 1)
                reasons.append(DUPLICATE)
                continue
            last = verdict[2]
            for q in quantities:
                cols[q].append(verdict[1][q])
            kept.append(i + 1)
        elif kind == "recognised":
            recognised += 1
        else:
            rejected.append(i + 1)
            reasons.append(verdict[1])
            if kind == "reset":
                resets.append(i + 1)
    rejects = Rejects()
    rejects.add_many(rejected, reasons)
    return Parsed(
        {q: np.asarray(v, dtype=np.float64) for q, v in cols.items()},
        np.asarray(kept, dtype=np.int64),
        rejects,
        recognised,
        resets,
    )


def fast_path_applies(store: LineStore, layout: Layout) -> bool:
    return (
        layout.delimiter is not None
        and len(layout.delimiter) == 1
        and not layout.prefix
        and not layout.host_time
        and store.encoding == "utf-8"
    )


def single_delimiter_layout(store: LineStore, first: int, layout: Layout) -> Layout | None:
    """``layout`` as the fast path reads it, when it splits on any run of whitespace or commas or has a
    prefix: the one separator character of its first data line, and the prefix as a field of its own
    (i2cdevlib's ``a/g:`` then a tab). None when that line mixes separators. A line that reads cleanly
    this way splits into the same fields under ``layout``; any other goes through the classifier."""
    if layout.host_time or store.encoding != "utf-8" or len(store) <= first:
        return None
    line = store.decode(store.raw(first))
    body = line.strip() if line is not None else ""
    if not body.startswith(layout.prefix):
        return None
    body = body[len(layout.prefix) :]
    separators = set(re.findall(r"[,\s]+", body.strip() if layout.prefix else body))
    if layout.delimiter is not None:
        separators = {layout.delimiter}
    if len(separators) != 1 or len(delimiter := separators.pop()) != 1:
        return None
    if layout.prefix and not body.startswith(delimiter):
        return None
    fields = ([PREFIX_FIELD] if layout.prefix else []) + layout.fields
    return Layout(
        fields,
        layout.roles,
        delimiter,
        time_unit_s=layout.time_unit_s,
        header=layout.header,
        time_origin=layout.time_origin,
        literal=layout.prefix,
    )


PREFIX_FIELD = "\x00prefix"  # the name of a prefix read as a field (no header names a column so)


def parse_table(store: LineStore, first: int, layout: Layout) -> Parsed:
    """All lines from index ``first`` on; the fast path where it applies, else line by line."""
    rows = range(first, len(store))
    fast = None
    if len(rows) and store.encoding == "utf-8":
        fast = _host_stamped_frame(store, first, layout) if layout.host_time else _fields_frame(store, first, layout)
    if fast is None:
        return parse_lines(store, rows, layout)
    return _merge_with_classifier(store, first, layout, *fast)


def _fields_frame(
    store: LineStore, first: int, layout: Layout, stamp: str | None = None
) -> tuple[pl.DataFrame, np.ndarray] | None:
    """Polars' reading of every line from ``first`` on (the quantities' columns), and which rows read
    cleanly; None when polars cannot read the layout in one go. ``stamp`` ("of day" or "iso"): the first
    field starts with a host timestamp of that form, which becomes ``host_t``."""
    fast = layout if fast_path_applies(store, layout) else single_delimiter_layout(store, first, layout)
    if fast is None or (stamp and (fast.literal or fast.time_origin)):
        return None
    unread = set(fast.fields) - set(fast.roles) - {PREFIX_FIELD}  # fields whose text polars need not read
    if layout.delimiter is None and unread:
        return None  # split on any run of whitespace or commas, a field it does not read may hold either
    n_fields = len(fast.fields)
    index = {name: j for j, name in enumerate(fast.fields)}
    role_of = {index[name]: q for name, (q, _f) in fast.roles.items()}
    if len(set(role_of.values())) != len(role_of):  # two columns for one quantity: keep it simple
        return None
    first_role = role_of.pop(0, None) if stamp else None  # parsed from the first field's text
    names = [role_of.get(j, f"f{j}") for j in range(n_fields)]
    schema = {name: (pl.Float64 if j in role_of else pl.Utf8) for j, name in enumerate(names)}
    if fast.time_origin and "t" in schema:
        schema["t"] = pl.Int64  # exact; the float comes after the origin is taken off
    # the first field's text is read for a stamp or a prefix, or to find comment lines ('#' first), when
    # the piece holds a '#' at all (read as text it costs polars a quarter of its parse)
    first_text = bool(stamp or fast.literal) or store.data.find(b"#", store.start(first)) >= 0
    wanted = {*role_of, n_fields - 1} | ({0} if first_text else set())
    try:
        frame = _read_delimited(
            store.data,
            has_header=False,
            separator=fast.delimiter,
            skip_rows=first,
            quote_char='"' if fast.quoted else None,
            decimal_comma=fast.decimal_comma,
            schema=schema,
            truncate_ragged_lines=True,
            encoding="utf8-lossy",
            ignore_errors=True,
            missing_columns="insert",
            extra_columns="ignore",
            columns=sorted(wanted),
        )
    except pl.exceptions.PolarsError:
        return None
    if frame.height != len(store) - first:  # polars saw the lines differently: trust the slow path
        return None
    if fast.time_origin and "t" in frame.columns:
        frame = frame.with_columns((pl.col("t") - fast.time_origin).cast(pl.Float64))
    quantities = [q for q in fast.quantities if q != "host_t"]
    stamped = None
    if stamp == "of day":
        frame, stamped = _unstamped_of_day(frame, names[0], store, first, first_role, fast.delimiter)
    elif stamp:
        frame = _unstamped(frame, names[0], stamp, first_role)
        stamped = _bodies_of_clean_lines(frame)
    if stamp:
        quantities.append("host_t")
    clean = pl.all_horizontal([pl.col(q).abs() < FLOAT_LIMIT for q in quantities]).fill_null(False)
    clean = clean & pl.col(names[n_fields - 1]).is_not_null()
    if fast.literal:
        clean = clean & (pl.col(names[0]) == fast.literal).fill_null(False)
    elif not stamp and 0 not in role_of and first_text:  # a line starting with '#' is a comment
        head = pl.col(names[0]).str.strip_chars_start(ASCII_WHITESPACE)
        clean = clean & ~head.str.starts_with("#").fill_null(False)
    ok = frame.select(clean).to_series().to_numpy().copy()
    if stamped is not None:
        ok &= stamped
    # polars reads the schema's columns and ignores the fields past them: count the delimiters
    ok &= ~_rows_of_other_field_counts(store, first, ok, ord(fast.delimiter), n_fields - 1)
    if unread and fast.delimiter in ASCII_WHITESPACE:
        ok &= ~_lines_with_whitespace_at_an_end(store, first, ok.size)
    return frame.select(quantities), ok


def _lines_with_whitespace_at_an_end(store: LineStore, first: int, n: int) -> np.ndarray:
    """Per line of the ``n`` from ``first`` on, whether its first or last byte is ASCII whitespace. The
    classifier strips a line before it splits it, so where the delimiter is whitespace such a line may
    lose a field there (an empty first field, a last one of spaces) that polars reads."""
    starts = store.line_starts()[first : first + n]
    ends = store.line_ends()[first : first + n]
    view = np.frombuffer(store.data, dtype=np.uint8)
    is_whitespace = np.zeros(256, dtype=bool)
    is_whitespace[np.frombuffer(ASCII_WHITESPACE.encode(), dtype=np.uint8)] = True
    written = ends > starts
    return written & (
        is_whitespace[view[np.where(written, starts, 0)]] | is_whitespace[view[np.where(written, ends - 1, 0)]]
    )


def _rows_of_other_field_counts(
    store: LineStore, first: int, ok: np.ndarray, delimiter: int, expected: int
) -> np.ndarray:
    """Rows read cleanly that hold other than ``expected`` delimiters (polars reads no field past the
    schema's columns, nor tells of one). One count of the chunk's delimiters tells whether there is any;
    only then are they counted line by line."""
    start = store.start(first)
    in_others = b"".join(store.raws(np.flatnonzero(~ok) + first)).count(delimiter)
    if count_byte(store.data, delimiter, start) - in_others == expected * int(ok.sum()):
        return np.zeros(ok.size, dtype=bool)
    per_line = np.bincount(
        np.searchsorted(store.line_ends(), _byte_offsets(store.data, delimiter)), minlength=len(store)
    )
    return per_line[first : first + ok.size] != expected


# HOST_STAMP's time-of-day and ISO 8601 forms without a zone, ASCII only, up to microseconds, in front
# of the line's body (polars' regex engine; a line it does not match goes to the classifier)
STAMP_OF_DAY = r"[0-9]{2}:[0-9]{2}:[0-9]{2}(?:\.[0-9]{1,6})?"
STAMP_ISO = r"[0-9]{4}-[0-9]{2}-[0-9]{2}[T ][0-9]{2}:[0-9]{2}:[0-9]{2}(?:\.[0-9]{1,6})?"
STAMP_SEPARATOR = r"[ \t]*(?:->|>|\||,|;|\t| )[ \t]*"
FAST_STAMP = rf"^\[?(?:{STAMP_ISO}|{STAMP_OF_DAY})\]?{STAMP_SEPARATOR}"
# what str.strip() takes off an ASCII text (polars' strip_chars without arguments leaves \x1c-\x1f)
ASCII_WHITESPACE = " \t\n\r\x0b\x0c\x1c\x1d\x1e\x1f"


ASCII_NUMBER = r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$"  # NUMBER's ASCII part


def _unstamped(frame: pl.DataFrame, field: str, stamp: str, role: str | None = None) -> pl.DataFrame:
    """``frame`` with, from its column ``field`` that starts with a host timestamp: ``host_t`` (seconds, as
    host_seconds gives them; null where the field does not start so), the text after the stamp
    (``body``), and that text's value as column ``role`` when it is a quantity's."""
    frame = frame.with_columns(pl.col(field).str.extract(FAST_STAMP, 0).alias("stamp"))
    prefix = pl.col("stamp")
    body = pl.col(field).str.slice(prefix.str.len_chars()).str.strip_chars(ASCII_WHITESPACE)
    # the stamp's time as a column of its own: each use of an expression evaluates it again
    frame = frame.with_columns(
        prefix.str.extract(rf"^\[?({STAMP_ISO if stamp == 'iso' else STAMP_OF_DAY})", 1).alias("moment")
    )
    moment = pl.col("moment")
    if stamp == "iso":
        moment = moment.str.replace(" ", "T", literal=True)
        moment = moment.str.strptime(pl.Datetime("us"), "%Y-%m-%dT%H:%M:%S%.f", strict=False)
        host_t = moment.dt.epoch("us").cast(pl.Float64) / 1e6
    else:
        whole = moment.str.slice(0, 2).cast(pl.Int64) * 3600 + moment.str.slice(3, 2).cast(pl.Int64) * 60
        host_t = whole.cast(pl.Float64) + moment.str.slice(6).cast(pl.Float64)
    frame = frame.with_columns(host_t.alias("host_t"), body.alias("body")).drop("stamp", "moment")
    if role is not None:
        frame = frame.with_columns(_number(pl.col("body")).alias(role))
    return frame


def _number(text: pl.Expr) -> pl.Expr:
    """The value of a field's text that NUMBER (ASCII) matches, else null."""
    return pl.when(text.str.contains(ASCII_NUMBER)).then(text.cast(pl.Float64, strict=False))


def _unstamped_of_day(
    frame: pl.DataFrame, field: str, store: LineStore, first: int, role: str | None, delimiter: str
) -> tuple[pl.DataFrame, np.ndarray]:
    """:func:`_unstamped` of time-of-day stamps, and per row whether the line can be clean as
    :func:`_bodies_of_clean_lines` judges it. Stamps of the first line's shape are read from the lines'
    bytes (:func:`_stamps_shaped_as_the_first`) and their bodies judged by their first bytes; any other
    line that can start with a stamp (a digit or '[') goes through polars' regular expressions."""
    found = _stamps_shaped_as_the_first(store, first, frame.height)
    if found is None:
        frame = _unstamped(frame, field, "of day", role)
        return frame, _bodies_of_clean_lines(frame)
    width, seconds, shaped = found
    frame = frame.with_columns(pl.when(as_series(shaped)).then(as_series(seconds)).alias("host_t"))
    if role is not None:  # a value with whitespace round it is left to the classifier
        frame = frame.with_columns(_number(pl.col(field).str.slice(width)).alias(role))
    view = np.frombuffer(store.data, dtype=np.uint8)
    starts = store.line_starts()[first : first + frame.height]
    # the offset of the body, the text after the stamp: within the line, which is longer than its stamp
    body = np.where(shaped, starts + width, 0)
    lead = view[body]
    spaced = shaped & np.isin(lead, np.frombuffer(ASCII_WHITESPACE.encode(), dtype=np.uint8))
    # (a '-' that is the data's last byte is compared with itself, and is no "->")
    arrow = (lead == ord("-")) & (view[np.minimum(body + 1, view.size - 1)] == ord(">"))
    # _bodies_of_clean_lines' rule, on the body's first bytes (an empty field ends at the delimiter)
    refused = np.frombuffer((">|,;#" + delimiter).encode(), dtype=np.uint8)
    clean = shaped & ~spaced & ~np.isin(lead, refused) & ~arrow
    may_be_stamped = (view[starts] - np.uint8(48) < 10) | (view[starts] == ord("["))
    others = np.flatnonzero((may_be_stamped & ~shaped) | spaced)  # more whitespace: the expressions strip it
    if others.size:
        at = as_series(others)
        read = _unstamped(frame.select(pl.col(field).gather(at)), field, "of day", role)
        columns = ["host_t"] + ([role] if role else [])
        frame = frame.with_columns(frame[c].scatter(at, read[c]) for c in columns)
        clean[others] = _bodies_of_clean_lines(read)
    return frame, clean


def _bodies_of_clean_lines(frame: pl.DataFrame) -> np.ndarray:
    """Per row of :func:`_unstamped`'s frame, whether the line can be clean: it has a stamp, and the body
    after it is not empty and starts neither as a comment ('#') nor as a separator does. A line whose
    body starts so goes to the classifier: its HOST_STAMP may take more into the separator
    (``10:00:00 ,1,2``, ``10:00:00 >#``). :func:`_unstamped_of_day` holds the same rule on bytes."""
    body = pl.col("body")
    clean = pl.col("host_t").is_not_null() & (body.str.len_bytes() > 0) & ~body.str.contains(r"^(?:->|[>|,;#])")
    return frame.select(clean.fill_null(False)).to_series().to_numpy()


# FAST_STAMP's time-of-day form, its digits in groups (hours, minutes, seconds, fraction)
OF_DAY_PREFIX = re.compile(
    rf"\[?([0-9]{{2}}):([0-9]{{2}}):([0-9]{{2}})(?:\.([0-9]{{1,6}}))?\]?{STAMP_SEPARATOR}".encode()
)
MAX_STAMP_BYTES = 64  # a wider stamp and separator (a run of spaces) is left to the regular expressions


def _stamps_shaped_as_the_first(store: LineStore, first: int, n: int) -> tuple[int, np.ndarray, np.ndarray] | None:
    """The time-of-day stamps of the ``n`` lines from ``first`` on that start as the first line does.

    A serial monitor writes every stamp alike (``10:00:00.000 -> ``), so most lines hold the first
    line's stamp and separator byte for byte but for the digits. Those are read from the bytes, with no
    text made: a line starts so when each of its first bytes is a digit where the first line's is and
    the same byte elsewhere, and is longer than them (what follows them is the caller's to judge).

    Returns
    -------
    tuple or None
        The stamp's width with its separator (bytes); per line its seconds as :func:`host_seconds` gives
        them (float64, meaningless where the line does not start so); per line whether it does (bool).
        None when the first line does not start with a time-of-day stamp, or a wider one than
        MAX_STAMP_BYTES.
    """
    head = store.raw(first)
    match = OF_DAY_PREFIX.match(head)
    if match is None or match.end() > MAX_STAMP_BYTES:
        return None
    width = match.end()
    starts = store.line_starts()[first : first + n]
    shaped = store.line_ends()[first : first + n] - starts > width
    # each line's first bytes, in one pass over the data (a line no longer reads the data's first, and
    # does not count)
    heads = sliding_window_view(np.frombuffer(store.data, dtype=np.uint8), width)[np.where(shaped, starts, 0)]
    template = np.frombuffer(head[:width], dtype=np.uint8)
    digits = np.flatnonzero((template >= 48) & (template <= 57))
    others = np.flatnonzero((template < 48) | (template > 57))
    shaped &= np.all(heads[:, others] == template[others], axis=1)
    shaped &= np.all(heads[:, digits] - np.uint8(48) < 10, axis=1)  # uint8: a byte below '0' wraps round to 208 on

    def number(group: int) -> np.ndarray:
        value = np.zeros(n, dtype=np.int64)
        for k in range(*match.span(group)):
            value = value * 10 + (heads[:, k] - np.uint8(48))
        return value

    scale = 10 ** len(match.group(4) or b"")
    fraction = number(4) if match.group(4) else 0
    whole = (number(1) * 3600 + number(2) * 60).astype(np.float64)
    return width, whole + (number(3) * scale + fraction) / scale, shaped


def _stamp_form(store: LineStore, first: int, layout: Layout) -> tuple[str, Layout, bool] | None:
    """The stamp's form and the device's layout when the first data line's stamp is glued to its first
    field (the stamp's separator is not the delimiter): polars then splits the lines as they are."""
    line = store.decode(store.raw(first))
    stamp = HOST_STAMP.match(line.strip()) if line is not None else None
    if stamp is None:
        return None
    body_layout = replace(layout, host_time=False)
    body = LineStore((line.strip()[stamp.end() :].strip() + "\n").encode())
    fast = body_layout if fast_path_applies(body, body_layout) else single_delimiter_layout(body, 0, body_layout)
    form = "iso" if "-" in stamp.group("stamp") else "of day"
    if fast is None or fast.delimiter in line.strip()[: stamp.end()]:
        return form, body_layout, False
    return form, body_layout, True


def _absent_byte(data: bytes) -> bytes | None:
    """A control byte that ``data`` does not hold (a separator that splits no line)."""
    return next(
        (b for b in (b"\x01", b"\x02", b"\x03", b"\x1e", b"\x1f") if data.find(b) < 0),
        None,
    )


def _host_stamped_frame(store: LineStore, first: int, layout: Layout) -> tuple[pl.DataFrame, np.ndarray] | None:
    """:func:`_fields_frame` of lines that each start with a host timestamp: the stamps are taken off
    (their seconds become ``host_t``) and the bodies read as the device's layout."""
    found = _stamp_form(store, first, layout)
    if found is None:
        return None
    form, body_layout, glued = found
    if glued:
        return _fields_frame(store, first, body_layout, stamp=form)
    separator = _absent_byte(store.data)
    if separator is None:
        return None
    try:
        text = _read_delimited(
            store.data,
            has_header=False,
            separator=separator.decode(),
            skip_rows=first,
            quote_char=None,
            schema={"line": pl.Utf8},
            encoding="utf8-lossy",
        )
    except pl.exceptions.PolarsError:
        return None
    if text.height != len(store) - first:
        return None
    text = _unstamped(text.select(pl.col("line").str.strip_chars()), "line", form)
    inner = LineStore((text["body"].fill_null("").str.join("\n").item() + "\n").encode(), strip_bom=False)
    read = _fields_frame(inner, 0, body_layout) if len(inner) == text.height else None
    if read is None:
        return None
    frame, ok = read
    host_t = text["host_t"]
    ok &= host_t.is_not_null().to_numpy()
    return frame.with_columns(host_t.fill_null(0.0)), ok


def _merge_with_classifier(store: LineStore, first: int, layout: Layout, frame: pl.DataFrame, ok: np.ndarray) -> Parsed:
    """The rows polars read cleanly, with every other line judged by the classifier, and the duplicates."""
    quantities = layout.quantities
    ok &= ~_lines_with_bytes_polars_passes(store, first, ok.size)
    slow = parse_lines(store, np.flatnonzero(~ok) + first, layout, duplicates=False)
    # the few lines the slow path kept go back in their rows, so one filter per column gives the result
    slow_rows = slow.lines - first - 1
    ok[slow_rows] = True
    lines = np.flatnonzero(ok) + first + 1
    kept = frame.select(quantities) if ok.all() else frame.select(quantities).filter(as_series(ok))
    if slow_rows.size:
        at = as_series(np.searchsorted(lines, slow.lines))
        kept = kept.with_columns(kept[q].scatter(at, as_series(slow.cols[q])) for q in quantities)
    repeats = _duplicates(store, kept, lines, layout)
    if repeats.size:
        for r in repeats:
            slow.rejects.add(int(lines[r]), DUPLICATE)
        unique = np.ones(lines.size, dtype=bool)
        unique[repeats] = False
        lines, kept = lines[unique], kept.filter(as_series(unique))
    return Parsed(
        {q: kept[q] for q in quantities},
        lines,
        slow.rejects,
        slow.recognised,
        slow.resets,
    )


def _lines_with_bytes_polars_passes(store: LineStore, first: int, n: int) -> np.ndarray:
    """Rows (of the ``n`` lines from ``first`` on) holding a NUL or a non-ASCII byte: polars reads those
    into a field it does not parse, where the classifier rejects an undecodable line whole."""
    flagged = np.zeros(n, dtype=bool)
    if store.data.isascii() and b"\x00" not in store.data:  # one pass each, far cheaper than a mask
        return flagged
    odd = _offsets_where(store.data, lambda block: (block >= 0x80) | (block == 0))
    if odd.size:
        rows = np.searchsorted(store.line_ends(), odd) - first  # the line of each such byte
        flagged[np.unique(rows[(rows >= 0) & (rows < n)])] = True
    return flagged


def as_series(values: np.ndarray) -> pl.Series:
    """An unnamed polars Series over a 1-d numpy array of float64, int64 or bool, without a copy, through the
    Arrow C interface: polars' numpy path imports numpy.ma on its first call and its pyarrow path
    pyarrow.compute (each up to half a second on a busy machine, more than polars takes to read 10 MB)."""
    import pyarrow as pa  # the stage's Parquet writer loads it in any case

    values = np.ascontiguousarray(values)
    if values.dtype == np.bool_:
        kind, buffer = pa.bool_(), pa.py_buffer(np.packbits(values, bitorder="little"))
    else:
        kind, buffer = pa.from_numpy_dtype(values.dtype), pa.py_buffer(values)
    return pl.Series(_CArray(pa.Array.from_buffers(kind, values.size, [None, buffer])))


class _CArray:
    """An Arrow array seen only through the Arrow C data interface (how polars then imports it)."""

    def __init__(self, array) -> None:
        self.array = array

    def __arrow_c_array__(self, requested_schema=None):
        return self.array.__arrow_c_array__(requested_schema)


def _read_delimited(data: bytes, **options) -> pl.DataFrame:
    """polars' CSV reader of a piece's lines. With a quote character, polars warns ("CSV malformed") on an
    unbalanced quote: the caller's row count decides, and the stage's command silences that warning
    (``cli.cmd_ingest``; the pieces are parsed on threads, and the warning filters are the process's).

    polars 2.2 panics on a numeric field that is a lone quote at the very end of the data (a file cut
    short after a ``"``, with no final newline; docs/development/upstream-polars-csv.md): the data is
    given a final newline, which ends its last line as a line end would, whatever the version."""
    if data and not data.endswith(b"\n"):
        data += b"\n"
    return pl.read_csv(data, **options)


def _duplicates(store: LineStore, kept: pl.DataFrame, lines: np.ndarray, layout: Layout) -> np.ndarray:
    """Positions (in ``kept``) of samples whose line repeats the previous sample's line exactly, as the
    classifier compares them (stripped text); only with a time column.

    Equal timestamps are found vectorised; only those few candidate pairs are compared as text.
    """
    if layout.time_unit_s is None or lines.size < 2:
        return np.zeros(0, dtype=np.int64)
    t = kept["t"].to_numpy()
    candidates = np.flatnonzero(t[1:] == t[:-1]) + 1

    def text(k: int) -> str:
        return store.decode(store.raw(int(lines[k]) - 1)).strip()

    return np.asarray([k for k in candidates if text(k) == text(k - 1)], dtype=np.int64)
