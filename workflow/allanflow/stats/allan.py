"""Allan-family deviations of rate data, Stable32-exact, with noise identification and EDF bounds.

Public entry point: :func:`allan_deviation`. ``y`` is rate data sampled at ``rate_hz`` (acceleration in
m/s^2, angular rate in rad/s, or fractional frequency); the deviation has the unit of ``y``. Internally
``y`` is made mean-free and integrated in float64 to the phase ``x`` (x[k] = tau0 * sum(y[:k])), so a
gravity offset on the Z axis costs no digits: every estimator is a difference of ``x`` and does not see
the mean.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import polars as pl

from allanflow.errors import InputError
from allanflow.stats import allan_kernels
from allanflow.stats.confidence import Estimator, chi2_bounds, edf, noise_ids, theo1_edf, theo1_noise_id

KINDS: dict[str, Estimator] = {
    "standard": Estimator(d=2, overlapping=False),
    "overlapping": Estimator(d=2, overlapping=True),
    "modified": Estimator(d=2, overlapping=True, modified=True),
    "hadamard": Estimator(d=3, overlapping=False),
    "overlapping_hadamard": Estimator(d=3, overlapping=True),
    "total": Estimator(d=2, overlapping=True, total=True),
}

# Howe's Theo1 family (see theo1_table): raw Theo1, Theo1 with Stable32's ThêoBR bias removal, and
# ThêoH, the hybrid of overlapping ADEV at short tau and ThêoBR at long tau.
THEO_KINDS = ("theo1", "theobr", "theoh")
# The total estimators built on reflected subsequences (see total_rows): MTOT, TTOT and HTOT.
TOTAL_KINDS = ("modified_total", "time_total", "hadamard_total")
ALL_KINDS = (*KINDS, *TOTAL_KINDS, *THEO_KINDS)
STABLE32_THEOBR_LADDER = 6  # the ThêoBR factor's ladder divisor (see theobr_factor)

TauSpec = str | int | Sequence[int]


def max_averaging_factor(kind: str, n_phase: int) -> int:
    """Largest averaging factor Stable32 reports for a record (its grid stops where the EDF runs out).

    Parameters
    ----------
    kind : str
        A Greenhall-EDF kind of :func:`allan_deviation` (``"standard"`` ... ``"total"``).
    n_phase : int
        Number of phase points N (rate samples + 1).

    Returns
    -------
    int
        (N - 1) // 2 for TOTDEV, (N - 1) // 5 for ADEV and HDEV, (N - 1) // 4 otherwise [samples].
    """
    if kind == "total":
        return (n_phase - 1) // 2
    if kind in TOTAL_KINDS:
        return (n_phase - 1) // 3
    if kind in ("standard", "hadamard"):
        return (n_phase - 1) // 5
    return (n_phase - 1) // 4


MAX_POINTS_PER_DECADE = 1000


def averaging_factors(taus: TauSpec, m_max: int) -> np.ndarray:
    """The sorted unique averaging factors m (1 <= m <= m_max) that a tau specification asks for.

    Parameters
    ----------
    taus : {"octave", "decade", "all"}, int or sequence of int
        ``"octave"``: 1, 2, 4, ...; ``"decade"``: 1, 2, 4, 10, 20, 40, ...; ``"all"``: every m; an int n
        (1 to ``MAX_POINTS_PER_DECADE``): n log-spaced points per decade, rounded to unique integers; a
        sequence: those m (integers >= 1).
    m_max : int
        Largest factor kept [samples].

    Returns
    -------
    numpy.ndarray
        Sorted unique int64 factors.

    Raises
    ------
    ValueError
        One line naming ``taus`` for anything else.
    """
    if isinstance(taus, str):
        if taus not in ("all", "octave", "decade"):
            raise ValueError(f"taus: unknown spec {taus!r}, expected octave, decade, all, an int or a list")
    elif isinstance(taus, (int, np.integer)) and not isinstance(taus, (bool, np.bool_)):
        if not 1 <= taus <= MAX_POINTS_PER_DECADE:
            raise ValueError(f"taus: points per decade must be 1 to {MAX_POINTS_PER_DECADE}, got {taus}")
    else:
        return _explicit_factors(taus, m_max)
    if m_max < 1:
        return np.zeros(0, dtype=np.int64)
    if taus == "all":
        ms = np.arange(1, m_max + 1)
    elif taus == "octave":
        ms = 2 ** np.arange(int(np.log2(m_max)) + 1)
    elif taus == "decade":
        decades = 10 ** np.arange(int(np.log10(m_max)) + 1)
        ms = np.outer(decades, [1, 2, 4]).ravel()
    else:
        n_points = int(np.floor(np.log10(m_max) * taus)) + 1
        ms = np.unique(np.round(10 ** (np.arange(n_points) / taus)).astype(np.int64))
    ms = np.unique(ms.astype(np.int64))
    return ms[(ms >= 1) & (ms <= m_max)]


def _explicit_factors(taus, m_max: int) -> np.ndarray:
    """A sequence of averaging factors: integers >= 1 (those the record allows are kept)."""
    if isinstance(taus, (float, np.floating, bool, np.bool_)) or not hasattr(taus, "__iter__"):
        raise ValueError(f"taus: expected octave, decade, all, an int or a list of integers, got {taus!r}")
    values = np.asarray(list(taus))
    if values.ndim != 1 or values.dtype == bool or not np.issubdtype(values.dtype, np.number):
        raise ValueError("taus: averaging factors must be a flat list of integers")
    if np.issubdtype(values.dtype, np.complexfloating):
        raise ValueError("taus: averaging factors must be integers, got complex numbers")
    if not np.issubdtype(values.dtype, np.integer):
        if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
            raise ValueError("taus: averaging factors must be integers (got non-integer values)")
    if values.size and values.min() < 1:
        raise ValueError("taus: averaging factors must be >= 1")
    ms = np.unique(np.minimum(values, np.iinfo(np.int64).max // 4).astype(np.int64))
    return ms[ms <= max(m_max, 0)]


def rate_data(y) -> tuple[np.ndarray, int]:
    """Validated rate data as float64 of magnitude <= 1, offset removed, and its power-of-two scale.

    The offset is removed in the input's own precision before converting: an integer record by its
    exact minimum (int64 counts near 2^62 keep their digits), a long double one by its mean in long
    double; float64 and narrower keep theirs (the phase removes the mean). Dividing by a power of two is
    exact and keeps every later square inside the float64 range.

    Parameters
    ----------
    y : array_like
        Rate samples [any unit], one-dimensional, finite, real.

    Returns
    -------
    values : numpy.ndarray
        float64 samples divided by 2^exponent [unit of y / 2^exponent].
    exponent : int
        The power of two (0 for an all-zero record).

    Raises
    ------
    ValueError
        One line for anything but finite one-dimensional real numbers (naming the first bad index).
    """
    values = np.asarray(y)
    if values.ndim != 1:
        raise ValueError(f"y must be one-dimensional, got shape {values.shape}")
    kind = values.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"y must hold real numbers, got dtype {values.dtype}")
    if kind == "f":
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(f"y must be finite: y[{bad[0]}] is {values[bad[0]]} ({bad.size} such values)")
        if values.dtype.itemsize > 8:
            values = values - values.mean()
    elif values.size:  # integers: minus their minimum, exactly (in 64-bit unsigned arithmetic)
        wide = values.astype(np.uint64 if kind == "u" else np.int64)
        low = wide.min()
        values = (wide.view(np.uint64) - low.view(np.uint64)).astype(np.float64)
    values = np.asarray(values, dtype=np.float64)
    peak = float(np.max(np.abs(values))) if values.size else 0.0
    exponent = math.frexp(peak)[1] if peak > 0 else 0
    return np.ascontiguousarray(np.ldexp(values, -exponent)), exponent


def rate_to_phase(y: np.ndarray, tau0: float) -> np.ndarray:
    """Mean-free phase of rate data: x[0] = 0, x[k] = tau0 * sum(y[:k] - mean(y)).

    Parameters
    ----------
    y : numpy.ndarray
        Rate samples [unit of y].
    tau0 : float
        Sampling interval [s].

    Returns
    -------
    numpy.ndarray
        N + 1 float64 phase points [unit of y * s] (a single 0 for an empty record).
    """
    y = np.ascontiguousarray(y, dtype=np.float64)
    if y.size == 0:
        return np.zeros(1)
    return allan_kernels.mean_free_phase(y, float(tau0))


# Below and above these magnitudes, scaling by a power of two could leave the normal range of float64
# (in a block sum or in the scale itself); such records take the general path of rate_data.
_FAST_PEAK_MIN, _FAST_PEAK_MAX = 2.0**-900, 2.0**900


def unit_phase(y) -> tuple[np.ndarray, int]:
    """The phase (tau0 = 1) of :func:`rate_data`'s scaled y, and the exponent it was scaled by.

    Float records are read in three streaming passes without a scaled copy: the first gives the block
    sums (finite only if every value is) and the peak; the scaling by a power of two is exact, so the
    phase equals ``rate_to_phase(rate_data(y)[0], 1.0)`` bit for bit. Anything else takes that path.

    Parameters
    ----------
    y : array_like
        Rate samples [any unit].

    Returns
    -------
    x : numpy.ndarray
        Mean-free phase of y / 2^exponent with tau0 = 1 (N + 1 points).
    exponent : int
        The power of two y was divided by.

    Raises
    ------
    ValueError
        As :func:`rate_data`.
    """
    values = np.asarray(y)
    if values.ndim == 1 and values.size and values.dtype.kind == "f" and values.dtype.itemsize <= 8:
        values = np.ascontiguousarray(values, dtype=np.float64)
        peak, raw_sums = allan_kernels.peak_and_block_sums(values, 1.0, 0.0)
        if np.all(np.isfinite(raw_sums)) and _FAST_PEAK_MIN <= peak <= _FAST_PEAK_MAX:
            exponent = math.frexp(peak)[1]
            return allan_kernels.mean_free_phase(values, 1.0, math.ldexp(1.0, -exponent), raw_sums), exponent
    unit_y, exponent = rate_data(y)
    return rate_to_phase(unit_y, 1.0), exponent


def _reflect(x: np.ndarray) -> np.ndarray:
    """The total-deviation extension of x: reflected copies of the interior at both ends (3N-4 points)."""
    left = 2.0 * x[0] - x[1:-1][::-1]
    right = 2.0 * x[-1] - x[1:-1][::-1]
    return np.concatenate([left, x, right])


def _sums_and_counts(x: np.ndarray, ms: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw squared-difference sums and the number of terms in each, per averaging factor."""
    n = x.size
    if kind == "overlapping":
        return allan_kernels.overlapping_diff_sums(x, ms, 2), n - 2 * ms
    if kind == "overlapping_hadamard":
        return allan_kernels.overlapping_diff_sums(x, ms, 3), n - 3 * ms
    if kind == "standard":
        return allan_kernels.strided_diff_sums(x, ms, 2), (n - 1) // ms - 1
    if kind == "hadamard":
        return allan_kernels.strided_diff_sums(x, ms, 3), (n - 1) // ms - 2
    if kind == "modified":
        return allan_kernels.modified_sums(x, ms), n - 3 * ms + 1
    if kind == "total":
        ext = _reflect(x)
        sums = np.empty(ms.size)
        mid = n - 2  # first index of x inside ext
        for k, m in enumerate(ms):
            centre = ext[mid + 1 : mid + n - 1]
            d = ext[mid + 1 - m : mid + n - 1 - m] - 2.0 * centre + ext[mid + 1 + m : mid + n - 1 + m]
            sums[k] = np.dot(d, d)
        return sums, np.full(ms.size, n - 2)
    raise ValueError(f"kind: unknown {kind!r}, expected one of {', '.join(KINDS)}")


