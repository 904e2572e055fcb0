"""Plain reference implementations the tests hold the package's code to (benchmarks may import them
from here, never the reverse): written for reading, one element at a time, with no speed in mind."""

from __future__ import annotations

import math

WRAP_BITS = (8, 16, 32)  # counter widths of millis()/micros() that wrap
KEPT, BACKWARDS, REPEAT, WRAP, RESET = 0, 1, 2, 3, 4


def median(values: list[float]) -> float:
    """The middle of the sorted values, or the mean of the two middle ones; NaN if any value is NaN."""
    if not values or any(math.isnan(v) for v in values):
        return math.nan
    ordered = sorted(values)
    half = len(ordered) // 2
    return ordered[half] if len(ordered) % 2 else (ordered[half - 1] + ordered[half]) / 2.0


def mad(values: list[float]) -> float:
    """The raw median absolute deviation: the median of the distances to the median."""
    centre = median(values)
    return median([abs(v - centre) for v in values])


def weighted_median(values: list[float], weights: list[int]) -> float:
    """The lower median of the values each repeated ``weight`` times."""
    expanded = sorted(v for v, w in zip(values, weights) for _ in range(w))
    return expanded[(len(expanded) - 1) // 2]


def unwrap_counts(counts, nominal, reset_after, offset=0.0, last=0.0, origin=0.0, started=False):
    """A chunk of counter stamps made continuous, one sample at a time, with a flag per sample.

    A reset (its index after ``reset_after``) restarts the count one ``nominal`` step after the last
    kept one; a step back that lands within 10 nominal steps past a counter width (8, 16, 32 bits, the
    narrowest first) is a wrap; any other step back, or no step, drops the sample (NaN). Returns
    (times, flags, wrap bits, offset, last, origin, started), the last four the state for the next chunk.
    """
    resets = {int(r) + 1 for r in reset_after}
    out, flags, bits = [], [], []
    for i, count in enumerate(float(c) for c in counts):
        flag, width = KEPT, 0
        if not started:
            origin = last = count
            started = True
            out.append(0.0)
            flags.append(KEPT)
            bits.append(0)
            continue
        step = count - last
        if i in resets:
            offset += (last - count) + nominal
            flag = RESET
        elif step < 0:
            width = next((b for b in WRAP_BITS if 0 < step + 2.0**b <= 10 * nominal), 0)
            flag = WRAP if width else BACKWARDS
            offset += 2.0**width if width else 0.0
        elif step == 0:
            flag = REPEAT
        flags.append(flag)
        bits.append(width)
        if flag in (BACKWARDS, REPEAT):
            out.append(math.nan)
            continue
        last = count
        out.append(count + offset - origin)
    return out, flags, bits, offset, last, origin, started


def classified_one_by_one(store, rows, layout, duplicates=True):
    """The line engine's verdicts line after line, with ``classify`` (its per-line rules): the samples' line
    numbers and values, the rejects as (line, reason), the count of recognised lines and the reset lines."""
    from allanflow.ingest.lines import DUPLICATE, classify, marker_reason

    index = {name: i for i, name in enumerate(layout.fields)}
    lines, values, rejects, recognised, resets = [], [], [], 0, []
    last = None
    for i in rows:
        raw = store.raw(i)
        marked = marker_reason(raw)
        verdict = ("reject", marked) if marked else classify(store.decode(raw), layout, index)
        if verdict[0] == "recognised":
            recognised += 1
        elif verdict[0] in ("reject", "reset"):
            rejects.append((i + 1, verdict[1]))
            if verdict[0] == "reset":
                resets.append(i + 1)
        elif duplicates and layout.time_unit_s is not None and verdict[2] == last:
            rejects.append((i + 1, DUPLICATE))
        else:
            last = verdict[2]
            lines.append(i + 1)
            values.append(verdict[1])
    return lines, values, rejects, recognised, resets
