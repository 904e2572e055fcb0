"""The time base of ingest: a log's timestamps (or the configured rate) turned into seconds from the first
sample, chunk by chunk, with counter wraps unwrapped, device resets bridged, isolated bad stamps and
other unusable stamps dropped.

Part of the ingest subsystem (with :mod:`allanflow.ingest.raw_logs`, :mod:`allanflow.ingest.lines` and
:mod:`allanflow.ingest.rosbag`). A clean chunk (every step forward, no reset) is shifted as a whole; a
chunk with a wrap, a reset or a step back goes through :func:`unwrap_counts`.
:class:`BurstRetimer` times the lines of a host-stamped serial log that arrive in USB bursts.
"""

from __future__ import annotations

import numpy as np

from allanflow.errors import IngestError
from allanflow.stats.robust import median


class TimeBase:
    """Seconds from the first sample, fed chunk by chunk, and a keep-mask of samples with usable time.

    Counter wrap-around (8/16/32-bit millis()/micros()) is unwrapped; a sample whose time goes backwards
    (not a wrap) or repeats is dropped; a reset restarts the count, is bridged by one nominal interval
    and recorded. An isolated bad stamp (:func:`isolated_stamps`: a few stamps jumping ahead and back,
    out of line with both neighbours, which agree) is dropped before any of this, so it costs its own
    line only; one closing a chunk, already given out when the next chunk shows it was one, is bridged
    there as a reset (event ``bridged``). Without a time column the config's ``rate_hz`` sets the time.
    The nominal interval is the median positive step of the first chunk (the whole file when it fits one
    chunk).
    """

    def __init__(self, time_unit_s: float | None, rate_hz: float | None) -> None:
        self.time_unit_s, self.rate_hz = time_unit_s, rate_hz
        self.n_seen = 0
        self.nominal: float | None = None
        self.reset_pending = False
        self.tail_jump: tuple[float, float, float] | None = None  # see tail_jump()
        self._state = (0.0, 0.0, 0.0, False)  # offset, last, origin, started

    @property
    def clock(self) -> str:
        return "config rate_hz" if self.time_unit_s is None else "log timestamps"

    def feed(self, raw_t: np.ndarray | None, n: int, reset_after: list[int]) -> tuple[np.ndarray, np.ndarray, dict]:
        """Times (s) and keep-mask of the next ``n`` samples, and their events as chunk-local indices.

        ``reset_after``: indices after which the device reset (-1: before this chunk's first sample).
        """
        if raw_t is None:
            if not self.rate_hz:
                raise IngestError("no time column and no rate_hz in the sensor config")
            t = (self.n_seen + np.arange(n)) / self.rate_hz
            self.n_seen += n
            return t, np.ones(n, dtype=bool), no_events()
        counts = np.asarray(raw_t, dtype=np.float64)
        steps = self._steps(counts)
        if self.nominal is None:
            positive = steps[steps > 0]
            if steps.size:
                self.nominal = median(positive) if positive.size else 1.0
        after = set(reset_after) | ({-1} if self.reset_pending else set())
        self.reset_pending = n - 1 in after  # after this chunk's last sample: applies to the next one's first
        _, last, _, started = self._state
        bridged = self._bridges_a_tail_jump(counts, after)
        if bridged is not None:
            after.add(-1)
        resets = np.asarray(sorted(after), dtype=np.int64)
        spike, jump, at_start = isolated_stamps(counts, self.nominal or 1.0, resets, last, started)
        if spike.any():
            unwrapped, keep, events = self._unwrap_around(counts, spike, resets)
            events["spikes"] = [
                (int(i), spike_reason(jump[i] * self.time_unit_s, bool(at_start[i]))) for i in np.flatnonzero(spike)
            ]
        else:
            unwrapped, keep, events = self._unwrap(counts, steps, resets)
        if bridged is not None:
            events["bridged"] = [(0, bridged * self.time_unit_s)]
        if n:
            self.tail_jump = tail_jump(counts, keep, self.nominal or 1.0, resets)
        self.n_seen += n
        return unwrapped * self.time_unit_s, keep, events

    def _bridges_a_tail_jump(self, counts: np.ndarray, after: set[int]) -> float | None:
        """The jump (counter units) of the previous chunk's last stamps when this chunk's first stamp
        comes back in line with the stamp before them: they were an isolated bad stamp found too late
        (already given out as samples), so the count is bridged there as at a reset; else None."""
        if self.tail_jump is None or not counts.size or -1 in after:
            return None
        before, limit, jump = self.tail_jump
        return jump if 0 < counts[0] - before <= limit else None

    def _unwrap_around(
        self, counts: np.ndarray, spike: np.ndarray, resets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict]:
        """:meth:`_unwrap` of the chunk without its isolated bad stamps, which are dropped (NaN, not kept)."""
        good = np.flatnonzero(~spike)
        # a reset starts at a sample never judged a bad stamp: its place among the good ones
        local_resets = np.searchsorted(good, resets + 1) - 1
        part = counts[good]
        unwrapped, kept, events = self._unwrap(part, self._steps(part), local_resets)
        out = np.full(counts.size, np.nan)
        out[good] = unwrapped
        keep = np.zeros(counts.size, dtype=bool)
        keep[good] = kept
        events = {
            "wraps": [(int(good[i]), b) for i, b in events["wraps"]],
            **{
                kind: good[np.asarray(events[kind], dtype=np.int64)].tolist()
                for kind in ("backwards", "repeats", "resets")
            },
        }
        return out, keep, events

    def _steps(self, counts: np.ndarray) -> np.ndarray:
        """Steps between consecutive counts, the first from the previous chunk's last count."""
        _, last, _, started = self._state
        return np.diff(np.concatenate([[last], counts]) if started else counts)

    def _unwrap(self, counts: np.ndarray, steps: np.ndarray, resets: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """Continuous counts, the keep-mask and the events; updates the carried state."""
        offset, _, origin, started = self._state
        if counts.size and resets.size == 0 and np.all(steps > 0):
            # a clean chunk (every step forward, no reset): no compiled loop, nor its start-up, needed
            origin = origin if started else float(counts[0])
            self._state = (offset, float(counts[-1]), origin, True)
            return counts + offset - origin, np.ones(counts.size, dtype=bool), no_events()
        unwrapped, flags, bits, *state = unwrap_counts(counts, self.nominal or 1.0, resets, *self._state)
        self._state = tuple(state)
        events = {
            "wraps": [(int(i), int(bits[i])) for i in np.flatnonzero(flags == FLAG_WRAP)],
            "backwards": np.flatnonzero(flags == FLAG_BACKWARDS).tolist(),
            "repeats": np.flatnonzero(flags == FLAG_REPEAT).tolist(),
            "resets": np.flatnonzero(flags == FLAG_RESET).tolist(),
            "spikes": [],
        }
        keep = (flags != FLAG_BACKWARDS) & (flags != FLAG_REPEAT)
        return unwrapped, keep, events

    @property
    def nominal_dt_s(self) -> float | None:
        return None if self.nominal is None or self.time_unit_s is None else self.nominal * self.time_unit_s


WRAP_BITS = (8, 16, 32)  # counter widths of millis()/micros() that wrap, the narrowest tried first
FLAG_KEPT, FLAG_BACKWARDS, FLAG_REPEAT, FLAG_WRAP, FLAG_RESET = 0, 1, 2, 3, 4
FIRST_SPAN = 64  # samples looked at together after an event; doubled while none comes
MAX_SPAN = 1 << 16


def unwrap_counts(counts, nominal, reset_after, offset, last, origin, started):
    """Continuous counts and a flag per sample (kept, backwards, repeat, wrap, reset); see :class:`TimeBase`.

    Each step is judged against the last kept stamp. When no sample is dropped, that is the previous
    stamp, and the whole chunk is judged at once (:func:`_unwrap_all_kept`). Otherwise, between two
    events (a wrap or a reset) a sample is kept when it is above every sample kept before it (the
    running maximum; a sample that is not is dropped: a step back, or a repeat when equal), so a span
    of samples is judged at once; the first wrap in a span ends it.

    Parameters
    ----------
    counts : numpy.ndarray
        The chunk's raw stamps, in counter units (float64).
    nominal : float
        The nominal step, in counter units: a step back that lands within 10 of them past a counter
        width is a wrap.
    reset_after : numpy.ndarray
        Sorted indices after which the device reset (-1: before the chunk's first sample).
    offset, last, origin, started
        The state carried from the previous chunk: the unwrapping offset and the last kept stamp (counter
        units), the first stamp of the record, and whether there was one.

    Returns
    -------
    tuple
        (continuous counts from the origin, NaN where dropped; flags; the wrap's counter width in bits
        where a wrap; then offset, last, origin, started for the next chunk).
    """
    all_kept = _unwrap_all_kept(counts, nominal, reset_after, offset, last, origin, started)
    if all_kept is not None:
        return all_kept
    n = counts.size
    out = np.full(n, np.nan)
    flags = np.zeros(n, dtype=np.int64)
    bits = np.zeros(n, dtype=np.int64)
    i = 0
    if n and not started:
        origin = last = float(counts[0])
        out[0], started, i = 0.0, True, 1
    resets = [int(r) + 1 for r in reset_after if int(r) + 1 >= i]
    span = FIRST_SPAN
    while i < n:
        if resets and resets[0] == i:
            resets.pop(0)
            offset += (last - counts[i]) + nominal
            flags[i], last = FLAG_RESET, float(counts[i])
            out[i] = counts[i] + offset - origin
            i, span = i + 1, FIRST_SPAN
            continue
        stop = min(n, i + span, resets[0] if resets else n)
        window = counts[i:stop]
        before = np.maximum.accumulate(np.concatenate(([last], window[:-1])))  # the last kept stamp
        step = window - before
        width = _wrap_widths(step, nominal)
        wraps = np.flatnonzero(width)
        k = int(wraps[0]) if wraps.size else window.size
        judged = step[:k]
        flags[i : i + k][judged < 0] = FLAG_BACKWARDS
        flags[i : i + k][judged == 0] = FLAG_REPEAT
        kept = judged > 0
        out[i : i + k][kept] = window[:k][kept] + offset - origin
        if k:
            last = max(last, float(window[:k].max()))
        if not wraps.size:
            i, span = stop, min(2 * span, MAX_SPAN)
            continue
        j = i + k
        offset += 2.0 ** width[k]
        flags[j], bits[j], last = FLAG_WRAP, width[k], float(counts[j])
        out[j] = counts[j] + offset - origin
        i, span = j + 1, FIRST_SPAN
    return out, flags, bits, offset, last, origin, started


def _wrap_widths(step: np.ndarray, nominal: float) -> np.ndarray:
    """Per step back, the narrowest counter width it wraps (0: none): it lands within 10 nominal steps."""
    width = np.zeros(step.size, dtype=np.int64)
    back = np.flatnonzero(step < 0)  # few: only they are judged
    for b in reversed(WRAP_BITS):
        landed = step[back] + 2.0**b
        width[back[(0 < landed) & (landed <= 10 * nominal)]] = b
    return width


def _unwrap_all_kept(counts, nominal, reset_after, offset, last, origin, started):
    """:func:`unwrap_counts` of a chunk in which no sample is dropped (every step forward, a wrap or
    after a reset), all at once; None for any other chunk."""
    n = counts.size
    if n == 0:
        return None
    if not started:
        origin = last = float(counts[0])
    previous = np.concatenate(([last], counts[:-1]))
    step = counts - previous
    reset = np.zeros(n, dtype=bool)
    reset[[int(r) + 1 for r in reset_after if 0 <= int(r) + 1 < n]] = True
    reset[0] &= started
    width = np.where(reset, 0, _wrap_widths(step, nominal))
    judged = ~reset & (width == 0)
    if np.any(judged & (step <= 0)) if started else np.any(judged[1:] & (step[1:] <= 0)):
        return None
    flags = np.where(reset, FLAG_RESET, np.where(width > 0, FLAG_WRAP, FLAG_KEPT)).astype(np.int64)
    added = np.where(reset, (previous - counts) + nominal, np.where(width > 0, 2.0**width, 0.0))
    if not started:
        flags[0], added[0] = FLAG_KEPT, 0.0
    offsets = np.cumsum(np.concatenate(([offset], added)))[1:]  # in order, as the one-at-a-time sum
    out = counts + offsets - origin
    if not started:
        out[0] = 0.0
    return out, flags, np.where(flags == FLAG_WRAP, width, 0), float(offsets[-1]), float(counts[-1]), origin, True


def no_events() -> dict[str, list]:
    """The events of a chunk without any: wraps as (index, bits), spikes as (index, reason), the others
    as indices."""
    return {"wraps": [], "backwards": [], "repeats": [], "resets": [], "spikes": []}


# --- isolated bad stamps -------------------------------------------------------------------------

MAX_SPIKE_RUN = 4  # consecutive bad stamps that still count as isolated ("a few in a row")
IN_LINE_STEPS = 10  # nominal steps per interval within which a stamp follows its neighbours' trend


def isolated_stamps(
    counts: np.ndarray, nominal: float, resets: np.ndarray, last: float, started: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which stamps of a chunk are isolated bad stamps: out of line with both neighbours' trend while
    those neighbours agree with each other.

    A run of ``m`` (1 to :data:`MAX_SPIKE_RUN`) consecutive stamps is isolated when the stamps ``a``
    before it and ``b`` after it agree, ``0 < b - a <= L`` with ``L = (m + 1) * IN_LINE_STEPS * nominal``
    (the allowance of the ``m + 1`` intervals between them), while every stamp of the run is more than
    ``L`` ahead of ``a`` (time jumps ahead and back). ``a`` is the previous chunk's last kept stamp for a
    run that opens a chunk. At the start of the record (nothing before it), a run of ``m`` is isolated
    when the two stamps after it agree (``0 < step <= IN_LINE_STEPS * nominal``) and every stamp of the
    run is more than ``L`` away from the first of them, either way; the smallest such ``m`` is taken.
    No run holds or ends at the first sample of a reset. A single stamp far behind (time jumps back and
    ahead) needs none of this: it is a step back, dropped on its own. The last stamps of a chunk have no
    stamp after them in it and are judged as steps (a jump there is kept as a gap).

    Parameters
    ----------
    counts : numpy.ndarray
        The chunk's raw stamps, in counter units (float64).
    nominal : float
        The nominal step, in counter units.
    resets : numpy.ndarray
        Sorted indices after which the device reset (-1: before the chunk's first sample).
    last : float
        The previous chunk's last kept stamp (counter units); ignored unless ``started``.
    started : bool
        Whether a stamp came before this chunk.

    Returns
    -------
    tuple of numpy.ndarray
        Per stamp: whether it is an isolated bad stamp; its distance (counter units) from the stamp it is
        judged against (``a`` in the record, ``b`` at its start); whether it was judged at the start.
    """
    n = counts.size
    spike, jump, at_start = np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n, dtype=bool)
    starts = np.zeros(n + 1, dtype=bool)  # the first sample of each reset
    starts[np.clip(resets + 1, 0, n)] = True
    back = np.flatnonzero(counts[1:] < counts[:-1]) + 1  # b of any run: a run's last stamp is above it
    if not started:
        _isolated_at_start(counts, nominal, starts, spike, jump, at_start)
    if back.size == 0:  # the usual chunk: every step forward, so no run jumps ahead and back
        return spike, jump, at_start
    before = np.concatenate(([last if started else np.nan], counts[:-1]))  # the stamp before each
    for m in range(1, MAX_SPIKE_RUN + 1):
        ends = back[back >= m]
        first = ends - m
        a, b = before[first], counts[ends]
        limit = (m + 1) * IN_LINE_STEPS * nominal
        lowest = np.min([counts[first + k] for k in range(m)], axis=0) if ends.size else b
        hit = (b - a > 0) & (b - a <= limit) & (lowest - a > limit)
        for k in range(m + 1):
            hit &= ~starts[first + k]
        for i, a_i in zip(first[hit], a[hit]):
            run = slice(i, i + m)
            fresh = ~spike[run]
            jump[run][fresh] = counts[run][fresh] - a_i
            spike[run] = True
    return spike, jump, at_start


def _isolated_at_start(counts, nominal, starts, spike, jump, at_start) -> None:
    """:func:`isolated_stamps`' rule for the record's first stamps, marked in place."""
    for m in range(1, MAX_SPIKE_RUN + 1):
        if counts.size < m + 2 or starts[: m + 2].any():
            return
        b, after = float(counts[m]), float(counts[m + 1])
        limit = (m + 1) * IN_LINE_STEPS * nominal
        if 0 < after - b <= IN_LINE_STEPS * nominal and np.all(np.abs(counts[:m] - b) > limit):
            fresh = ~spike[:m]
            jump[:m][fresh] = counts[:m][fresh] - b
            at_start[:m][fresh] = True
            spike[:m] = True
            return


def tail_jump(
    counts: np.ndarray, keep: np.ndarray, nominal: float, resets: np.ndarray
) -> tuple[float, float, float] | None:
    """When a chunk ends in a run of kept stamps that jumps ahead (as an isolated bad stamp would, see
    :func:`isolated_stamps`, but with no stamp after it in the chunk to judge it by): the stamp before the
    run, the allowance for the next chunk's first stamp to agree with it, and the jump (counter units)."""
    n = counts.size
    for m in range(1, MAX_SPIKE_RUN + 1):
        if n < m + 1 or not keep[n - m - 1 :].all() or np.any(resets + 1 >= n - m):
            return None
        before, limit = float(counts[n - m - 1]), (m + 2) * IN_LINE_STEPS * nominal
        if np.min(counts[n - m :]) - before > limit:
            return before, limit, float(counts[n - 1] - before)
    return None


def spike_reason(jump_s: float, at_start: bool) -> str:
    """A reject's reason for an isolated bad stamp ``jump_s`` seconds from the stamp it is judged against."""
    size = f"{abs(jump_s):,.6g} s"
    if at_start:
        way = "ahead of" if jump_s > 0 else "behind"
        return f"first stamps: {size} {way} the ones after, which agree: an isolated bad stamp"
    return f"time jumps ahead by {size} and back: an isolated bad stamp"


# --- host-stamped serial logs that arrive in USB bursts -------------------------------------------

BURST_SHARE = 0.2  # more repeated host stamps than this share: the lines arrive in bursts


class BurstRetimer:
    """Times for the lines of a host-stamped log whose lines arrive in USB bursts (many lines share one
    host stamp, then a gap): every line is a sample, spaced by the mean rate of the bursts.

    The rate is the number of lines over the host time they span in the first chunk (each burst with the
    step before it), real gaps (a step longer than ``GAP_BURSTS`` bursts) left out. A line's time runs on
    that grid from an anchor; the grid is anchored again at a host stamp that runs ahead of it by more
    than a gap, so a real gap stays one. Logs without bursts pass through unchanged.
    """

    GAP_BURSTS = 10.0

    def __init__(self) -> None:
        self.active: bool | None = None
        self.dt = 0.0
        self.gap_s = 0.0
        self.anchor_t = 0.0
        self.anchor_k = 0
        self.k = 0
        self.n_retimed = 0

    def __call__(self, host_t: np.ndarray) -> np.ndarray:
        if host_t.size == 0:
            return host_t
        if self.active is None:
            self._decide(host_t)
        if not self.active:
            return host_t
        out = np.empty(host_t.size)
        for i, h in enumerate(host_t):  # one pass; bursts are slow logs (serial lines), never millions a second
            grid = self.anchor_t + (self.k - self.anchor_k) * self.dt
            if self.k == 0 or h - grid > self.gap_s or grid - h > self.gap_s:
                self.anchor_t, self.anchor_k, grid = float(h), self.k, float(h)
            out[i] = grid
            self.k += 1
        self.n_retimed += host_t.size
        return out

    def _decide(self, host_t: np.ndarray) -> None:
        steps = np.diff(host_t)
        self.active = bool(steps.size and np.mean(steps == 0) > BURST_SHARE)
        if not self.active:
            return
        # the lines of a burst were sampled over the step before its stamp: the rate is lines per host
        # second over the bursts after the first, each with the step that precedes it
        stamps, sizes = np.unique(host_t, return_counts=True)
        bursts = np.diff(stamps)
        burst_step = median(bursts) if bursts.size else 1.0
        self.gap_s = self.GAP_BURSTS * burst_step
        clean = bursts <= self.gap_s
        lines = int(np.sum(sizes[1:][clean]))
        self.dt = float(np.sum(bursts[clean])) / lines if lines else burst_step

    @property
    def rate_hz(self) -> float | None:
        return 1.0 / self.dt if self.active and self.dt > 0 else None