def _variance(sums: np.ndarray, counts: np.ndarray, ms: np.ndarray, tau0: float, kind: str) -> np.ndarray:
    tau = ms * tau0
    if kind in ("hadamard", "overlapping_hadamard"):
        return sums / (6.0 * tau**2 * counts)
    if kind == "modified":
        return sums / (2.0 * ms**2 * tau**2 * counts)
    return sums / (2.0 * tau**2 * counts)


def allan_deviation(
    y: np.ndarray,
    rate_hz: float,
    taus: TauSpec = "octave",
    kind: str = "overlapping",
    confidence: float = 0.683,
    *,
    theobr_ladder: int = STABLE32_THEOBR_LADDER,
) -> pl.DataFrame:
    """Allan-family deviation of rate data ``y`` sampled at ``rate_hz``, as Stable32 computes it.

    Parameters
    ----------
    y : array_like
        Rate samples, one-dimensional, finite, real (acceleration [m/s^2], angular rate [rad/s] or
        fractional frequency [1]); integer counts are taken exactly. The mean is removed and the phase
        x[k] = tau0 * sum(y[:k]) is formed internally.
    rate_hz : float
        Sampling rate [Hz]; tau0 = 1 / rate_hz [s].
    taus : {"octave", "decade", "all"}, int or sequence of int
        The averaging factors m (tau = m tau0): octaves 1, 2, 4, ...; decades 1, 2, 4, 10, 20, ...;
        every m; an int n: n log-spaced factors per decade; or the listed factors (those the record can
        estimate are kept). For the Theo1 kinds the grid starts at m = 10 and holds even m only (see
        :func:`theo1_factors`).
    kind : str
        ``"standard"`` (ADEV, SP 1065 eqs. (6)-(7)), ``"overlapping"`` (OADEV, eq. (11)), ``"modified"``
        (MDEV, eq. (14)), ``"hadamard"`` (HDEV, eqs. (17)-(18)), ``"overlapping_hadamard"`` (OHDEV,
        eq. (20)), ``"total"`` (TOTDEV, eq. (25)); ``"modified_total"``, ``"time_total"``,
        ``"hadamard_total"`` (MTOT, TTOT, HTOT, SP 1065 eqs. (27)-(28): see :func:`total_rows`); ``"theo1"`` (Howe's Theo1, eq. (30), no bias
        correction), ``"theobr"`` (Theo1 times the ThêoBR bias factor of SP 1065, as Stable32
        corrects it) or ``"theoh"`` (SP 1065's ThêoH: OADEV up to 20 % of the record, ThêoBR
        beyond). See :func:`theo1_table` for the Theo1 rows.
    confidence : float
        Two-sided confidence of the bounds, in (0, 1); 0.683 is Stable32's default.
    theobr_ladder : int
        The ThêoBR bias factor's ladder runs over floor(N / theobr_ladder) - 2 matched taus (see
        :func:`theobr_factor`): 6 as Stable32 and SP 1065 take it (the default, its tables exact), 30 as
        Howe, McGee-Taylor & Tasset 2006 give it, which scatters the factor about 2.5x less (white FM,
        3000 points: standard deviation 0.10 against 0.24). Used by the Theo1 kinds only.

    Returns
    -------
    polars.DataFrame
        One row per usable averaging factor, sorted by ``m``: ``m`` (int, the averaging factor, Stable32's
        AF), ``tau_s`` (averaging time [s]: m tau0, and 0.75 m tau0 for Theo1 rows), ``dev`` (deviation
        [unit of y]), ``dev_lo``/``dev_hi`` (bounds at ``confidence`` [unit of y]; NaN where no EDF
        applies), ``n_terms`` (terms in the estimator, Stable32's ``#``), ``alpha`` (noise exponent of
        S_y(f) ~ f^alpha behind the EDF) and ``edf`` (equivalent degrees of freedom).

    Raises
    ------
    ValueError
        One line naming the argument: non-finite or non-real ``y``, a bad ``rate_hz``, ``taus``,
        ``kind`` or ``confidence``, or (:class:`RecordTooShort`, also an
        :class:`allanflow.errors.InputError`) a record too short for Theo1.

    References
    ----------
    W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008): the equations above;
    noise identification by the lag-1 ACF or the B1 and R(n) ratios, see
    :func:`allanflow.stats.confidence.noise_ids`; bounds from chi-squared with the EDF of C. A. Greenhall
    and W. J. Riley, "Uncertainty of stability variances based on finite differences", Proc. 35th PTTI
    (2003), see :func:`allanflow.stats.confidence.greenhall_edf` (TOTDEV: SP 1065 Table 7; Theo1: Howe's
    EDF, :func:`allanflow.stats.confidence.theo1_edf`), interval SP 1065 eq. (45).
    """
    if not isinstance(kind, str) or kind not in ALL_KINDS:
        raise ValueError(f"kind: unknown {kind!r}, expected one of {', '.join(ALL_KINDS)}")
    confidence = _real("confidence", confidence)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    rate_hz = _real("rate_hz", rate_hz)
    if not (math.isfinite(rate_hz) and rate_hz > 0 and math.isfinite(1.0 / rate_hz)):
        raise ValueError(f"rate_hz must be a finite positive number, got {rate_hz}")
    tau0 = 1.0 / rate_hz
    # The deviation of rate data does not depend on tau0 (it cancels between the phase and tau), so it
    # is computed with tau0 = 1 on data scaled to magnitude <= 1: no intermediate overflows.
    x, exponent = unit_phase(y)
    if kind in THEO_KINDS:
        return theo1_table(x, exponent, taus, kind, tau0, confidence, _ladder(theobr_ladder))
    if _is_grid_spec(taus):
        ms = averaging_factors(taus, max_averaging_factor(kind, x.size))
    else:  # explicit averaging factors: every one the record can estimate
        ms = averaging_factors(taus, x.size)
    if kind in TOTAL_KINDS:
        if _is_grid_spec(taus):
            ms = np.unique(np.array([_snap_total(int(m), x.size) for m in ms], dtype=np.int64))
        return total_rows(x, exponent, ms, kind, tau0, confidence)
    return _allan_rows(x, exponent, ms, kind, tau0, confidence)


