"""Checks: sampling and signal quality of an ingested recording, with a verdict per check.

Each check is a dict ``{name, status, value, detail}`` (status pass | warn | fail; written as
:class:`allanflow.contracts.Check`). The thresholds are the config's ``qc:`` section (the schema's
defaults where it says nothing); ``qc.policy`` can override what a triggered (non-pass) check becomes. The
record is also cut into segments at gaps longer than ``gap_fill_max_samples`` and at device resets;
the trim stage keeps the longest segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from allanflow.domain import ACCEL_AXES, AXES, worst  # noqa: F401 - worst: the trim's verdict too
from allanflow.errors import InputError
from allanflow.qc.sampling import ROBUST_POINTS, robust_subsample
from allanflow.stats.robust import mad_sigma, median
from allanflow.units import STANDARD_GRAVITY

MIN_MOTION_WINDOWS = 5  # fewer one-minute windows than this: no motion check


@dataclass(frozen=True)
class Policy:
    """Data-handling settings of the checks (config key ``qc``; the defaults are the config schema's,
    applied when the config is resolved: :meth:`from_config` takes a resolved ``qc`` section)."""

    gap_factor: float  # an interval longer than this many nominal intervals is a gap
    gap_fill_max_samples: int  # gaps of up to this many missing samples are filled, longer ones split
    reject_warn_share: float
    reject_fail_share: float
    jitter_warn_share: float  # standard deviation of the intervals over the nominal interval
    jitter_off_warn_share: float  # share of the intervals more than 1 % off the nominal
    clock_warn_ppm: float
    rate_fail_factor: float  # timestamps contradicting the declared rate by more than this: fail
    held_warn_share: float  # samples repeating the previous one on every axis
    lowpass_r1_tolerance: float  # lag-1 autocorrelation of first differences this far above -0.5
    gravity_warn_share: float
    gravity_fail_share: float
    spike_mads: float
    stuck_min_s: float
    motion_factor: float
    temp_span_warn_c: float
    reorient_deg: float  # still windows whose gravity points further apart than this: a reorientation
    overrides: tuple[tuple[str, str], ...] = ()

    @classmethod
    def from_config(cls, qc: dict) -> Policy:
        """The policy of a resolved ``qc`` section (every threshold present)."""
        qc = dict(qc)
        overrides = tuple(sorted((qc.pop("policy", None) or {}).items()))
        fields = {k: v for k, v in qc.items() if k in cls.__dataclass_fields__}
        return cls(**fields, overrides=overrides)

    @classmethod
    def defaults(cls, **changes) -> Policy:
        """The policy of a config without a ``qc:`` section (the schema's defaults), with ``changes``."""
        from allanflow.runtime.config import section_defaults

        return cls.from_config(section_defaults("qc") | changes)


def check(name: str, status: str, value, detail: str) -> dict:
    """One check's record.

    Parameters
    ----------
    name : str
        The check's name (``"gaps"``, or ``"spikes:ax"`` for one axis).
    status : str
        ``"pass"``, ``"warn"`` or ``"fail"``.
    value : float, int or None
        The check's figure, in the unit its ``detail`` states (SI).
    detail : str
        One sentence for the reader: what was found, with the figures.

    Returns
    -------
    dict
        ``{name, status, value, detail}`` (written as :class:`allanflow.contracts.Check`).
    """
    return {"name": name, "status": status, "value": value, "detail": detail}


def apply_policy(checks: list[dict], policy: Policy) -> list[dict]:
    """The checks with ``qc.policy`` applied: a triggered (non-pass) check whose name, or name before
    ``:``, has an override gets the override's status, and its detail says so.

    Parameters
    ----------
    checks : list of dict
        Records of :func:`check`.
    policy : Policy
        The settings; its ``overrides`` map a check name to a status.

    Returns
    -------
    list of dict
        The checks, in their order, overridden where the policy says.
    """
    overrides = dict(policy.overrides)
    out = []
    for c in checks:
        rule = overrides.get(c["name"], overrides.get(c["name"].split(":")[0]))
        if rule and c["status"] != "pass":
            c = {**c, "status": rule, "detail": f"{c['detail']} [policy: {rule}]"}
        out.append(c)
    return out


# --- sampling -------------------------------------------------------------------------------------


def sampling_checks(t: np.ndarray, meta: dict, sensor: dict, policy: Policy) -> tuple[list[dict], np.ndarray, float]:
    """Rate, clock error, jitter, gaps and time-order checks of the timestamps.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, s.
    meta : dict
        Ingest's metadata (its ``clock``, ``rate_hz_header`` and ``discontinuities``).
    sensor : dict
        The sensor's config (its ``rate_hz``, Hz).
    policy : Policy
        The thresholds.

    Returns
    -------
    checks : list of dict
        The checks (:func:`check`).
    gaps : numpy.ndarray of bool
        Over the intervals ``diff(t)``: True where an interval is a gap.
    nominal : float
        The nominal interval, s: the mean interval of the clean stretches (NaN with fewer than two samples).
    """
    from allanflow.qc.sampling import clean_intervals, jitter_check, rate_checks

    dt = np.diff(t)
    if dt.size == 0:
        return [check("sampling_rate", "fail", None, "fewer than two samples")], np.zeros(0, dtype=bool), math.nan
    nominal, gaps, jittery = clean_intervals(dt, policy.gap_factor)
    generated = meta.get("clock") == "config rate_hz"  # times made from rate_hz: nothing to compare
    config_hz = None if generated else sensor.get("rate_hz")
    out = rate_checks(nominal, config_hz, None if generated else meta.get("rate_hz_header"), policy, check)
    out.append(jitter_check(dt, ~gaps, nominal, jittery, policy, check))
    missing = np.round(dt[gaps] / nominal) - 1
    where = np.flatnonzero(gaps)
    detail = (
        f"{gaps.sum()} gaps, {missing.sum():.0f} missing samples, {float(np.sum(dt[gaps] - nominal)):.3g} s missing"
    )
    if where.size:
        detail += "; first at t = " + ", ".join(f"{t[i]:.3f} s" for i in where[:5])
    out.append(check("gaps", "warn" if gaps.any() else "pass", int(gaps.sum()), detail))
    disc = meta.get("discontinuities", {})
    n_back, n_rep = len(disc.get("backwards", [])), len(disc.get("repeats", []))
    n_spike = len(disc.get("spikes", []))
    n_wrap, n_reset = len(disc.get("wraps", [])), len(disc.get("resets", []))
    status = "warn" if (n_back or n_reset or n_rep or n_spike) else "pass"
    detail = (
        f"{n_back} backwards, {n_rep} repeated, {n_spike} isolated bad timestamps (rejected); {n_wrap} counter "
        f"wraps repaired; {n_reset} device resets"
    )
    out.append(check("time_order", status, n_back + n_rep + n_spike + n_reset, detail))
    return out, gaps, nominal


def segments(
    t: np.ndarray, gaps: np.ndarray, nominal: float, meta: dict, lines: np.ndarray, policy: Policy
) -> list[dict]:
    """Contiguous stretches between gaps too long to fill and device resets.

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, s.
    gaps : numpy.ndarray of bool
        The gap mask over ``diff(t)`` (:func:`sampling_checks`).
    nominal : float
        The nominal interval, s.
    meta : dict
        Ingest's metadata (the lines of device resets).
    lines : numpy.ndarray
        Each sample's line in the raw file.
    policy : Policy
        Its ``gap_fill_max_samples``: a gap missing more samples splits the record.

    Returns
    -------
    list of dict
        Per segment ``{start, stop, t_start_s, t_stop_s, n}``: index range (end exclusive), first and last
        time (s), sample count.
    """
    at = np.flatnonzero(gaps)  # only the gaps' own intervals: a long record has millions of others
    long_gap = at[np.round((t[at + 1] - t[at]) / nominal) - 1 > policy.gap_fill_max_samples]
    reset_lines = {r["line"] for r in meta.get("discontinuities", {}).get("resets", [])}
    breaks = set((long_gap + 1).tolist())
    breaks |= {int(i) for i in np.flatnonzero(np.isin(lines, list(reset_lines)))}
    edges = [0] + sorted(b for b in breaks if 0 < b < t.size) + [t.size]
    return [
        {"start": a, "stop": b, "t_start_s": float(t[a]), "t_stop_s": float(t[b - 1]), "n": b - a}
        for a, b in zip(edges, edges[1:])
        if b > a
    ]


# --- signal ---------------------------------------------------------------------------------------


STAT_CHUNK = 1 << 22  # samples per pass of the statistics below: bounded temporaries on day-long records


def longest_run(values: np.ndarray) -> tuple[int, int]:
    """The longest run of identical consecutive values (the first of equal longest runs), chunk by chunk.
    NaN never equals anything, so it ends every run.

    Parameters
    ----------
    values : numpy.ndarray
        One axis' samples, any unit.

    Returns
    -------
    length : int
        Samples in the run (0 for no values).
    start : int
        Index of its first sample.
    """
    n = values.size
    if n == 0:
        return 0, 0
    best, best_start, open_start = 1, 0, 0  # open_start: where the run reaching the chunk border began
    for lo in range(1, n, STAT_CHUNK):
        hi = min(n, lo + STAT_CHUNK)
        # the stretches of repeats (a value equal to the one before it), usually far fewer than the
        # changes: each is the tail of a run that began one index before it, or at open_start
        edges = np.flatnonzero(np.diff((values[lo:hi] == values[lo - 1 : hi - 1]).view(np.int8), prepend=0, append=0))
        first, stop = edges[0::2], edges[1::2]
        if first.size == 0:
            open_start = hi - 1
            continue
        starts = first + (lo - 1)
        if first[0] == 0:
            starts[0] = open_start
        lengths = stop + lo - starts
        k = int(np.argmax(lengths))
        if lengths[k] > best:
            best, best_start = int(lengths[k]), int(starts[k])
        open_start = int(starts[-1]) if stop[-1] == hi - lo else hi - 1
    return best, best_start


def white_sigma(y: np.ndarray) -> float:
    """White-noise sigma per sample from the spread of successive differences, ``std(diff(y)) / sqrt(2)``:
    insensitive to slow drift. Chunk by chunk, the chunks' moments merged exactly (Chan et al. 1979).

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, SI unit (m/s^2 or rad/s).

    Returns
    -------
    float
        The sigma per sample in the unit of ``y``; NaN with fewer than two samples.

    References
    ----------
    .. [1] T. F. Chan, G. H. Golub and R. J. LeVeque, "Updating formulae and a pairwise algorithm for
       computing sample variances", Stanford CS report STAN-CS-79-773 (1979), section 2 (the pairwise update).
    """
    n = y.size - 1
    if n <= 0:
        return math.nan
    count, mean, m2 = 0, 0.0, 0.0
    for lo in range(0, n, STAT_CHUNK):
        d = np.diff(np.asarray(y[lo : min(n, lo + STAT_CHUNK) + 1], dtype=np.float64))
        chunk_mean = float(d.mean())
        delta, total = chunk_mean - mean, count + d.size
        m2 += float(np.sum((d - chunk_mean) ** 2)) + delta * delta * count * d.size / total
        mean += delta * d.size / total
        count = total
    return math.sqrt(m2 / count) / math.sqrt(2)


def distinct_values(y: np.ndarray) -> np.ndarray:
    """The sorted distinct values of ``y`` (as :func:`numpy.unique`), chunk by chunk: a quantized signal
    has few, so no sorted copy of the whole series is made.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.

    Returns
    -------
    numpy.ndarray
        The distinct values, ascending, in the unit of ``y``.
    """
    levels = np.unique(y[:STAT_CHUNK])
    for lo in range(STAT_CHUNK, y.size, STAT_CHUNK):
        levels = np.union1d(levels, np.unique(y[lo : lo + STAT_CHUNK]))
    return levels


def full_scale(axis: str, sensor: dict) -> float | None:
    """The full-scale limit of an axis, when the sensor config states its range.

    Parameters
    ----------
    axis : str
        ``ax`` .. ``gz``.
    sensor : dict
        The sensor's config: ``accel_range_g`` (g), ``gyro_range_dps`` (deg/s), ``gravity`` (m/s^2).

    Returns
    -------
    float or None
        The limit in SI units (m/s^2 or rad/s); None when the range is unknown.
    """
    if axis in ACCEL_AXES and sensor.get("accel_range_g"):
        return float(sensor["accel_range_g"]) * float(sensor.get("gravity", STANDARD_GRAVITY))
    if axis not in ACCEL_AXES and sensor.get("gyro_range_dps"):
        return math.radians(float(sensor["gyro_range_dps"]))
    if axis not in ACCEL_AXES and sensor.get("format") == "mpu6050-serial":
        return math.radians(250.0)
    return None


def sensor_value(axis: str, value: float, sensor: dict, accel_unit: str = "mg") -> str:
    """A sample value as text in the datasheet's unit, for the checks' messages.

    Parameters
    ----------
    axis : str
        The axis (ax..az: an accelerometer; gx..gz: a gyro).
    value : float
        The value in SI: m/s^2 for an accelerometer, rad/s for a gyro.
    sensor : dict
        The sensor config; its ``gravity`` (m/s^2, default standard gravity) converts to g.
    accel_unit : {"mg", "g"}
        The accelerometer's unit (a full-scale range reads in g, a step or noise in mg).

    Returns
    -------
    str
        E.g. "0.061 mg", "±2 g" without the sign, "0.00763 deg/s".
    """
    if axis in ACCEL_AXES:
        g = float(sensor.get("gravity", STANDARD_GRAVITY))
        return f"{value / g:.4g} g" if accel_unit == "g" else f"{value / g * 1e3:.3g} mg"
    return f"{math.degrees(value):.3g} deg/s"


def axis_checks(axis: str, y: np.ndarray, t: np.ndarray, rate_hz: float, sensor: dict, policy: Policy) -> list[dict]:
    """Saturation, stuck output, resolution and spikes of one axis.

    Parameters
    ----------
    axis : str
        ``ax`` .. ``gz``.
    y : numpy.ndarray
        The axis' samples, SI unit (m/s^2 or rad/s).
    t : numpy.ndarray
        Sample times, s.
    rate_hz : float
        The sampling rate, Hz.
    sensor : dict
        The sensor's config (its range, for saturation).
    policy : Policy
        The thresholds.

    Returns
    -------
    list of dict
        The axis' checks (:func:`check`).
    """
    out = []
    limit = full_scale(axis, sensor)
    if limit is not None:
        edge = limit * (1 - 1e-4)
        n_sat = int(np.count_nonzero(y >= edge) + np.count_nonzero(y <= -edge))
        status = "fail" if n_sat > 0.01 * y.size else ("warn" if n_sat else "pass")
        scale = sensor_value(axis, limit, sensor, accel_unit="g")
        out.append(check(f"saturation:{axis}", status, n_sat, f"{n_sat} samples at the ±{scale} full-scale limit"))
    run, start = longest_run(y)
    run_s = run / rate_hz
    status = "warn" if run_s > policy.stuck_min_s and run > 50 else "pass"
    detail = f"longest run of identical values: {run} samples ({run_s:.3g} s) from t = {t[start]:.3f} s"
    if run >= DEAD_SHARE * y.size and y.size > 50:
        status, detail = "fail", f"dead sensor: {detail}, {run / y.size:.1%} of the record; nothing is fitted"
    out.append(check(f"stuck:{axis}", status, run, detail))
    levels = distinct_values(y)
    steps = np.diff(levels)
    quantum = float(np.min(steps)) if steps.size else 0.0
    noise = white_sigma(y)
    status = "warn" if levels.size < 20 or (quantum > 0 and quantum > 0.5 * noise) else "pass"
    step, white = sensor_value(axis, quantum, sensor), sensor_value(axis, noise, sensor)
    detail = f"{levels.size} distinct values, smallest step {step}, white noise {white} per sample"
    out.append(check(f"resolution:{axis}", status, quantum, detail))
    out.append(spike_check(axis, y, t, policy))
    return out


DEAD_SHARE = 0.9  # one value over this share of the record: the axis is dead, not quiet


def lag1_of_differences(y: np.ndarray) -> float:
    """Lag-1 autocorrelation of the first differences of (the first ROBUST_POINTS of) ``y``, winsorized at
    5 robust sigmas: -0.5 for white noise, closer to 0 (or above) for an output low-pass filtered inside
    the sensor.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.

    Returns
    -------
    float
        The autocorrelation, dimensionless (-0.5 when the differences have no power).
    """
    d = _winsorized(np.diff(np.asarray(y[: ROBUST_POINTS + 1], dtype=np.float64)))
    d -= d.mean()
    power = float(np.dot(d, d))
    return float(np.dot(d[1:], d[:-1]) / power) if power > 0 else -0.5


def _winsorized(z: np.ndarray, sigmas: float = 5.0) -> np.ndarray:
    """z clipped at ``sigmas`` robust sigmas from its median: a reorientation's step or a spike would
    otherwise dominate the power of the differences and pull their autocorrelation towards 0."""
    centre = median(z)
    spread = mad_sigma(z, centre)
    return np.clip(z, centre - sigmas * spread, centre + sigmas * spread) if spread > 0 else z


def lag1(y: np.ndarray) -> float:
    """Lag-1 autocorrelation of (the first ROBUST_POINTS of) ``y`` with its local median removed.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.

    Returns
    -------
    float
        The autocorrelation, dimensionless (0 when the residual has no power).
    """
    z = np.asarray(y[:ROBUST_POINTS], dtype=np.float64)
    z = _winsorized(z - local_median(z))
    power = float(np.dot(z, z))
    return float(np.dot(z[1:], z[:-1]) / power) if power > 0 else 0.0


def filter_time_constant(r1_diff: float, r1_signal: float, rate_hz: float) -> float:
    """Time constant of a first-order low-pass that explains the lag-1 autocorrelations.

    A first-order filter y_k = a y_k-1 + (1 - a) x_k of white noise gives the differences a lag-1
    autocorrelation of -(1 - a)/2; a stronger filter (differences correlated positively) is read from the
    signal's own lag-1 autocorrelation a.

    Parameters
    ----------
    r1_diff : float
        Lag-1 autocorrelation of the first differences, dimensionless.
    r1_signal : float
        Lag-1 autocorrelation of the signal, dimensionless.
    rate_hz : float
        The sampling rate, Hz.

    Returns
    -------
    float
        The time constant -1 / (rate ln a), s; 0 for no filter, infinity for a held output.
    """
    a = 1.0 + 2.0 * r1_diff if r1_diff < 0 else r1_signal
    if not 0 < a < 1:
        return 0.0 if a <= 0 else math.inf
    return -1.0 / (rate_hz * math.log(a))


def lowpass_check(axis: str, y: np.ndarray, rate_hz: float, policy: Policy) -> tuple[dict, float]:
    """Whether the output is low-pass filtered, as an effective noise bandwidth.

    Parameters
    ----------
    axis : str
        ``ax`` .. ``gz``.
    y : numpy.ndarray
        The axis' samples, any unit.
    rate_hz : float
        The sampling rate, Hz.
    policy : Policy
        Its ``lowpass_r1_tolerance``.

    Returns
    -------
    check : dict
        The ``bandwidth:<axis>`` check.
    time_constant : float
        The filter's time constant, s (0 when the output is not filtered).
    """
    r1 = lag1_of_differences(y)
    if r1 <= -0.5 + policy.lowpass_r1_tolerance:
        detail = f"lag-1 autocorrelation of the first differences {r1:+.3f} (white noise: -0.5)"
        return check(f"bandwidth:{axis}", "pass", r1, detail), 0.0
    time_constant = filter_time_constant(r1, lag1(y), rate_hz)
    bandwidth = 1.0 / (4.0 * time_constant) if time_constant > 0 else math.inf
    detail = (
        f"lag-1 autocorrelation of the first differences {r1:+.3f}, not the -0.5 of white noise: the output is "
        f"low-pass filtered, time constant about {time_constant:.3g} s, effective noise bandwidth "
        f"{bandwidth:.3g} Hz of the {rate_hz / 2:.3g} Hz Nyquist band; τ below about 10 time constants "
        "does not follow the white-noise line"
    )
    return check(f"bandwidth:{axis}", "warn", r1, detail), time_constant


def held_check(same: np.ndarray | None, t: np.ndarray, policy: Policy) -> dict:
    """Samples that repeat the previous sample on every axis (a held value of an event-driven logger).

    Parameters
    ----------
    same : numpy.ndarray of bool or None
        Over the samples after the first: True where every axis repeats the previous sample.
    t : numpy.ndarray
        Sample times, s.
    policy : Policy
        Its ``held_warn_share``.

    Returns
    -------
    dict
        The ``held_samples`` check; its value is the count of held samples.
    """
    if same is None or same.size == 0:
        return check("held_samples", "pass", 0, "no samples to compare")
    count = int(np.count_nonzero(same))
    share = count / (same.size + 1)
    edges = np.diff(np.concatenate(([0], same.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    detail = f"{count} samples ({share:.2%}) repeat the previous sample on every axis, in {starts.size} runs"
    if count:
        k = int(np.argmax(stops - starts))
        detail += f"; the longest {int(stops[k] - starts[k])} repeats from t = {t[starts[k]]:.3f} s"
    return check("held_samples", "warn" if share > policy.held_warn_share else "pass", count, detail)


def window_means(y: np.ndarray, window: int) -> np.ndarray:
    """The mean of each whole window of ``window`` samples.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.
    window : int
        Samples per window.

    Returns
    -------
    numpy.ndarray
        One mean per whole window, in the unit of ``y`` (a partial last window is left out).
    """
    n_win = y.size // window
    return np.concatenate(
        [np.zeros(0)]
        + [
            y[lo * window : min(n_win, lo + 4096) * window].reshape(-1, window).mean(axis=1)
            for lo in range(0, n_win, 4096)
        ]
    )


def window_gravity(means: dict[str, np.ndarray], moving: set[int]) -> dict[str, float] | None:
    """The accelerometer vector for the gravity check: per still window its magnitude is what the sensor
    reads, so the vector of the window of median magnitude is used (a reorientation does not average
    two directions).

    Parameters
    ----------
    means : dict of str to numpy.ndarray
        Window means (:func:`window_means`) of ``ax``, ``ay``, ``az``, m/s^2.
    moving : set of int
        Indices of the windows with motion (:func:`motion_windows`), left out when any window is still.

    Returns
    -------
    dict of str to float or None
        The vector, axis -> m/s^2; None without the three axes or any window.
    """
    if len(means) != 3 or min(m.size for m in means.values()) == 0:
        return None
    vectors = np.column_stack(list(means.values()))
    still = np.array([i not in moving for i in range(vectors.shape[0])])
    vectors = vectors[still] if still.any() else vectors
    magnitude = np.linalg.norm(vectors, axis=1)
    k = int(np.argsort(magnitude)[magnitude.size // 2])
    return dict(zip(means, vectors[k].tolist()))


SPIKE_BLOCK = 101  # samples per block of the local median


def local_median(y: np.ndarray, block: int = SPIKE_BLOCK) -> np.ndarray:
    """The median of each block of ``block`` samples, repeated over the block (the tail is one block).

    As robust a local level as a moving median for isolated spikes, at a fraction of the cost: a day at
    1 kHz is 86 million samples per axis.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.
    block : int
        Samples per block.

    Returns
    -------
    numpy.ndarray
        The local level, float64, one value per sample, in the unit of ``y`` (NaN over a block holding a NaN).
    """
    whole = y.size // block * block
    level = np.empty_like(y, dtype=np.float64)
    step = max(1, STAT_CHUNK // block) * block  # whole blocks per pass: no full-length temporaries
    for lo in range(0, whole, step):
        hi = min(whole, lo + step)
        level[lo:hi].reshape(-1, block)[:] = median(y[lo:hi].reshape(-1, block), axis=1)[:, None]
    if whole < y.size:
        level[whole:] = median(y[whole:])
    return level


def spike_check(axis: str, y: np.ndarray, t: np.ndarray, policy: Policy) -> dict:
    """Samples further than ``spike_mads`` robust sigmas from the local median (blocks of SPIKE_BLOCK
    samples). The robust sigma is the MAD of the residuals times 1.4826
    (:func:`allanflow.stats.robust.mad_sigma`): the standard deviation, for normal noise.

    Parameters
    ----------
    axis : str
        ``ax`` .. ``gz``.
    y : numpy.ndarray
        The axis' samples, any unit.
    t : numpy.ndarray
        Sample times, s.
    policy : Policy
        Its ``spike_mads``, in robust sigmas.

    Returns
    -------
    dict
        The ``spikes:<axis>`` check; its value is the count of spikes.
    """
    resid = local_median(y)
    np.subtract(y, resid, out=resid)
    sample = robust_subsample(resid)
    mad = mad_sigma(sample)
    if mad == 0:
        return check(f"spikes:{axis}", "pass", 0, "no spread around the local median (quantized flat signal)")
    bound = policy.spike_mads * mad
    where = np.flatnonzero(np.abs(resid) > bound)  # above bound or below -bound, whatever its sign
    detail = f"{where.size} samples beyond {policy.spike_mads:g} robust sigma of the local median"
    if where.size:
        detail += "; at t = " + ", ".join(f"{t[i]:.3f} s" for i in where[:5])
    return check(f"spikes:{axis}", "warn" if where.size else "pass", int(where.size), detail)


def gravity_checks(means: dict[str, float], sensor: dict, policy: Policy) -> list[dict]:
    """Gravity magnitude, and the tilt from the nearest axis, from the mean accelerometer vector.

    Parameters
    ----------
    means : dict of str to float
        The mean of ``ax``, ``ay``, ``az``, m/s^2 (no check without all three).
    sensor : dict
        Its ``gravity``, m/s^2 (standard gravity when absent).
    policy : Policy
        Its ``gravity_warn_share`` and ``gravity_fail_share``.

    Returns
    -------
    list of dict
        The ``gravity`` (value in m/s^2) and ``tilt`` (deg) checks.
    """
    if len(means) != 3:
        return []
    axes, values = list(means), np.array(list(means.values()))
    g = float(sensor.get("gravity", STANDARD_GRAVITY))
    magnitude = float(np.linalg.norm(values))
    off = magnitude / g - 1
    status = (
        "fail" if abs(off) > policy.gravity_fail_share else ("warn" if abs(off) > policy.gravity_warn_share else "pass")
    )
    out = [
        check("gravity", status, magnitude, f"|mean acceleration| = {magnitude:.5g} m/s^2, {off:+.2%} from {g} m/s^2")
    ]
    if magnitude > 0:
        tilt = math.degrees(math.acos(min(1.0, float(np.max(np.abs(values))) / magnitude)))
        nearest = axes[int(np.argmax(np.abs(values)))]
        out.append(check("tilt", "pass", tilt, f"gravity is {tilt:.2f} deg from the {nearest} axis"))
    return out


def motion_windows(y: np.ndarray, window: int, policy: Policy) -> set[int]:
    """One-minute windows whose variance is above ``motion_factor`` times the median window variance.

    Parameters
    ----------
    y : numpy.ndarray
        One axis' samples, any unit.
    window : int
        Samples per window.
    policy : Policy
        Its ``motion_factor``.

    Returns
    -------
    set of int
        Indices of the windows with motion (none with fewer than MIN_MOTION_WINDOWS windows).
    """
    n_win = y.size // window
    if n_win < MIN_MOTION_WINDOWS:
        return set()
    rows = max(1, STAT_CHUNK // window)  # windows per pass: var() would copy the whole series at once
    var = np.concatenate(
        [
            y[lo * window : min(n_win, lo + rows) * window].reshape(-1, window).var(axis=1)
            for lo in range(0, n_win, rows)
        ]
    )
    return set(np.flatnonzero(var > policy.motion_factor * median(var)).tolist())


def motion_check(events: set[int], t: np.ndarray, window: int, policy: Policy) -> list[dict]:
    """The motion check over the windows that any axis found moving.

    Parameters
    ----------
    events : set of int
        Indices of the windows with motion.
    t : numpy.ndarray
        Sample times, s.
    window : int
        Samples per window.
    policy : Policy
        Its ``motion_factor``.

    Returns
    -------
    list of dict
        The ``motion`` check (none with fewer than MIN_MOTION_WINDOWS windows).
    """
    n_win = t.size // window
    if n_win < MIN_MOTION_WINDOWS:
        return []
    events = sorted(events)
    detail = f"{len(events)} of {n_win} one-minute windows with variance above {policy.motion_factor:g}x the median"
    if events:
        detail += "; at t = " + ", ".join(f"{t[i * window]:.0f} s" for i in events[:5])
    return [check("motion", "warn" if events else "pass", len(events), detail)]


def temperature_check(temp: np.ndarray) -> dict:
    """The whole record's temperature, for the record: it includes the warm-up and any stretch the trim
    cuts, so it sets no status of its own. The analysed stretch is judged (warn or fail, by span and
    ramp) by the trim stage's ``temperature`` check.

    Parameters
    ----------
    temp : numpy.ndarray
        The temperature samples, degC.

    Returns
    -------
    dict
        The ``temperature:record`` check; its value is the span, degC.
    """
    k = max(1, temp.size // 20)
    drift = float(np.mean(temp[-k:]) - np.mean(temp[:k]))
    span = float(temp.max() - temp.min())
    detail = (
        f"whole record {temp.min():.2f} to {temp.max():.2f} degC, drift {drift:+.2f} degC start to end "
        "(with the warm-up; the analysed stretch is judged in 'temperature')"
    )
    return check("temperature:record", "pass", span, detail)


def run_checks(samples, meta: dict, sensor: dict, policy: Policy) -> dict:
    """All checks of one ingested session.

    Parameters
    ----------
    samples : polars.DataFrame or table
        The samples (``t`` in s, axes in SI units, ``temp_c`` in degC, ``line``): a DataFrame or a table of
        :func:`allanflow.files.stage_table` (read column by column).
    meta : dict
        Ingest's metadata.
    sensor : dict
        The sensor's config.
    policy : Policy
        The thresholds.

    Returns
    -------
    dict
        ``{status, checks, segments, nominal_dt_s, windows, filter_time_constant_s, reorient_deg,
        gravity}``: the worst status, the checks, the segments (:func:`segments`), the nominal interval
        (s), the one-minute windows (their size, the moving ones, the accelerometer means), each axis'
        filter time constant (s), the reorientation threshold (deg) and gravity (m/s^2).

    Raises
    ------
    InputError
        When the timestamps do not advance (no sampling interval).
    """
    out: list[dict] = []
    if meta.get("status") == "fail":
        out.append(check("ingest", "fail", None, meta.get("reason", "ingest failed")))
        return {"status": "fail", "checks": out, "segments": [], "nominal_dt_s": None}
    n_data = meta.get("n_samples", 0) + meta.get("n_rejects", 0)
    share = meta.get("n_rejects", 0) / n_data if n_data else 1.0
    status = "fail" if share > policy.reject_fail_share else ("warn" if share > policy.reject_warn_share else "pass")
    out.append(
        check(
            "rejected_lines",
            status,
            meta.get("n_rejects", 0),
            f"{meta.get('n_rejects', 0)} of {n_data} data lines rejected ({share:.3%})",
        )
    )
    for warning in meta.get("warnings", []):
        out.append(check("ingest_warning", "warn", None, warning))
    from allanflow.schemas import Samples, violations  # pandera: imported by the stages that check schemas

    problems = violations(Samples, samples)
    out.append(
        check(
            "schema",
            "fail" if problems else "pass",
            len(problems),
            "; ".join(problems) or "samples conform to the schema",
        )
    )
    if problems:
        return {"status": "fail", "checks": out, "segments": [], "nominal_dt_s": None}
    t = samples["t"].to_numpy()
    sampling, gaps, nominal = sampling_checks(t, meta, sensor, policy)
    out += sampling
    if not (math.isfinite(nominal) and nominal > 0):
        raise InputError(f"no sampling interval: the {t.size} samples' timestamps do not advance")
    rate_hz = 1.0 / nominal
    window = max(10, int(round(60 * rate_hz)))
    means: dict[str, np.ndarray] = {}
    moving: set[int] = set()
    same: np.ndarray | None = None
    filters: dict[str, float] = {}
    for axis in [a for a in AXES if a in samples.columns]:  # each axis is read once, for all its checks
        y = samples[axis].to_numpy()
        out += axis_checks(axis, y, t, rate_hz, sensor, policy)
        bandwidth, time_constant = lowpass_check(axis, y, rate_hz, policy)
        filters[axis] = time_constant if math.isfinite(time_constant) else 0.0
        out.append(bandwidth)
        if axis in ACCEL_AXES:
            means[axis] = window_means(y, window) if t.size >= window * MIN_MOTION_WINDOWS else np.array([np.mean(y)])
        moving |= motion_windows(y, window, policy)
        repeats = y[1:] == y[:-1]
        same = repeats if same is None else (same & repeats)
    out.append(held_check(same, t, policy))
    gravity_means = window_gravity(means, moving)
    out += gravity_checks(gravity_means or {}, sensor, policy)
    out += motion_check(moving, t, window, policy)
    if "temp_c" in samples.columns:
        out.append(temperature_check(samples["temp_c"].to_numpy()))
    out = apply_policy(out, policy)
    segs = segments(t, gaps, nominal, meta, samples["line"].to_numpy(), policy) if t.size > 1 else []
    windows = {
        "window": window,
        "moving": sorted(moving),
        "accel_means": np.column_stack(list(means.values())).tolist()
        if len(means) == 3 and means["ax"].size > 1
        else [],
    }
    return {
        "status": worst(c["status"] for c in out),
        "checks": out,
        "segments": segs,
        "nominal_dt_s": nominal,
        "windows": windows,
        "filter_time_constant_s": filters,
        "reorient_deg": policy.reorient_deg,
        "gravity": float(sensor.get("gravity", STANDARD_GRAVITY)),
    }


def run(samples_path: str, settings: dict, out: str) -> dict:
    """The checks stage: samples.parquet -> checks.json (:class:`allanflow.contracts.Checks`).

    Parameters
    ----------
    samples_path : str
        The session's samples.parquet.
    settings : dict
        The stage's settings: ``sensor`` and the resolved ``qc`` section.
    out : str
        The checks.json to write.

    Returns
    -------
    allanflow.contracts.Checks
        What was written.
    """
    from allanflow.contracts import Checks
    from allanflow.files import stage_table

    samples = stage_table(samples_path)  # a long record one column at a time: it does not fit whole
    meta = samples.meta
    result = run_checks(samples, meta, settings["sensor"], Policy.from_config(settings["qc"]))
    ingest = {k: v for k, v in meta.items() if k not in ("header",)}
    checks = Checks.from_json(result | {"ingest": ingest, "ingest_header": meta.get("header", {})})
    checks.write(out)
    return checks
