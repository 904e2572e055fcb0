"""Noise identification and confidence intervals for the Allan-family deviations.

Follows Stable32: the power-law noise type alpha (S_y(f) ~ f^alpha, +2 white PM ... -2 random-walk FM) is
identified per averaging factor by the lag-1 autocorrelation of the decimated, detrended phase when at
least 30 points remain (Riley & Greenhall 2004), else by the B1 bias ratio with the R(n) ratio to split
white from flicker PM (Howe, Barnes). The equivalent degrees of freedom come from Greenhall's algorithm
(Greenhall & Riley 2004, "Uncertainty of stability variances based on finite differences"), the total
deviation's from NIST SP 1065 Table 7, and the bounds from the chi-squared distribution.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import special  # not scipy.stats: its import alone takes most of a second per job

from allanflow.stats import allan_kernels

ACF_MIN_POINTS = 30
ALPHA_MIN, ALPHA_MAX = -4, 2  # random-run FM .. white PM
B1_MIN_POINTS = 10
J_MAX = 100
# The lag-1 ACF only has to tell integer noise types apart (rho thresholds 0.25 apart): 2^16 decimated
# points classify as surely as 10^8, so longer series are identified on their first 2^16 points. All
# Stable32 reference records are shorter, so this changes no reference row.
ACF_MAX_POINTS = 1 << 16


@dataclass(frozen=True)
class Estimator:
    """How an estimator samples the phase, as Greenhall's EDF needs it.

    Parameters
    ----------
    d : int
        Order of the phase difference: 2 (Allan) or 3 (Hadamard).
    overlapping : bool
        Stride 1 rather than m.
    modified : bool
        Phase averaged over m before differencing (MVAR).
    total : bool
        The total variance (EDF from SP 1065 Table 7).
    """

    d: int
    overlapping: bool
    modified: bool = False
    total: bool = False


def _acf_alpha(rho: float, d: int) -> int:
    """alpha from Riley's lag-1 ACF test (:func:`allanflow.stats.allan_kernels.acf_rho`): rho after d differences
    of the decimated, detrended phase. Quantized or over-filtered data can look bluer than white PM:
    clamped to the model's range."""
    return min(ALPHA_MAX, max(ALPHA_MIN, int(-round(2 * rho) - 2 * d) + 2))


def _b1_theory(n: int, mu: int) -> float:
    """Expected B1 ratio for n frequency points and tau exponent mu of the Allan variance (Howe 2000)."""
    if mu == 2:
        return n * (n + 1.0) / 6.0
    if mu == 1:
        return n / 2.0
    if mu == 0:
        return n * math.log(n) / (2.0 * (n - 1.0) * math.log(2))
    if mu == -1:
        return 1.0
    if mu == -2:
        return (n * n - 1.0) / (1.5 * n * (n - 1.0))
    return n * (1.0 - n**mu) / (2.0 * (n - 1.0) * (1.0 - 2.0**mu))


# (alpha, mu of the Allan variance) from random-walk FM down to white PM; white and flicker PM share
# mu = -2 and are split by R(n).
_ALPHA_MU = [(-2, 1), (-1, 0), (0, -1), (1, -2)]


def b1_noise_id(x: np.ndarray, m: int, tau0: float) -> int:
    """alpha from the B1 ratio of the frequency averages over m samples, for short series.

    B1 = classical variance / Allan variance of the n averages (both from the same n points, Barnes'
    definition), compared with the geometric means of the theoretical ratios of neighbouring noise
    types; white and flicker PM are split by R(n) = MVAR / AVAR.

    Parameters
    ----------
    x : numpy.ndarray
        Phase [unit of y * s].
    m : int
        Averaging factor [samples].
    tau0 : float
        Sampling interval [s].

    Returns
    -------
    int
        alpha, +2 (white PM) to -2 (random-walk FM); 0 if the Allan variance is zero.

    References
    ----------
    NIST SP 1065 (2008), the B1 and R(n) ratios; J. A. Barnes, "Tables of bias
    functions, B1 and B2, for variances based on finite samples", NBS Tech. Note 375 (1969).
    """
    y_avg = np.diff(x[::m]) / (m * tau0)
    n_avg = y_avg.size
    avar = float(np.mean(np.diff(y_avg) ** 2)) / 2.0 if n_avg > 1 else 0.0
    if avar <= 0:
        return 0
    b1 = np.var(y_avg, ddof=1) / avar
    for (a_hi, mu_hi), (_, mu_lo) in zip(_ALPHA_MU, _ALPHA_MU[1:]):
        if b1 > math.sqrt(_b1_theory(n_avg, mu_hi) * _b1_theory(n_avg, mu_lo)):
            return a_hi
    return _white_or_flicker_pm(x, m)