def _is_grid_spec(taus) -> bool:
    """A named grid or points per decade (rather than a list of averaging factors)."""
    return isinstance(taus, (str, int, np.integer)) and not isinstance(taus, (bool, np.bool_))


def _allan_rows(x, exponent: int, ms: np.ndarray, kind: str, tau0: float, confidence: float) -> pl.DataFrame:
    """The rows of a Greenhall-EDF kind (every kind but the Theo1 family) at the factors ``ms``."""
    ms = ms[_term_count(ms, x.size, kind) >= 1]
    if ms.size == 0:
        return empty_result()
    sums, counts = _sums_and_counts(x, ms, kind)
    with np.errstate(over="ignore"):  # an overflow is _check_finite's to report, in one line
        dev = np.ldexp(np.sqrt(_variance(sums, counts, ms, 1.0, kind)), exponent)
        tau_s = ms * tau0
    _check_finite(dev, tau_s)
    estimator = KINDS[kind]
    d_max = 3 if estimator.d == 3 else 2
    alphas = noise_ids(x, ms, 1.0, d_max)
    edfs = np.array([edf(estimator, int(a), int(m), x.size) for a, m in zip(alphas, ms)])
    return _table(ms, tau_s, dev, edfs, counts, alphas, confidence)


def _check_finite(dev: np.ndarray, tau_s: np.ndarray) -> None:
    if not (np.all(np.isfinite(dev)) and np.all(np.isfinite(tau_s))):
        raise ValueError("y: the deviation (or tau) exceeds the float64 range; rescale the data")


