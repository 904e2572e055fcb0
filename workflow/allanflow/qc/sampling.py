"""Timing of a recording as its timestamps show it: the nominal interval of the clean stretches, the real
spread of the intervals, and the check of a configured rate against them.

The nominal interval is the mean interval of the clean stretches (their elapsed time over their interval
count), not the median: a logger whose loop takes 10 and 11 ms in turn samples at 97.56 Hz, and the
median would say 100 Hz. Gaps are intervals longer than ``gap_factor`` nominal intervals; when that
rule would call a large share of the intervals gaps (a clock that alternates 0.19 s and 0.01 s steps),
they are jitter, not gaps, and only intervals far beyond the usual longest step are gaps.
"""

from __future__ import annotations

import math

import numpy as np

from allanflow.stats.robust import median

JITTER_AS_GAP_SHARE = 0.05  # more "gaps" than this share of the intervals: the clock jitters, it does not skip
OFF_NOMINAL_TOLERANCE = 0.01  # an interval more than 1 % from the nominal is off nominal


ROBUST_POINTS = 1 << 22  # medians of longer series are taken on an evenly strided subsample


def robust_subsample(values: np.ndarray) -> np.ndarray:
    """``values``, or every k-th of them when there are more than ROBUST_POINTS: a median or MAD of
    4 million points is as precise as it needs to be, and a day at 1 kHz has 86 million."""
    step = -(-values.size // ROBUST_POINTS)
    return values if step <= 1 else values[::step]


def clean_intervals(dt: np.ndarray, gap_factor: float) -> tuple[float, np.ndarray, bool]:
    """Mean interval (s) of the clean stretches, the gap mask over ``dt``, and whether the clock jitters
    so much that the gap rule had to widen (see module docstring)."""
    positive = robust_subsample(dt)
    positive = positive[positive > 0]
    if positive.size == 0:
        return math.nan, np.zeros(dt.size, dtype=bool), False
    typical = median(positive)
    gaps = dt > gap_factor * typical
    jittery = bool(np.mean(gaps) > JITTER_AS_GAP_SHARE)
    if jittery:
        gaps = dt > gap_factor * float(np.percentile(positive, 99))
    nominal = float(np.mean(dt, where=~gaps)) if not gaps.all() else typical
    if not jittery:  # the mean is the better centre: judge the gaps once more against it
        gaps = dt > gap_factor * nominal
        nominal = float(np.mean(dt, where=~gaps)) if not gaps.all() else typical
    return nominal, gaps, jittery


def jitter_figures(dt: np.ndarray, regular: np.ndarray, nominal: float) -> tuple[float, float]:
    """Standard deviation (s) of the regular intervals and the share of them off the nominal by more than
    OFF_NOMINAL_TOLERANCE."""
    sample = robust_subsample(dt)[robust_subsample(regular)]
    if sample.size == 0:
        return 0.0, 0.0
    spread = float(np.std(sample))
    off = float(np.mean(np.abs(sample - nominal) > OFF_NOMINAL_TOLERANCE * nominal))
    return spread, off


# an IMU record sampled slower than this is more likely a time column read in the wrong unit (ms as s)
SLOWEST_PLAUSIBLE_HZ = 1.0


def rate_checks(measured_dt: float, config_hz: float | None, header_hz: float | None, policy, check) -> list[dict]:
    """The rate from the timestamps against the configured (or file header's) rate: a clock error that
    warns either way above ``clock_warn_ppm``, and a contradiction by more than ``rate_fail_factor``
    that fails the session with both figures."""
    measured_hz = 1.0 / measured_dt
    declared, source = (config_hz, "config rate_hz") if config_hz else (header_hz, "file header")
    if not declared:
        detail = f"{measured_hz:.6g} Hz from the mean interval of the clean stretches (no rate declared)"
        slow = measured_hz < SLOWEST_PLAUSIBLE_HZ
        if slow:
            detail += (
                f"; slower than {SLOWEST_PLAUSIBLE_HZ:g} Hz, which no IMU log is: is the time column in "
                "milliseconds? (set the sensor's time_unit_s: 0.001, or its time_unit)"
            )
        return [
            check("sampling_rate", "warn" if slow else "pass", measured_hz, detail),
            check("clock_error_ppm", "pass", None, "no declared rate to compare the timestamps with"),
        ]
    declared = float(declared)
    ratio = measured_hz / declared
    ppm = (ratio - 1.0) * 1e6
    contradicted = max(ratio, 1.0 / ratio) > policy.rate_fail_factor
    detail = f"{measured_hz:.6g} Hz from the mean interval of the clean stretches; {source} says {declared:.6g} Hz"
    if contradicted:
        detail += f": the timestamps contradict the declared rate by a factor {max(ratio, 1 / ratio):.3g}"
    clock = "warn" if abs(ppm) > policy.clock_warn_ppm else "pass"
    clock_detail = (
        f"{ppm:+.0f} ppm of the timestamps' rate against the {source} (warn beyond ±{policy.clock_warn_ppm:g})"
    )
    return [
        check("sampling_rate", "fail" if contradicted else "pass", measured_hz, detail),
        check("clock_error_ppm", clock, ppm, clock_detail),
    ]


def jitter_check(dt: np.ndarray, regular: np.ndarray, nominal: float, jittery: bool, policy, check) -> dict:
    """Spread of the intervals (standard deviation, and the share off the nominal by more than 1 %)."""
    spread, off = jitter_figures(dt, regular, nominal)
    share = spread / nominal
    warn = share > policy.jitter_warn_share or off > policy.jitter_off_warn_share or jittery
    detail = (
        f"interval spread {spread * 1e3:.3g} ms = {share:.2%} of the {nominal * 1e3:.4g} ms nominal; "
        f"{off:.1%} of the intervals more than {OFF_NOMINAL_TOLERANCE:.0%} off it"
    )
    if jittery:
        detail += "; steps alternate so much that they are read as jitter, not gaps"
    return check("jitter", "warn" if warn else "pass", spread, detail)