def _white_or_flicker_pm(x: np.ndarray, m: int) -> int:
    """Split white (alpha 2) from flicker PM (alpha 1) by R(n) = MVAR / AVAR."""
    n = x.size
    if n - 3 * m + 1 < 1:
        return 1
    ms = np.array([m], dtype=np.int64)
    avar = allan_kernels.overlapping_diff_sums(x, ms, 2)[0] / (n - 2 * m)
    mvar = allan_kernels.modified_sums(x, ms)[0] / (m * m * (n - 3 * m + 1))
    if avar <= 0:
        return 1
    rn = mvar / avar
    rn_white = 1.0 / m
    rn_flicker = (3 * math.log(256.0 / 27.0) / (8 * math.pi**2)) / (
        (1.038 + 3 * math.log(2 * math.pi * 0.5 * m)) / (4 * math.pi**2)
    )
    return 2 if rn < math.sqrt(rn_white * rn_flicker) else 1


def noise_ids(x: np.ndarray, ms: np.ndarray, tau0: float, d_max: int = 2) -> np.ndarray:
    """Power-law noise exponent alpha per averaging factor, as Stable32 identifies it.

    At least ACF_MIN_POINTS decimated points: lag-1 ACF. Fewer: the B1 ratio (and R(n)). Fewer than
    B1_MIN_POINTS averages say too little even for B1, so such a row keeps the type found at the
    previous (shorter) averaging factor, as Stable32's tables show.

    Parameters
    ----------
    x : numpy.ndarray
        Phase [unit of y * s].
    ms : numpy.ndarray
        Averaging factors [samples].
    tau0 : float
        Sampling interval [s].
    d_max : int
        Most differences the ACF test takes (2 for the Allan kinds, 3 for the Hadamard ones).

    Returns
    -------
    numpy.ndarray
        int64 alpha per factor, in [-4, 2].

    References
    ----------
    W. J. Riley and C. A. Greenhall, "Power law noise identification using the lag 1 autocorrelation",
    Proc. 18th EFTF (2004); NIST SP 1065 (2008), noise identification.
    """
    alphas = np.zeros(ms.size, dtype=np.int64)
    acf = (x.size // ms) >= ACF_MIN_POINTS
    rhos, ds = allan_kernels.acf_rhos(x, ms[acf], d_max, ACF_MAX_POINTS)  # the long ones together, in parallel
    alphas[acf] = [_acf_alpha(float(rho), int(d)) for rho, d in zip(rhos, ds)]
    previous = None
    for k in np.argsort(ms, kind="stable"):
        m = int(ms[k])
        points = x.size // m
        if points >= ACF_MIN_POINTS:
            alpha = int(alphas[k])
        elif points - 1 < B1_MIN_POINTS and previous is not None:
            alpha = previous
        else:
            alpha = b1_noise_id(x, m, tau0)
        alphas[k] = previous = alpha
    return alphas


# --- Greenhall's EDF -----------------------------------------------------------------------------


def _sw(t: float, alpha: int) -> float:
    if alpha in (2, 0, -2, -4):
        return (-1) ** (alpha == 2) * abs(t) ** (3 - alpha)
    if t == 0:
        return 0.0
    return t ** (3 - alpha) * math.log(abs(t))


def _sx(t: float, f: float, alpha: int) -> float:
    if math.isinf(f):
        return _sw(t, alpha + 2)
    return f * f * (2 * _sw(t, alpha) - _sw(t - 1.0 / f, alpha) - _sw(t + 1.0 / f, alpha))


@functools.cache
def _sz_coefficients(d: int) -> tuple[float, ...]:
    return tuple(special.comb(2 * d, d + k) * (-1) ** k for k in range(d + 1))


def _sz(t: float, f: float, alpha: int, d: int) -> float:
    coefs = _sz_coefficients(d)
    total = coefs[0] * _sx(t, f, alpha)
    for k in range(1, d + 1):
        total += coefs[k] * (_sx(t - k, f, alpha) + _sx(t + k, f, alpha))
    return total


def _basic_sum(j: float, m_: float, s: float, f: float, alpha: int, d: int) -> float:
    total = _sz(0, f, alpha, d) ** 2 + (1 - j / m_) * _sz(j / s, f, alpha, d) ** 2
    for i in range(1, int(j)):
        total += 2 * (1 - i / m_) * _sz(i / s, f, alpha, d) ** 2
    return total


_TABLE1 = {  # modified variances, large r: (a0, a1) per alpha, columns d = 1, 2, 3
    2: [(2 / 3, 1 / 3), (7 / 9, 1 / 2), (22 / 25, 2 / 3)],
    1: [(0.840, 0.345), (0.997, 0.616), (1.141, 0.843)],
    0: [(1.079, 0.368), (1.033, 0.607), (1.184, 0.848)],
    -1: [None, (1.048, 0.534), (1.180, 0.816)],
    -2: [None, (1.302, 0.535), (1.175, 0.777)],
    -3: [None, None, (1.194, 0.703)],
    -4: [None, None, (1.489, 0.702)],
}
_TABLE2 = {  # unmodified variances, large r
    2: [(3 / 2, 1 / 2), (35 / 18, 1.0), (231 / 100, 3 / 2)],
    1: [(78.6, 25.2), (790.0, 410.0), (9950.0, 6520.0)],
    0: [(2 / 3, 1 / 6), (2 / 3, 1 / 3), (7 / 9, 1 / 2)],
    -1: [None, (0.852, 0.375), (0.997, 0.617)],
    -2: [None, (1.079, 0.368), (1.033, 0.607)],
    -3: [None, None, (1.053, 0.553)],
    -4: [None, None, (1.302, 0.535)],
}
_TABLE3 = [(6.0, 4.0), (15.23, 12.0), (47.8, 40.0)]  # alpha = 1, unmodified: b0 + b1 ln m


def greenhall_edf(alpha: int, d: int, m: int, n_phase: int, overlapping: bool, modified: bool) -> float:
    """Equivalent degrees of freedom of a d-th difference variance at averaging factor m.

    Parameters
    ----------
    alpha : int
        Power-law noise exponent of S_y(f) ~ f^alpha; alpha + 2d must exceed 1.
    d : int
        Order of the phase difference: 2 for the Allan variances, 3 for the Hadamard ones.
    m : int
        Averaging factor [samples].
    n_phase : int
        Number of phase points N.
    overlapping : bool
        Stride 1 (overlapping) rather than m.
    modified : bool
        Modified variance (phase averaged over m before differencing).

    Returns
    -------
    float
        The EDF (NaN for white PM with too few terms).

    References
    ----------
    C. A. Greenhall and W. J. Riley, "Uncertainty of stability variances based on finite differences",
    Proc. 35th PTTI (2003): sections 3.4-3.6 (the main procedure, its four cases and Tables 1-3), eqs.
    (7)-(10) for sw, sx, sz and BasicSum.
    """
    f = 1.0 if modified else float(m)
    s = float(m) if overlapping else 1.0
    length = m / f + m * d
    big_m = 1 + math.floor(s * (n_phase - length) / m)
    j = min(big_m, (d + 1) * s)
    r = big_m / s
    if modified:
        if j <= J_MAX:
            return _sz(0, 1, alpha, d) ** 2 * big_m / _basic_sum(j, big_m, s, 1, alpha, d)
        if r > d + 1:
            a0, a1 = _TABLE1[alpha][d - 1]
            return 1.0 / ((a0 - a1 / r) / r)
        m_prime = J_MAX / r
        return _sz(0, 1, alpha, d) ** 2 * J_MAX / _basic_sum(J_MAX, J_MAX, m_prime, 1, alpha, d)
    if alpha <= 0:
        if j <= J_MAX:
            f_eff = float(m) if m * (d + 1) <= J_MAX else math.inf
            return _sz(0, f_eff, alpha, d) ** 2 * big_m / _basic_sum(j, big_m, s, f_eff, alpha, d)
        if r > d + 1:
            a0, a1 = _TABLE2[alpha][d - 1]
            return 1.0 / ((a0 - a1 / r) / r)
        m_prime = J_MAX / r
        return _sz(0, math.inf, alpha, d) ** 2 * J_MAX / _basic_sum(J_MAX, J_MAX, m_prime, math.inf, alpha, d)
    if alpha == 1:
        if j <= J_MAX:
            return _sz(0, m, 1, d) ** 2 * big_m / _basic_sum(j, big_m, s, m, 1, d)
        b0, b1 = _TABLE3[d - 1]
        if r > d + 1:
            a0, a1 = _TABLE2[1][d - 1]
            return (b0 + b1 * math.log(m)) ** 2 * r / (a0 - a1 / r)
        m_prime = J_MAX / r
        return (b0 + b1 * math.log(m)) ** 2 * J_MAX / _basic_sum(J_MAX, J_MAX, m_prime, m_prime, 1, d)
    # alpha == 2, unmodified
    if math.ceil(r) <= d:
        return math.nan
    a0 = special.comb(4 * d, 2 * d) / special.comb(2 * d, d) ** 2
    return 1.0 / ((a0 - (d / 2.0) / r) / big_m)


def totdev_edf(alpha: int, m: int, n_phase: int) -> float:
    """EDF of the total deviation: b N / m - c.

    Parameters
    ----------
    alpha : int
        Noise exponent; white FM's coefficients serve bluer types and random-walk FM's redder ones.
    m : int
        Averaging factor [samples].
    n_phase : int
        Number of phase points N.

    Returns
    -------
    float
        The EDF.

    References
    ----------
    NIST SP 1065 (2008), Table 7 (b, c = 1.50, 0 white FM; 1.17, 0.22 flicker FM;
    0.93, 0.36 random-walk FM).
    """
    table7 = {0: (1.50, 0.0), -1: (1.17, 0.22), -2: (0.93, 0.36)}
    b, c = table7.get(alpha, table7[0] if alpha > 0 else table7[-2])
    return b * n_phase / m - c


@functools.lru_cache(maxsize=4096)  # the axes of a record share their m and length, and mostly alpha
def edf(estimator: Estimator, alpha: int, m: int, n_phase: int) -> float:
    """EDF for one row of a Greenhall-EDF kind.

    Parameters
    ----------
    estimator : Estimator
        How the variance samples the phase.
    alpha : int
        Noise exponent of the row.
    m : int
        Averaging factor [samples].
    n_phase : int
        Number of phase points N.

    Returns
    -------
    float
        :func:`totdev_edf` for TOTDEV, else :func:`greenhall_edf`; NaN where no formula applies
        (alpha + 2d <= 1), so the row carries no bounds.
    """
    if estimator.total:
        return totdev_edf(alpha, m, n_phase)
    if alpha + 2 * estimator.d <= 1:
        return math.nan
    return greenhall_edf(alpha, estimator.d, m, n_phase, estimator.overlapping, estimator.modified)


def chi2_bounds(dev: np.ndarray, edfs: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided chi-squared bounds of a deviation.

    Parameters
    ----------
    dev : numpy.ndarray
        Deviations [any unit].
    edfs : numpy.ndarray
        Their EDF (NaN: no bounds).
    confidence : float
        Two-sided confidence in (0, 1).

    Returns
    -------
    lo, hi : numpy.ndarray
        dev * sqrt(edf / chi2_{1-p}(edf)) and dev * sqrt(edf / chi2_p(edf)), p = (1 - confidence) / 2
        [unit of dev]. ``hi`` is inf where edf / chi2_p(edf) overflows (an EDF below about 0.01 at 95 %): such
        an estimate bounds nothing from above.

    References
    ----------
    NIST SP 1065 (2008), eq. (45).
    """
    tail = (1.0 - confidence) / 2.0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        lo = dev * np.sqrt(edfs / chi2_quantile(1.0 - tail, edfs))
        hi = dev * np.sqrt(edfs / chi2_quantile(tail, edfs))
    return lo, hi


def chi2_quantile(q: float, df: np.ndarray) -> np.ndarray:
    """The q-quantile of chi-squared with ``df`` degrees of freedom (what scipy.stats.chi2.ppf computes).

    Parameters
    ----------
    q : float
        Probability in (0, 1).
    df : numpy.ndarray
        Degrees of freedom.

    Returns
    -------
    numpy.ndarray
        2 P^-1(df / 2, q), P the regularised lower incomplete gamma function.
    """
    return 2.0 * special.gammaincinv(np.asarray(df, dtype=np.float64) / 2.0, q)


def chi2_sf(x: float, df: float) -> float:
    """P(X ≥ ``x``) for X chi-squared with ``df`` degrees of freedom (what scipy.stats.chi2.sf computes).

    Parameters
    ----------
    x : float
        The value.
    df : float
        Degrees of freedom.

    Returns
    -------
    float
        Q(df / 2, x / 2), Q the regularised upper incomplete gamma function.
    """
    return float(special.gammaincc(df / 2.0, x / 2.0))


# --- Theo1 -----------------------------------------------------------------------------------------

# Nominal Theo1 variance bias AVAR/Theo1 per noise type (Howe & Peppler 2003), from white PM to
# random-walk FM; the geometric means of neighbours sort a measured ThêoBR factor into a noise type.
THEO1_NOMINAL_BIAS = {2: 0.4, 1: 0.6, 0: 1.0, -1: 1.71, -2: 2.24}


def theo1_noise_id(bias_factor: float) -> int:
    """Power-law noise exponent alpha of a whole record from its ThêoBR bias factor.

    Parameters
    ----------
    bias_factor : float
        The ThêoBR factor k_f = mean of AVAR / Theo1 at matched tau [dimensionless], see
        :func:`allanflow.stats.allan.theobr_factor`.

    Returns
    -------
    int
        alpha (S_y(f) ~ f^alpha): +2 white PM ... -2 random-walk FM; the first type whose boundary,
        the geometric mean of its nominal bias and the next redder type's, exceeds ``bias_factor``.

    References
    ----------
    D. A. Howe and T. K. Peppler, "Very long-term frequency stability: estimation using a special-purpose
    statistic", Proc. 2003 IEEE IFCS (nominal biases 0.4, 0.6, 1.0, 1.71, 2.24).
    W. J. Riley, "Fast bias-removed Theo1 calculation with R" (TheoBR.cpp, 2020): the same thresholds.
    """
    alphas = sorted(THEO1_NOMINAL_BIAS, reverse=True)
    for alpha, redder in zip(alphas, alphas[1:]):
        if bias_factor < math.sqrt(THEO1_NOMINAL_BIAS[alpha] * THEO1_NOMINAL_BIAS[redder]):
            return alpha
    return alphas[-1]


def theo1_edf(alpha: int, m: int, n_phase: int) -> float:
    """Equivalent degrees of freedom of Theo1 at even averaging factor m.

    Parameters
    ----------
    alpha : int
        Power-law noise exponent of S_y(f) ~ f^alpha, +2 (white PM) to -2 (random-walk FM); redder types
        take the random-walk FM formula, bluer ones white PM's.
    m : int
        Theo1 averaging factor (even, 10 <= m <= n_phase - 1) [samples]; the formulas use the effective
        averaging factor t = 0.75 m.
    n_phase : int
        Number of phase points N of the record the statistic was computed on.

    Returns
    -------
    float
        The EDF, for :func:`chi2_bounds`.

    References
    ----------
    W. J. Riley, NIST SP 1065 (2008), section 5.2.14 and its table of Theo1 EDF (the fits of Howe &
    Tasset 2004, "Theo1: characterization of very long-term frequency stability", Proc. 18th EFTF):

    - white PM: 0.86 (N+1)(N - 4t/3) / (N - t) * t / (t + 1.14)
    - flicker PM: (4.798 N^2 - 6.374 N t + 12.387 t) / (sqrt(t + 36.6) (N - t)) * t / (t + 0.3)
    - white FM: ((4.1 N + 0.8) / t - (3.1 N + 6.5) / N) * t^1.5 / (t^1.5 + 5.2)
    - flicker FM: (2 N^2 - 1.3 N t - 3.5 t) / (N t) * t^3 / (t^3 + 2.3)
    - random-walk FM: (4.4 N - 2) / (2.9 t) * ((4.4 N - 1)^2 - 8.6 t (4.4 N - 1) + 11.4 t^2) / (4.4 N - 3)^2
    """
    n, t = float(n_phase), 0.75 * m
    alpha = min(2, max(-2, alpha))
    if alpha == 2:
        return 0.86 * (n + 1) * (n - 4 * t / 3) / (n - t) * t / (t + 1.14)
    if alpha == 1:
        return (4.798 * n * n - 6.374 * n * t + 12.387 * t) / (math.sqrt(t + 36.6) * (n - t)) * t / (t + 0.3)
    if alpha == 0:
        return ((4.1 * n + 0.8) / t - (3.1 * n + 6.5) / n) * t**1.5 / (t**1.5 + 5.2)
    if alpha == -1:
        return (2 * n * n - 1.3 * n * t - 3.5 * t) / (n * t) * t**3 / (t**3 + 2.3)
    w = 4.4 * n
    return (w - 2) / (2.9 * t) * ((w - 1) ** 2 - 8.6 * t * (w - 1) + 11.4 * t * t) / (w - 3) ** 2


# Howe & Tasset 2004, Table 1: AVAR / Theo1 = a + b / t^c at t = 0.75 m, per noise type.
THEO1_BIAS = {
    2: (0.09, 0.74, 0.40),
    1: (0.14, 0.82, 0.30),
    0: (1.0, 0.0, 0.0),
    -1: (1.87, -1.05, 0.79),
    -2: (2.70, -1.53, 0.85),
}


def theo1_bias(alpha: int, m: int) -> float:
    """Expected AVAR / Theo1 of a pure power-law noise at Theo1 averaging factor m.

    Parameters
    ----------
    alpha : int
        Noise exponent of S_y(f) ~ f^alpha, +2 (white PM) to -2 (random-walk FM).
    m : int
        Even Theo1 averaging factor [samples] (tau = 0.75 m tau0).

    Returns
    -------
    float
        a + b / (0.75 m)^c [dimensionless]: multiply a Theo1 variance by it to estimate AVAR at the same
        tau (1 for white FM; about 2.7 for random-walk FM at large m). A model of AVAR summed over noise
        terms predicts Theo1 as the sum of each term's AVAR divided by its own bias.

    References
    ----------
    D. A. Howe and T. N. Tasset, "Theo1: characterization of very long-term frequency stability",
    Proc. 18th EFTF (2004), Table 1; W. J. Riley, TheoBR.cpp (2020), the same fits.
    """
    a, b, c = THEO1_BIAS[min(2, max(-2, alpha))]
    return a + b / (0.75 * m) ** c