def _table(ms, tau_s, dev, edfs, counts, alphas, confidence: float) -> pl.DataFrame:
    lo, hi = chi2_bounds(dev, edfs, confidence)
    return pl.DataFrame(
        {
            "m": np.asarray(ms, dtype=np.int64),
            "tau_s": tau_s,
            "dev": dev,
            "dev_lo": lo,
            "dev_hi": hi,
            "n_terms": np.asarray(counts).astype(np.int64),
            "alpha": np.asarray(alphas, dtype=np.int64),
            "edf": np.asarray(edfs, dtype=np.float64),
        }
    )


def _ladder(value) -> int:
    """The ThêoBR ladder divisor: an integer >= 6 (a shorter ladder would pass the record's end)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 6:
        raise ValueError(f"theobr_ladder must be an integer >= 6, got {value!r}")
    return int(value)


def _real(name: str, value) -> float:
    """``value`` as a float, or a one-line ValueError naming it (bools and strings are not numbers)."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def _term_count(ms: np.ndarray, n_phase: int, kind: str) -> np.ndarray:
    return {
        "overlapping": n_phase - 2 * ms,
        "overlapping_hadamard": n_phase - 3 * ms,
        "standard": (n_phase - 1) // np.maximum(ms, 1) - 1,
        "hadamard": (n_phase - 1) // np.maximum(ms, 1) - 2,
        "modified": n_phase - 3 * ms + 1,
        "total": np.full(ms.size, n_phase - 2),
    }[kind]


def empty_result() -> pl.DataFrame:
    """A result table of :func:`allan_deviation` with no rows.

    Returns
    -------
    polars.DataFrame
        Columns m (Int64), tau_s, dev, dev_lo, dev_hi (Float64), n_terms, alpha (Int64), edf (Float64).
    """
    return pl.DataFrame(
        schema={
            "m": pl.Int64,
            "tau_s": pl.Float64,
            "dev": pl.Float64,
            "dev_lo": pl.Float64,
            "dev_hi": pl.Float64,
            "n_terms": pl.Int64,
            "alpha": pl.Int64,
            "edf": pl.Float64,
        }
    )


# --- MTOT, TTOT and HTOT ---------------------------------------------------------------------------

# Stable32's HTOT bias correction (Howe et al. 2000, Table 2): HTOT / HVAR - 1 per FM noise type, applied
# for m > 1 (PM noises: none).
HTOT_BIAS = {0: -0.005, -1: -0.149, -2: -0.229, -3: -0.283, -4: -0.321}
# The total estimators read 9 m points per subsequence: rows beyond this many reads are computed on
# every b-th phase point (see total_stride), about 0.2 s each.
TOTAL_EXACT_POINTS = 20_000_000
TOTAL_EDF_FROM_M = 16  # below it the rows take the Greenhall EDF of MVAR (MTOT, TTOT) or OHVAR (HTOT)
MTOT_EDF = {2: (1.90, 2.10), 1: (1.20, 1.40), 0: (1.10, 1.20), -1: (0.85, 0.50), -2: (0.75, 0.31)}
HTOT_EDF = {2: (0.559, 1.004), 1: (0.868, 1.140), 0: (0.938, 1.696), -1: (2.554, 0.974), -2: (3.149, 1.276)}


def total_rows(x: np.ndarray, exponent: int, ms: np.ndarray, kind: str, tau0: float, confidence: float) -> pl.DataFrame:
    """Rows of the modified, time and Hadamard total deviations on the unit phase ``x``.

    Parameters
    ----------
    x : numpy.ndarray
        Phase with tau0 = 1 of the rate scaled by 2^-exponent.
    exponent : int
        The power of two of the scaling.
    ms : numpy.ndarray
        Averaging factors [samples] (those with no term are dropped).
    kind : {"modified_total", "time_total", "hadamard_total"}
        MTOT (NIST SP 1065 eq. (27)), TTOT (eq. (28), tau / sqrt(3) times MTOT, in [unit of y * s]) or
        HTOT (the rate's subsequences; OHDEV at m = 1; Stable32's bias correction by noise type).
    tau0 : float
        Sampling interval [s].
    confidence : float
        Two-sided confidence of the bounds.

    Returns
    -------
    polars.DataFrame
        The columns of :func:`allan_deviation`. A row whose subsequences would read more than
        ``TOTAL_EXACT_POINTS`` points is computed on every b-th phase point (:func:`total_stride`). EDF:
        Greenhall's for MVAR (MTOT, TTOT) or OHVAR (HTOT)
        below m = 16, beyond it b N / m - c (MTOT, TTOT) or (N / m) / (b0 + b1 m / N) (HTOT) with the
        coefficients of Howe & Vernotte 1999 and Howe et al. 2000 (as tabulated by W. J. Riley,
        "Confidence intervals and bias corrections for the Stable32 variance functions", 2000).

    References
    ----------
    D. A. Howe and F. Vernotte, "Generalization of the total variance approach to the modified Allan
    variance", Proc. 31st PTTI (1999); D. A. Howe, R. L. Beard, C. A. Greenhall, F. Vernotte and W. J.
    Riley, "A total estimator of the Hadamard function used for GPS operations", Proc. 32nd PTTI (2000);
    NIST SP 1065 (2008), eqs. (27)-(28) and its Hadamard total variance.
    """
    n = x.size
    hadamard = kind == "hadamard_total"
    ms = ms[_total_count(n, ms, 1, hadamard) >= 1]
    if ms.size == 0:
        return empty_result()
    alphas = noise_ids(x, ms, 1.0, 3 if hadamard else 2)
    strides = np.array([total_stride(int(m), n) for m in ms], dtype=np.int64)
    var, counts = np.empty(ms.size), np.empty(ms.size, dtype=np.int64)
    n_used = (n - 1) // strides + 1
    for b in np.unique(strides):
        rows = np.flatnonzero(strides == b)
        xb = np.ascontiguousarray(x[::b])
        m_b = ms[rows] // b
        counts[rows] = _total_count(xb.size, m_b, 1, hadamard)
        if hadamard:
            var[rows] = _htot_variance(xb, b, m_b, alphas[rows])
        else:
            sums = allan_kernels.reflected_total_sums(xb, m_b)
            var[rows] = sums / (2.0 * ms[rows].astype(np.float64) ** 2 * counts[rows])
    with np.errstate(over="ignore"):  # an overflow is _check_finite's to report, in one line
        dev = np.ldexp(np.sqrt(var), exponent)
        if kind == "time_total":
            dev = dev * ms * tau0 / math.sqrt(3.0)
        tau_s = ms * tau0
    _check_finite(dev, tau_s)
    edfs = np.array(
        [_total_edf(kind, int(a), int(m // b), int(nb)) for a, m, b, nb in zip(alphas, ms, strides, n_used)]
    )
    return _table(ms, tau_s, dev, edfs, counts, alphas, confidence)


def _total_count(n_phase: int, ms: np.ndarray, stride: int, hadamard: bool) -> np.ndarray:
    """Subsequences of the total estimators on every ``stride``-th of n_phase points (OHDEV's at m = 1)."""
    n_b, m_b = (n_phase - 1) // stride + 1, ms // stride
    return n_b - 3 * m_b if hadamard else n_b - 3 * m_b + 1


def _total_work(n_phase: int, m: int, stride: int) -> int:
    """Points the total estimators read at m on every ``stride``-th phase point: 9 m' per subsequence."""
    m_b = m // stride
    return max(0, (n_phase - 1) // stride + 1 - 3 * m_b + 1) * 9 * m_b


def total_stride(m: int, n_phase: int) -> int:
    """The decimation at which MTOT, TTOT or HTOT at m is computed.

    Parameters
    ----------
    m : int
        Averaging factor [samples].
    n_phase : int
        Number of phase points N.

    Returns
    -------
    int
        1 (exact) if the subsequences read at most ``TOTAL_EXACT_POINTS`` points, else the smallest
        divisor b of m, with m / b >= 2, that brings them within it (1 if none): the row is then the
        statistic of every b-th phase point (the rate averaged over b samples) at m / b.
    """
    if _total_work(n_phase, m, 1) <= TOTAL_EXACT_POINTS:
        return 1
    for b in range(2, m // 2 + 1):
        fits = _total_work(n_phase, m, b) <= TOTAL_EXACT_POINTS
        if m % b == 0 and fits and (n_phase - 1) // b + 1 - 3 * (m // b) >= 1:
            return b
    return 1


def _snap_total(m: int, n_phase: int) -> int:
    """m, or (beyond the budget) the nearest multiple of the decimation that brings it within it."""
    work = _total_work(n_phase, m, 1)
    if work <= TOTAL_EXACT_POINTS:
        return m
    b = math.ceil(math.sqrt(work / TOTAL_EXACT_POINTS))
    return max(b, b * round(m / b))


def _htot_variance(xb: np.ndarray, stride: int, m_b: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """HTOT variances (tau0 = 1) on every ``stride``-th phase point at m' = m_b: OHVAR at m = 1, else the
    reflected sums of the (averaged) rate, bias-corrected for m > 1."""
    rate = np.diff(xb) / stride
    var = np.empty(m_b.size)
    one = (m_b == 1) & (stride == 1)
    if one.any():
        var[one] = allan_kernels.overlapping_diff_sums(xb, m_b[one], 3) / (6.0 * (xb.size - 3))
    rest = ~one
    if rest.any():
        m = m_b[rest]
        sums = allan_kernels.reflected_total_sums(rate, m) / (6.0 * (rate.size - 3 * m + 1))
        bias = np.array([1.0 + HTOT_BIAS.get(int(a), 0.0) for a in alphas[rest]])
        var[rest] = sums / bias
    return var


def _total_edf(kind: str, alpha: int, m: int, n_phase: int) -> float:
    if m < TOTAL_EDF_FROM_M:
        estimator = Estimator(d=3, overlapping=True) if kind == "hadamard_total" else KINDS["modified"]
        return edf(estimator, alpha, m, n_phase)
    if kind == "hadamard_total":
        b0, b1 = HTOT_EDF[min(2, max(-2, alpha))]
        return (n_phase / m) / (b0 + b1 * m / n_phase)
    b, c = MTOT_EDF[min(2, max(-2, alpha))]
    return b * n_phase / m - c


# --- Theo1, ThêoBR and ThêoH ----------------------------------------------------------------------

THEO1_MIN_M = 10  # SP 1065: Theo1 is defined for even 10 <= m <= N - 1
# A Theo1 value costs (N - m) m / 2 terms. Above this many, the row is computed on every b-th phase
# point (the rate averaged over b samples) at m / b, the smallest b that brings it under the budget
# (about 0.1 s): on a 2 h x 100 Hz record the long-tau end would otherwise take a minute per row.
THEO1_EXACT_TERMS = 100_000_000
# The ThêoBR factor averages AVAR / Theo1 over N/6 - 2 matched taus, which is O(N^3): longer records
# give it from every b-th phase point, at most this many. Every Stable32 reference is shorter.
THEOBR_MAX_POINTS = 3000
THEOH_CROSSOVER = 0.2  # ThêoH: OADEV up to 20 % of the record length, ThêoBR beyond (SP 1065 eq. 34)


class RecordTooShort(InputError, ValueError):
    """The record is too short for the statistic asked for. A ValueError for the library's callers and
    an :class:`allanflow.errors.InputError` for the stages (a failed session with this one-line reason)."""


def theo1_factors(taus: TauSpec, n_phase: int) -> np.ndarray:
    """The even Theo1 averaging factors 10 <= m <= n_phase - 1 that a tau specification asks for.

    Parameters
    ----------
    taus : {"octave", "decade", "all"}, int or sequence of int
        ``"octave"``: 10, 20, 40, ...; ``"decade"``: 10, 20, 40, 100, 200, 400, ...; ``"all"``: every even
        m; an int n: n log-spaced values per decade from 10, each rounded to the nearest even integer; a
        sequence: its even members in range (exactly those m).
    n_phase : int
        Number of phase points N (rate samples + 1).

    Returns
    -------
    numpy.ndarray
        Sorted unique int64 factors. Grid values whose Theo1 would exceed ``THEO1_EXACT_TERMS`` terms are
        moved to the nearest multiple of 2b, b being the decimation :func:`theo1_stride` will use.
    """
    m_max = n_phase - 1
    if not _is_grid_spec(taus):
        ms = averaging_factors(taus, m_max)
        return ms[(ms >= THEO1_MIN_M) & (ms % 2 == 0)]
    averaging_factors(taus, 1)  # the same validation (and message) as the other kinds
    if m_max < THEO1_MIN_M:
        return np.zeros(0, dtype=np.int64)
    if taus == "all":
        ms = np.arange(THEO1_MIN_M, m_max + 1, 2)
    elif isinstance(taus, str):
        ms = THEO1_MIN_M * averaging_factors(taus, m_max // THEO1_MIN_M)
    else:
        n_points = int(np.floor(np.log10(m_max / THEO1_MIN_M) * taus)) + 1
        values = THEO1_MIN_M * 10 ** (np.arange(n_points) / taus)
        ms = 2 * np.round(values / 2).astype(np.int64)
    ms = np.array([_snap_to_stride(int(m), n_phase) for m in ms], dtype=np.int64)
    ms = np.unique(ms)
    return ms[(ms >= THEO1_MIN_M) & (ms <= m_max)]


def _theo1_terms(n_phase: int, m: int, stride: int) -> int:
    """Terms of Theo1 at m on every ``stride``-th of n_phase phase points."""
    n_b, m_b = (n_phase - 1) // stride + 1, m // stride
    return (n_b - m_b) * (m_b // 2)


def _snap_to_stride(m: int, n_phase: int) -> int:
    """m itself if its exact Theo1 is within budget, else the nearest multiple of 2b (b the decimation
    that brings it within budget), not above n_phase - 1."""
    terms = (n_phase - m) * (m // 2)
    if terms <= THEO1_EXACT_TERMS:
        return m
    b = math.ceil(math.sqrt(terms / THEO1_EXACT_TERMS))
    step = 2 * b
    snapped = max(step, step * round(m / step))
    return snapped if snapped <= n_phase - 1 else step * ((n_phase - 1) // step)


def theo1_stride(m: int, n_phase: int) -> int:
    """The decimation at which Theo1 at m is computed.

    Parameters
    ----------
    m : int
        Even Theo1 averaging factor [samples].
    n_phase : int
        Number of phase points N.

    Returns
    -------
    int
        b = 1 (every phase point, exact) if (N - m) m / 2 <= ``THEO1_EXACT_TERMS``, else the smallest b
        dividing m / 2, with m / b >= 10, that brings the terms within budget (1 if none does).
    """
    if _theo1_terms(n_phase, m, 1) <= THEO1_EXACT_TERMS:
        return 1
    for b in range(2, m // (2 * 5) + 1):
        if (m // 2) % b == 0 and _theo1_terms(n_phase, m, b) <= THEO1_EXACT_TERMS:
            return b
    return 1


def theo1_variance(x: np.ndarray, ms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Theo1 variances of a phase record, NIST SP 1065 eq. (30) with Howe's normalisation 0.75.

    Parameters
    ----------
    x : numpy.ndarray
        Phase with tau0 = 1 [unit of y * tau0].
    ms : numpy.ndarray
        Even averaging factors, 10 <= m <= N - 1 [samples].

    Returns
    -------
    var : numpy.ndarray
        Theo1 variance at tau = 0.75 m [unit of y squared].
    counts : numpy.ndarray
        Terms of each double sum, (N' - m') m' / 2 (Stable32's ``#`` when b = 1).
    n_used, m_used : numpy.ndarray
        Phase points N' and factor m' = m / b each was computed on (b from :func:`theo1_stride`).
    """
    n = x.size
    strides = np.array([theo1_stride(int(m), n) for m in ms], dtype=np.int64)
    var = np.empty(ms.size)
    n_used = (n - 1) // strides + 1
    m_used = ms // strides
    for b in np.unique(strides):
        rows = np.flatnonzero(strides == b)
        xb = np.ascontiguousarray(x[::b])
        sums = allan_kernels.theo1_sums(xb, m_used[rows])
        var[rows] = sums / (0.75 * (xb.size - m_used[rows]) * ms[rows].astype(np.float64) ** 2)
    counts = (n_used - m_used) * (m_used // 2)
    return var, counts, n_used, m_used


def theobr_factor(x: np.ndarray, ladder: int = STABLE32_THEOBR_LADDER) -> float:
    """ThêoBR's bias factor of a phase record: the mean of AVAR(9 + 3i) / Theo1(12 + 4i), i = 0..n.

    Parameters
    ----------
    x : numpy.ndarray
        Phase, tau0 = 1 (any unit: the factor is a ratio).
    ladder : int
        n = floor(N / ladder) - 3: 6 as Stable32 and SP 1065 take it, 30 as Howe et al. 2006.

    Returns
    -------
    float
        k_f [dimensionless], with n = floor(N / ladder) - 3 (Stable32: ladder 6) (the two factors share the
        effective tau 9 + 3i = 0.75 (12 + 4i)). Rungs with no AVAR term are left out. Records longer than
        ``THEOBR_MAX_POINTS`` give it from every b-th phase point (b = ceil(N / THEOBR_MAX_POINTS)).
        NaN if the record has fewer than 18 points, 1.0 if it has no variation.

    References
    ----------
    D. A. Howe, J. McGee-Taylor and T. Tasset, "ThêoH bias-removal method", Proc. 2006 IEEE IFCS;
    NIST SP 1065 (2008), ThêoBR; J. A. Taylor and D. A. Howe, "Fast ThêoBR: a method for
    long data set stability analysis", IEEE Trans. UFFC, September 2010.
    """
    stride = -(-x.size // THEOBR_MAX_POINTS)
    xb = np.ascontiguousarray(x[::stride])
    n = xb.size
    if n // ladder - 3 < 0:
        return math.nan
    rung = np.arange(n // ladder - 3 + 1, dtype=np.int64)
    m_avar, m_theo = 9 + 3 * rung, 12 + 4 * rung
    keep = n - 2 * m_avar >= 1
    m_avar, m_theo = m_avar[keep], m_theo[keep]
    avar = allan_kernels.overlapping_diff_sums(xb, m_avar, 2) / (2.0 * m_avar**2 * (n - 2 * m_avar))
    theo = allan_kernels.theo1_sums(xb, m_theo) / (0.75 * (n - m_theo) * m_theo.astype(np.float64) ** 2)
    ok = theo > 0
    return float(np.mean(avar[ok] / theo[ok])) if ok.any() else 1.0


def theo1_table(
    x: np.ndarray,
    exponent: int,
    taus: TauSpec,
    kind: str,
    tau0: float,
    confidence: float,
    ladder: int = STABLE32_THEOBR_LADDER,
) -> pl.DataFrame:
    """Rows of the Theo1 family on the unit phase ``x`` (``exponent``: its power-of-two scale).

    Parameters
    ----------
    x : numpy.ndarray
        Phase with tau0 = 1 of the rate scaled by 2^-exponent.
    exponent : int
        The power of two of the scaling.
    taus : TauSpec
        As :func:`allan_deviation` (the Theo1 rows take :func:`theo1_factors`).
    kind : {"theo1", "theobr", "theoh"}
        Which statistic (below).
    tau0 : float
        Sampling interval [s].
    confidence : float
        Two-sided confidence of the bounds.
    ladder : int
        Divisor of the ThêoBR factor's ladder (:func:`theobr_factor`).

    Returns
    -------
    polars.DataFrame
        The columns of :func:`allan_deviation`.

    Raises
    ------
    RecordTooShort
        Fewer than 10 samples, or no even factor 10 <= m <= N - 1 (and, for ThêoH, no OADEV row) asked.

    Notes
    -----
    ``theo1``: Theo1 (NIST SP 1065 eq. (30), Howe & Peppler 2003) at the even factors of
    :func:`theo1_factors`, ``tau_s`` = 0.75 m tau0, no bias correction (Stable32 with Alpha = 0).
    ``theobr``: the same times the ThêoBR factor of :func:`theobr_factor` (Stable32's bias removal when its
    Alpha is Auto; its PHASE.DAT table says Alpha = 1, the type that factor identifies). ``theoh``: OADEV
    at the factors of the grid up to k, the largest of them <= 20 % of the record, and ThêoBR at the even
    factors of the grid with 0.75 m tau0 >= k (SP 1065's ThêoH), in one table sorted by ``tau_s``.

    Theo1 rows carry one noise type for the whole record, identified from the ThêoBR factor
    (:func:`allanflow.stats.confidence.theo1_noise_id`), and Howe's EDF for it
    (:func:`allanflow.stats.confidence.theo1_edf`); a row whose EDF formula is not positive (random-walk
    FM near m = N) has no bounds.

    References
    ----------
    D. A. Howe and T. K. Peppler, "Very long-term frequency stability: estimation using a special-purpose
    statistic", Proc. 2003 IEEE IFCS; D. A. Howe and T. N. Tasset, "Theo1: characterization of very
    long-term frequency stability", Proc. 18th EFTF (2004); NIST SP 1065 (2008), eq. (30) and its ThêoBR and
    ThêoH.
    """
    n = x.size
    if n - 1 < THEO1_MIN_M:
        raise RecordTooShort(f"y: {kind} needs at least {THEO1_MIN_M} samples, the record has {n - 1}")
    adev = empty_result()
    if kind == "theoh":
        adev, theo_ms = _theoh_split(x, exponent, taus, tau0, confidence)
    else:
        theo_ms = theo1_factors(taus, n)
    if theo_ms.size == 0 and adev.height == 0:
        raise RecordTooShort(f"taus: no even averaging factor 10 <= m <= {n - 1} for {kind} in {taus!r}")
    if theo_ms.size == 0:
        return adev
    var, counts, n_used, m_used = theo1_variance(x, theo_ms)
    factor = theobr_factor(x, ladder)
    if kind != "theo1":
        var = var * factor
    alpha = theo1_noise_id(factor) if math.isfinite(factor) else 0
    with np.errstate(over="ignore"):
        dev = np.ldexp(np.sqrt(var), exponent)
    tau_s = 0.75 * theo_ms * tau0
    _check_finite(dev, tau_s)
    edfs = np.array([theo1_edf(alpha, int(mb), int(nb)) for mb, nb in zip(m_used, n_used)])
    edfs = np.where(edfs > 0, edfs, np.nan) if math.isfinite(factor) else np.full(theo_ms.size, np.nan)
    theo = _table(theo_ms, tau_s, dev, edfs, counts, np.full(theo_ms.size, alpha), confidence)
    return pl.concat([adev, theo]).sort("tau_s") if adev.height else theo


def _theoh_split(x, exponent, taus, tau0, confidence) -> tuple[pl.DataFrame, np.ndarray]:
    """ThêoH's OADEV rows and the even factors of its ThêoBR rows."""
    n = x.size
    grid = averaging_factors(taus, n - 1)
    adev_ms = grid[grid <= THEOH_CROSSOVER * (n - 1)]
    k = float(adev_ms.max()) if adev_ms.size else THEOH_CROSSOVER * (n - 1)
    if _is_grid_spec(taus):
        beyond = grid[grid > k]
        even = np.unique(2 * np.round(beyond / 2).astype(np.int64))
        theo_ms = np.unique(np.array([_snap_to_stride(int(m), n) for m in even], dtype=np.int64))
    else:
        theo_ms = grid[grid % 2 == 0]
    theo_ms = theo_ms[(theo_ms >= THEO1_MIN_M) & (theo_ms <= n - 1) & (0.75 * theo_ms >= k) & (theo_ms > k)]
    return _allan_rows(x, exponent, adev_ms, "overlapping", tau0, confidence), theo_ms


# --- stage runner ---------------------------------------------------------------------------------


def axis_table(trimmed, rate_hz: float, taus: TauSpec, kind: str = "overlapping") -> pl.DataFrame:
    """allan.parquet rows for every sensor axis of a trimmed session (contract column names).

    Parameters
    ----------
    trimmed : polars.DataFrame or stage table
        A DataFrame or a table of :func:`allanflow.files.stage_table` (read axis by axis) with axis
        columns (ax ... gz) in SI units (m/s^2, rad/s).
    rate_hz : float
        Sampling rate [Hz].
    taus : TauSpec
        As :func:`allan_deviation`.
    kind : str
        As :func:`allan_deviation`.

    Returns
    -------
    polars.DataFrame
        Columns axis, m, tau_s [s], adev, adev_lo, adev_hi [unit of the axis], n_terms, alpha, edf.
    """
    from allanflow.domain import AXES

    frames = []
    for axis in [a for a in AXES if a in trimmed.columns]:
        frames.append(_as_axis_rows(allan_deviation(trimmed[axis].to_numpy(), rate_hz, taus=taus, kind=kind), axis))
    return pl.concat(frames) if frames else empty_axis_table()


def _as_axis_rows(result: pl.DataFrame, axis: str) -> pl.DataFrame:
    """An allan_deviation result under the allan.parquet contract's names, with its axis."""
    return (
        result.rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"})
        .with_columns(pl.lit(axis).alias("axis"))
        .select(["axis", "m", "tau_s", "adev", "adev_lo", "adev_hi", "n_terms", "alpha", "edf"])
    )


def empty_axis_table() -> pl.DataFrame:
    """An allan.parquet table with no rows.

    Returns
    -------
    polars.DataFrame
        The columns of :func:`axis_table`, no rows.
    """
    return _as_axis_rows(empty_result(), "ax")


def run(trimmed_path: str, qc_path: str, settings: dict, out: str, threads: int = 1, kinds_out=()) -> dict:
    """The Allan stage: trimmed.parquet -> allan.parquet (overlapping ADEV per axis, 68.3 % bounds), and
    one table per extra kind of ``settings["kinds"]`` at the matching path of ``kinds_out``.

    A failed session (or a table that breaks its schema) writes every table empty, with the reason in
    its metadata; the fit stage carries that status on.

    Parameters
    ----------
    trimmed_path, qc_path : str
        The session's trimmed.parquet (SI units) and qc.json (status, sampling rate [Hz]).
    settings : dict
        The allan section of the configuration: ``taus``, ``kinds`` (extra kinds) and ``session``.
    out : str
        Path of allan.parquet.
    threads : int
        numba threads the job may use.
    kinds_out : sequence of str
        One allan_<kind>.parquet path per extra kind, in the order of ``settings["kinds"]``.

    Returns
    -------
    allanflow.contracts.AllanMeta
        The metadata written with the tables.
    """
    from dataclasses import replace

    import numba

    from allanflow.contracts import QC, AllanMeta
    from allanflow.files import stage_table, write_table
    from allanflow.schemas import AllanTable, Trimmed, violations

    kinds = list(settings["kinds"])
    if len(kinds_out) != len(kinds):
        raise ValueError(f"allan: {len(kinds)} extra kinds in the settings but {len(kinds_out)} output paths")
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    trimmed = stage_table(trimmed_path)  # a long record one axis in memory at a time
    qc = QC.read(qc_path)
    known = {"taus": settings["taus"], "confidence": 0.683}
    session = settings["session"]
    if qc.status == "fail":  # failed upstream: said where by qc.json
        return write_failed(AllanMeta.failed(session, "; ".join(qc.reasons), qc.stage or "qc", **known), out, kinds_out)
    if problems := violations(Trimmed, trimmed):
        reason = "trimmed table violates its schema: " + "; ".join(problems)
        return write_failed(AllanMeta.failed(session, reason, **known), out, kinds_out)
    table = axis_table(trimmed, qc.rate_hz, settings["taus"])
    if problems := violations(AllanTable, table):
        reason = "allan table violates its schema: " + "; ".join(problems)
        return write_failed(AllanMeta.failed(session, reason, **known), out, kinds_out)
    m_grid = tuple(sorted(set(table["m"].to_list())))
    meta = AllanMeta(session, "overlapping", "pass", rate_hz=qc.rate_hz, m_grid=m_grid, **known)
    write_table(out, table, meta.validated_json())
    for kind, path in zip(kinds, kinds_out):
        extra = axis_table(trimmed, qc.rate_hz, settings["taus"], kind)
        write_table(path, extra, replace(meta, kind=kind).validated_json())
    return meta


def write_failed(meta, out: str, kinds_out) -> object:
    """Every table of the stage empty, with the failed :class:`allanflow.contracts.AllanMeta` (its reason
    and the stage it arose in); each ``allan_<kind>.parquet`` names its own kind.

    Parameters
    ----------
    meta : allanflow.contracts.AllanMeta
        The failed metadata.
    out : str
        Path of allan.parquet.
    kinds_out : sequence of str
        The allan_<kind>.parquet paths.

    Returns
    -------
    allanflow.contracts.AllanMeta
        ``meta``.
    """
    from dataclasses import replace
    from pathlib import Path

    from allanflow.files import write_table

    write_table(out, empty_axis_table(), meta.validated_json())
    for path in kinds_out:
        kind = Path(path).stem.removeprefix("allan_")
        write_table(path, empty_axis_table(), replace(meta, kind=kind).validated_json())
    return meta
