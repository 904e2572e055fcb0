"""Fit: the five IEEE 952/1293 noise terms of an Allan deviation curve, with 95 % intervals.

Default method ``ieee``: the Allan *variance* model (IEEE Std 952-1997 Annex C, eq. C.2-C.14; IEEE Std
1293-1998 Annex J)

    sigma^2(tau) = 3 Q^2/tau^2 + N^2/tau + (2 ln2/pi) B^2 + K^2 tau/3 + R^2 tau^2/2

solved for the non-negative squares (Q^2 .. R^2) by weighted non-negative least squares
(:func:`scipy.optimize.nnls`), each point weighted by its chi-squared spread (relative standard
deviation sqrt(2/EDF) of an AVAR estimate, NIST SP 1065 sec. 5.3), the weights re-evaluated at the
fitted model. Intervals: profile likelihood, calibrated by a seeded parametric bootstrap that simulates
the fitted model over the record (see :func:`bootstrap_ratios`). A term that never dominates the fitted
curve over the measured tau range is ``identifiable: false``: its ``lo`` is 0 and its ``hi`` the upper
end of its profile interval, an upper bound.

Also: ``paper`` (the study's least squares on the deviation, with its own conversion factors) and
``slopes`` (the MathWorks straight-line reading of the log-log curve); both are reported beside the
default.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import polars as pl

from allanflow.domain import TERMS, is_accel, kind_of

BIAS_FACTOR = 2 * math.log(2) / math.pi  # plateau of flicker noise in the Allan variance
CONFIDENCE = 0.95
# bootstrap draws per axis: 40 give the intervals the coverage of 100 (benchmarks/coverage_study.py) and
# the goodness-of-fit test a 1.5 % false-alarm rate (benchmarks/gof_false_alarm.py); see docs/performance.md
N_BOOT = 40
IRLS_ROUNDS = 4
BOUND_RTOL = 1e-7  # a profile bound's relative precision: far below the bootstrap's Monte-Carlo error

ACCEL_UNITS = {"Q": "m/s", "N": "m/s^1.5", "B": "m/s^2", "K": "m/s^2.5", "R": "m/s^3"}
GYRO_UNITS = {"Q": "rad", "N": "rad/s^0.5", "B": "rad/s", "K": "rad/s^1.5", "R": "rad/s^2"}


def design(tau: np.ndarray) -> np.ndarray:
    """Columns of the AVAR model for the squared coefficients, in the order of TERMS.

    Parameters
    ----------
    tau : numpy.ndarray
        Averaging times (s).

    Returns
    -------
    numpy.ndarray
        Shape (n, 5): 3/tau^2, 1/tau, 2 ln2/pi, tau/3, tau^2/2, so that ``design(tau) @ [Q^2, N^2, B^2,
        K^2, R^2]`` is the Allan variance.

    References
    ----------
    IEEE Std 952-1997, Annex C, eq. C.2, C.5, C.9, C.12, C.14 (the five terms' Allan variances).
    """
    return np.column_stack([3.0 / tau**2, 1.0 / tau, np.full_like(tau, BIAS_FACTOR), tau / 3.0, tau**2 / 2.0])


THEO1_ALPHA = (2, 0, -1, -2, -2)  # S_y ~ f^alpha of Q N B K R alone (R: no power law; its ratio is derived)


def rate_ramp_theo1_ratio(m: int) -> float:
    """AVAR / Theo1 of a rate ramp at even Theo1 factor m (tau = 0.75 m tau0), exact.

    A ramp y = R t has the phase x = R t^2 / 2, whose bracket in NIST SP 1065 eq. (30) is
    (R tau0^2 / 2) (m^2/2 - 2 delta^2) at every i, so Theo1 = (R tau0 / 2)^2 S / (0.75 m^2) with
    S = sum over delta = 0 .. m/2 - 1 of (m^2/2 - 2 delta^2)^2 / (m/2 - delta), and AVAR = R^2 tau^2 / 2
    (IEEE Std 952-1997 Annex C, eq. C.14): the ratio is 0.84375 m^4 / S, 81/22 = 3.68 as m grows.
    """
    delta = np.arange(m // 2, dtype=float)
    total = float(np.sum((m * m / 2 - 2 * delta**2) ** 2 / (m / 2 - delta)))
    return 0.84375 * float(m) ** 4 / total


def theo1_design(tau: np.ndarray, theo1_m: np.ndarray) -> np.ndarray:
    """:func:`design`, with the rows of Theo1 variances (``theo1_m`` > 0, their even factor) divided by
    each term's AVAR / Theo1 ratio (Howe & Tasset 2004 Table 1 via
    :func:`allanflow.stats.confidence.theo1_bias`; the rate ramp's by :func:`rate_ramp_theo1_ratio`), so
    that its product with Q^2 .. R^2 is each row's expected statistic."""
    from allanflow.stats.confidence import theo1_bias

    basis = design(tau)
    for i in np.flatnonzero(theo1_m > 0):
        m = int(theo1_m[i])
        ratios = [theo1_bias(a, m) for a in THEO1_ALPHA[:4]] + [rate_ramp_theo1_ratio(m)]
        basis[i] = basis[i] / np.array(ratios)
    return basis


class Weighted:
    """A basis (n, p) weighted by the points' sigmas and column-scaled, for the many non-negative
    least-squares problems (profile points) that share both."""

    def __init__(self, basis: np.ndarray, sigma: np.ndarray) -> None:
        a = basis / sigma[:, None]
        scale = np.linalg.norm(a, axis=0)
        scale[scale == 0] = 1.0
        self.basis, self.sigma, self.scaled, self.scale = basis, sigma, a / scale, scale
        self._held: dict[int, tuple[list[int], Weighted]] = {}

    def solve(self, avar: np.ndarray) -> np.ndarray:
        """The non-negative squared coefficients that fit ``avar`` best in the weighted sense."""
        from scipy.optimize import nnls  # here: the report, which only draws the model, does not load it

        return nnls(self.scaled, avar / self.sigma, maxiter=50 * self.scaled.shape[1])[0] / self.scale

    def holding(self, j: int) -> tuple[list[int], Weighted]:
        """The other columns and their problem, for profiling term j."""
        if j not in self._held:
            others = [i for i in range(self.basis.shape[1]) if i != j]
            self._held[j] = (others, Weighted(self.basis[:, others], self.sigma))
        return self._held[j]


def fit_avar(tau: np.ndarray, avar: np.ndarray, edf: np.ndarray, basis: np.ndarray | None = None) -> np.ndarray:
    """Weighted non-negative least-squares fit of the AVAR model.

    Parameters
    ----------
    tau : numpy.ndarray
        Averaging times (s).
    avar : numpy.ndarray
        Allan variances at ``tau`` (squared unit of the rate, e.g. (m/s^2)^2).
    edf : numpy.ndarray
        Equivalent degrees of freedom of each estimate.
    basis : numpy.ndarray, optional
        The model's columns at ``tau`` (default :func:`design`; :func:`theo1_design` with Theo1 rows).

    Returns
    -------
    numpy.ndarray
        The squared coefficients (Q^2, N^2, B^2, K^2, R^2), SI, all >= 0.

    Notes
    -----
    Each point is weighted by 1/sigma with sigma = model * sqrt(2/EDF), the standard deviation of a
    chi-squared AVAR estimate (NIST SP 1065, sec. 5.3, eq. 56); the first pass takes the data for the
    model, then IRLS_ROUNDS passes the fitted model (weights from the noisy data would pull the fit low).

    References
    ----------
    IEEE Std 952-1997, Annex C, eq. C.2-C.14; IEEE Std 1293-1998, Annex J; NIST SP 1065 (2008), sec. 5.3.
    """
    basis = design(tau) if basis is None else basis
    rel = np.sqrt(2.0 / edf)
    theta = Weighted(basis, avar * rel).solve(avar)
    for _ in range(IRLS_ROUNDS):
        model = basis @ theta
        if not np.all(model > 0):
            break
        theta = Weighted(basis, model * rel).solve(avar)
    return theta


def dominant_terms(tau: np.ndarray, theta: np.ndarray) -> set[str]:
    """Terms whose contribution is the largest of the five at one measured tau (s) at least."""
    parts = design(tau) * theta
    winners = np.argmax(parts, axis=1)
    return {TERMS[i] for i in np.unique(winners) if theta[i] > 0}


def _edf_of(table: pl.DataFrame) -> np.ndarray:
    """EDF per row (sorted by tau), never more than at any shorter tau; the term count where no EDF
    could be identified.

    An estimate at a longer tau averages fewer independent stretches, so its EDF cannot exceed a shorter
    tau's; a row whose noise identification jumps (white phase noise found in a hump) would otherwise
    carry fifty times its neighbours' weight (Greenhall & Riley 2004; NIST SP 1065 sec. 5.3, Table 7)."""
    edf = table["edf"].to_numpy().astype(float)
    fallback = table["n_terms"].to_numpy().astype(float)
    return np.minimum.accumulate(np.where(np.isfinite(edf) & (edf > 0), edf, np.maximum(fallback, 1.0)))


MAX_SIM_POINTS = 1 << 15
MIN_PIECE_POINTS = 1 << 12


def record_shape(table: pl.DataFrame) -> tuple[float, int]:
    """Sampling rate (Hz) and sample count of the record behind an overlapping-ADEV table."""
    if "theo1_m" in table.columns:
        table = table.filter(pl.col("theo1_m") == 0)
    first = table.sort("m").row(0, named=True)
    rate_hz = first["m"] / first["tau_s"]
    n_samples = int(first["n_terms"] + 2 * first["m"] - 1)
    return rate_hz, n_samples


@dataclass(frozen=True)
class PointFit:
    """The weighted fit of one axis' curve: its points, the fitted squares (Q^2 .. R^2) and the
    points' standard deviations at the fitted model, with the shape of the record behind them."""

    tau: np.ndarray  # s
    avar: np.ndarray  # squared units of the axis
    edf: np.ndarray
    theta: np.ndarray
    sigma: np.ndarray
    rate_hz: float
    n_samples: int
    theo1_m: np.ndarray | None = None  # per point its Theo1 factor, 0 for an OADEV point; None: all OADEV

    @functools.cached_property
    def basis(self) -> np.ndarray:
        return design(self.tau) if self.theo1_m is None else theo1_design(self.tau, self.theo1_m)

    @functools.cached_property
    def model(self) -> np.ndarray:
        return self.basis @ self.theta

    @functools.cached_property
    def weighted(self) -> Weighted:
        return Weighted(self.basis, self.sigma)


def point_fit(table: pl.DataFrame) -> PointFit:
    """The weighted non-negative fit of one axis' curve.

    Parameters
    ----------
    table : polars.DataFrame
        One axis' rows of allan.parquet sorted by tau: ``m``, ``tau_s`` (s), ``adev`` (SI unit of the
        rate), ``n_terms``, ``edf``.

    Returns
    -------
    PointFit
        The points, the fitted squares (Q^2 .. R^2, SI) of :func:`fit_avar`, the points' standard
        deviations at the fitted model (model * sqrt(2/EDF)) and the record's rate (Hz) and length.

    References
    ----------
    IEEE Std 952-1997, Annex C, eq. C.2-C.14; NIST SP 1065 (2008), sec. 5.3.
    """
    tau = table["tau_s"].to_numpy()
    avar = table["adev"].to_numpy() ** 2
    edf = _edf_of(table)
    theo1_m = table["theo1_m"].to_numpy() if "theo1_m" in table.columns else None
    basis = design(tau) if theo1_m is None else theo1_design(tau, theo1_m)
    theta = fit_avar(tau, avar, edf, basis)
    if theo1_m is not None and np.any(theo1_m > 0):
        edf = _theo1_edf_at_model(tau, theta, theo1_m, edf, record_shape(table)[1])
        theta = fit_avar(tau, avar, edf, basis)
    model = basis @ theta
    sigma = np.where(model > 0, model, avar) * np.sqrt(2.0 / edf)
    rate_hz, n_samples = record_shape(table)
    return PointFit(tau, avar, edf, theta, sigma, rate_hz, n_samples, theo1_m)


def _theo1_edf_at_model(tau, theta, theo1_m, edf, n_samples: int) -> np.ndarray:
    """The EDF of each Theo1 row from Howe's formula (:func:`allanflow.stats.confidence.theo1_edf`) for the
    noise type of the term that dominates the fitted model there, never more than at a shorter tau."""
    from allanflow.stats.confidence import theo1_edf

    dominant = np.argmax(design(tau) * theta, axis=1)
    out = edf.copy()
    for i in np.flatnonzero(theo1_m > 0):
        out[i] = max(theo1_edf(THEO1_ALPHA[dominant[i]], int(theo1_m[i]), n_samples + 1), 1.0)
    return np.minimum.accumulate(out)


def bootstrap_ratios(fits: list[PointFit], n_boot: int, seed: int) -> list[np.ndarray]:
    """Seeded parametric bootstrap of AVAR / model, correlated across tau as real estimates are.

    Parameters
    ----------
    fits : list of PointFit
        Fits sharing taus and record shape (the axes of a session).
    n_boot : int
        Draws.
    seed : int
        Seed of the draws (a fit's draws depend on it and its own model only).

    Returns
    -------
    list of numpy.ndarray
        Per fit, shape (n_boot, n_tau): each simulated AVAR over the fitted model at the fit's taus.

    Notes
    -----
    Each draw simulates the fitted model over the full record length; a record longer than
    MAX_SIM_POINTS samples is simulated at a rate k times lower, which has the statistics of the real
    record averaged over k samples (true of all five terms). Taus shorter than that coarse step come from
    a full-rate piece of 4 k samples or more, which has their correlation; its fluctuations shrink by
    sqrt(piece / record), as an estimate's spread does with length. Taus longer than the record can
    show, and the Theo1 rows beyond the last OADEV tau, keep independent chi-squared draws with their
    own EDF (NIST SP 1065, sec. 5.3; Howe's Theo1 EDF): their correlation with each other and with the
    OADEV tail is left out.

    One simulation serves every fit: each term is simulated once at unit coefficient and a fit's series
    is the sum of those scaled by its coefficients, which has the distribution of a record simulated
    for that fit alone (the terms are independent and the phase is linear in them).
    """
    first = fits[0]
    tau, rate_hz, n_samples = first.tau, first.rate_hz, first.n_samples
    k = max(1, math.ceil(n_samples / MAX_SIM_POINTS))
    sim_rate, n_sim = rate_hz / k, n_samples // k
    m_sim = np.round(tau * sim_rate).astype(np.int64)
    oadev = np.ones(tau.size, dtype=bool) if first.theo1_m is None else first.theo1_m == 0
    usable = (m_sim >= 1) & (m_sim <= (n_sim - 1) // 2) & (n_sim >= 8) & oadev
    short = (m_sim < 1) & usable.any() & (k > 1) & oadev
    piece = min(MAX_SIM_POINTS, max(MIN_PIECE_POINTS, 64 * k))
    sim_seed, chi_seed = np.random.SeedSequence(seed).spawn(2)
    # every fit draws from its own copy of one stream, and all five terms are always simulated: a fit's
    # intervals depend on its data and the seed only, never on the other axes fitted beside it
    chi_rngs = [np.random.default_rng(chi_seed) for _ in fits]
    out = [np.empty((n_boot, tau.size)) for _ in fits]
    grids = [
        (
            _AvarOverModel(tau[usable], f.theta, sim_rate, n_sim + 1),
            _AvarOverModel(tau[short], f.theta, rate_hz, piece + 1),
        )
        for f in fits
    ]
    coefficients = [np.sqrt(f.theta) if np.any(f.theta > 0) else None for f in fits]  # None: nothing to simulate
    records = unit_records(sim_rate, n_sim if usable.any() else 0, rate_hz, piece if short.any() else 0, sim_seed)
    for b, (record, short_record) in enumerate(itertools.islice(records, n_boot)):
        for f, chi_rng, ratios, (grid, short_grid), c in zip(fits, chi_rngs, out, grids, coefficients):
            ratios[b] = chi_rng.chisquare(f.edf) / f.edf
            if record is None or c is None:
                continue
            ratios[b, usable] = grid(c @ record)
            if short_record is not None:
                ratio = short_grid(c @ short_record)
                ratios[b, short] = 1.0 + (ratio - 1.0) * math.sqrt(piece / n_samples)
    return out


def unit_records(
    sim_rate: float, n_sim: int, rate_hz: float, piece: int, sim_seed: np.random.SeedSequence
) -> Iterator[tuple[np.ndarray | None, np.ndarray | None]]:
    """Endless draws of the mean-free unit phases (5, n + 1) of a record of ``n_sim`` samples at
    ``sim_rate`` (Hz) and of a piece of ``piece`` samples at ``rate_hz`` (None where the count is 0)."""
    rng = np.random.default_rng(sim_seed)
    while True:
        record = _unit_phases(sim_rate, n_sim, rng) if n_sim else None
        short_record = _unit_phases(rate_hz, piece, rng) if piece else None
        yield record, short_record


def _unit_phases(rate_hz: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Mean-free phases (5, n + 1) of one simulated record of each term at unit coefficient: x[0] = 0,
    x[k] = sum(y[:k] - mean(y)) / rate_hz."""
    from allanflow.stats.simulate import term_series

    out = np.zeros((len(TERMS), n + 1))
    for row, term in zip(out, TERMS):
        y = term_series(term, 1.0, n, rate_hz, rng)
        np.cumsum((y - y.mean()) / rate_hz, out=row[1:])
    return out


class _AvarOverModel:
    """Overlapping AVAR of a phase over the model at each tau, both at tau rounded to whole samples, for
    many phases of ``n_phase`` points: what depends on the taus, the model and the length is made once."""

    def __init__(self, tau: np.ndarray, theta: np.ndarray, rate_hz: float, n_phase: int) -> None:
        m_all = np.maximum(np.round(tau * rate_hz).astype(np.int64), 1)
        self.ms = np.unique(m_all)
        tau_m = self.ms / rate_hz
        self.terms, self.scale = n_phase - 2 * self.ms, 2.0 * tau_m**2
        self.model = design(tau_m) @ theta
        self.where = np.searchsorted(self.ms, m_all)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        from allanflow.stats import allan_kernels

        avar = allan_kernels.overlapping_diff_sums(x, self.ms, 2) / self.terms / self.scale
        return (avar / self.model)[self.where]


def _wrss(basis: np.ndarray, avar: np.ndarray, sigma: np.ndarray, theta: np.ndarray) -> float:
    return float(np.sum(((basis @ theta - avar) / sigma) ** 2))


def _profile_theta(w: Weighted, avar, j: int, value: float) -> np.ndarray:
    """Best non-negative fit with term j held at ``value`` (the other terms refitted)."""
    return _Profile(w, avar, j).theta_at(value).copy()


def _profile_thetas(w: Weighted, rows: np.ndarray, j: int, value: float, near: np.ndarray) -> np.ndarray:
    """:func:`_profile_theta` of each row of ``rows`` (B, n): the fits (B, p), each tried first on the
    face of ``near`` (p,), a fit close to them."""
    others, _ = w.holding(j)
    thetas = np.empty((len(rows), w.basis.shape[1]))
    held = rows - w.basis[:, j] * value
    thetas[:, others] = nnls_batch(w.basis[:, others], held, np.broadcast_to(w.sigma, held.shape), guess=near[others])
    thetas[:, j] = value
    return thetas


def _rows_wrss(basis: np.ndarray, rows: np.ndarray, sigma: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """:func:`_wrss` of each row of ``rows`` (B, n) with the fits ``thetas`` (B, p)."""
    return np.sum(((thetas @ basis.T - rows) / sigma) ** 2, axis=1)


class _Profile:
    """The increase of the weighted residual sum of squares over ``best`` when term j is held at a value,
    as a function of that value."""

    def __init__(self, w: Weighted, avar: np.ndarray, j: int, best: float = 0.0) -> None:
        others, self.rest = w.holding(j)
        self.others, self.j, self.column, self.avar, self.best = np.array(others), j, w.basis[:, j], avar, best
        self.basis, self.sigma = w.basis, w.sigma

    def theta_at(self, value: float) -> np.ndarray:
        """The best fit with term j held at ``value`` (the other terms refitted)."""
        theta = np.empty(self.basis.shape[1])
        theta[self.others] = self.rest.solve(self.avar - self.column * value)
        theta[self.j] = value
        return theta

    def __call__(self, value: float) -> float:
        return _wrss(self.basis, self.avar, self.sigma, self.theta_at(value)) - self.best


def _profile_bound(w: Weighted, avar, j, theta_hat, best, threshold, upward: bool) -> float:
    """The squared coefficient where the profile excess reaches ``threshold`` (bracketed by doubling,
    then found by :func:`scipy.optimize.brentq`, the excess being continuous and monotone on each side
    of the fit)."""
    from scipy.optimize import brentq

    start = theta_hat[j]
    scale = max(start, 1e-6 * float(np.max(avar) / np.max(w.basis[:, j])))
    excess = _Profile(w, avar, j, best)
    if not upward:
        if start == 0 or excess(0.0) <= threshold:
            return 0.0
        lo, hi = 0.0, start
    else:
        hi = scale * 2
        for _ in range(60):
            if excess(hi) > threshold:
                break
            hi *= 2
        else:  # no value the curve rules out
            return hi
        lo = start
    if excess(start) >= threshold:  # a threshold at or below the fit's own excess (zero): the bound is the fit
        return start
    return brentq(lambda value: excess(value) - threshold, lo, hi, xtol=BOUND_RTOL * hi * 1e-3, rtol=BOUND_RTOL)


def fit_ieee(table: pl.DataFrame, seed: int = 0, n_boot: int = N_BOOT) -> dict[str, dict]:
    """The IEEE fit of one axis' curve with its 95 % intervals (no range search, no curve checks).

    Parameters
    ----------
    table : polars.DataFrame
        One axis' rows of allan.parquet sorted by tau (see :func:`point_fit`).
    seed : int
        Seed of the parametric bootstrap.
    n_boot : int
        Bootstrap draws.

    Returns
    -------
    dict
        Per term (Q, N, B, K, R) ``value``, ``lo``, ``hi`` (SI: Q m/s or rad, N m/s^1.5 or rad/s^0.5,
        B m/s^2 or rad/s, K m/s^2.5 or rad/s^1.5, R m/s^3 or rad/s^2) and ``identifiable``.

    References
    ----------
    IEEE Std 952-1997, Annex C; IEEE Std 1293-1998, Annex J; NIST SP 1065 (2008), sec. 5.3.
    """
    fit = point_fit(table)
    return profile_intervals(fit, bootstrap_ratios([fit], n_boot, seed)[0])


def profile_intervals(fit: PointFit, ratios: np.ndarray) -> dict[str, dict]:
    """Per term: value, 95 % interval (SI) and whether the curve shows it, from the bootstrap ``ratios``
    (shape (n_boot, n_tau), see :func:`bootstrap_ratios`).

    The intervals are profile-likelihood intervals calibrated by the parametric bootstrap: for each
    term the 95th percentile of the profile excess at the simulated truth (each draw is the fitted model
    times one row of ``ratios``, see :func:`bootstrap_ratios`) sets the threshold that the real data's
    profile must stay under. Profiling refits the other four terms, so a trade-off between terms widens
    the interval as it should.

    A bound is then re-tested in the world at that bound (a Neyman construction): see
    :func:`_retested_bound`.
    """
    basis, theta, sigma, model, w = fit.basis, fit.theta, fit.sigma, fit.model, fit.weighted
    draws = model * ratios
    best = refit_wrss(fit, ratios)
    excess = np.column_stack(
        [
            _rows_wrss(basis, draws, sigma, _profile_thetas(w, draws, j, theta[j], theta)) - best
            for j in range(len(TERMS))
        ]
    )
    thresholds = np.percentile(excess, 100 * CONFIDENCE, axis=0)
    best = _wrss(basis, fit.avar, sigma, theta)
    dominant = dominant_terms(fit.tau, theta)
    out = {}
    for j, term in enumerate(TERMS):
        lo = _profile_bound(w, fit.avar, j, theta, best, thresholds[j], upward=False)
        hi = _profile_bound(w, fit.avar, j, theta, best, thresholds[j], upward=True)
        hi = _retested_bound(fit, ratios, j, best, thresholds[j], hi, upward=True)
        if term in dominant and lo > 0:
            lo = _retested_bound(fit, ratios, j, best, thresholds[j], lo, upward=False)
        # resolved: the term dominates some tau and its interval leaves out zero (else an upper bound)
        identifiable = term in dominant and lo > 0
        value = math.sqrt(theta[j])
        out[term] = {
            "value": value,
            "lo": math.sqrt(lo) if identifiable else 0.0,
            "hi": max(math.sqrt(hi), value),
            "identifiable": identifiable,
        }
    return out


RETEST_ROUNDS = 3


def _retested_bound(
    fit: PointFit, ratios: np.ndarray, j: int, best: float, threshold: float, bound: float, upward: bool
) -> float:
    """A profile bound of term j (squared coefficient) re-tested in the world at that bound.

    The first threshold comes from draws around the fitted model. Where the bound lies far from the fit
    (a term traded against its neighbours, such as K against B and R in a short record, or a term fitted
    at zero), draws around the bound judge it: simulated there, refitted as the data are (their own
    model weights), their profile excess at the bound's value is larger than around the fit, because a
    refit that lets a neighbour take the term's share, as the data's fit did, puts small weights where
    the term would show. The threshold only grows (the interval only widens) and is re-tested at the
    widened bound, for RETEST_ROUNDS rounds at most.
    """
    for _ in range(RETEST_ROUNDS):
        world = _profile_theta(fit.weighted, fit.avar, j, bound)
        retested = _threshold_at(fit, ratios, j, world)
        if retested <= 1.02 * threshold:
            break
        threshold = retested
        bound = _profile_bound(fit.weighted, fit.avar, j, fit.theta, best, threshold, upward)
    return bound


def _threshold_at(fit: PointFit, ratios: np.ndarray, j: int, world: np.ndarray) -> float:
    """95th percentile of the profile excess at term j's value ``world[j]`` over draws simulated at
    ``world`` (squared coefficients) and each analysed as the data are."""
    basis = fit.basis
    draws = (basis @ world) * ratios  # (n_boot, n_tau)
    rel = np.sqrt(2.0 / fit.edf)
    sigma = draws * rel
    theta = nnls_batch(basis, draws, sigma, guess=world)
    for _ in range(IRLS_ROUNDS):
        model = theta @ basis.T
        sigma = np.where(model > 0, model, draws) * rel
        theta = nnls_batch(basis, draws, sigma, guess=theta)
    best = _rows_wrss(basis, draws, sigma, theta)
    others = [i for i in range(basis.shape[1]) if i != j]
    held = draws - basis[:, j] * world[j]
    rest = nnls_batch(basis[:, others], held, sigma, guess=theta[:, others])
    profile = _rows_wrss(basis[:, others], held, sigma, rest)
    return float(np.percentile(profile - best, 100 * CONFIDENCE))


def nnls_batch(basis: np.ndarray, b: np.ndarray, sigma: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
    """Many weighted non-negative least-squares problems over one basis.

    Parameters
    ----------
    basis : numpy.ndarray
        Shape (n, p), p small (the model's five columns or fewer).
    b, sigma : numpy.ndarray
        Shape (B, n): each row one problem's data and the points' standard deviations (units of b).
    guess : numpy.ndarray, optional
        Shape (B, p) or (p,): a fit near each problem's (a previous round's, the simulated truth); only
        which of its entries are positive is used, as the face tried first.

    Returns
    -------
    numpy.ndarray
        Shape (B, p): per problem the x >= 0 minimising sum(((basis @ x - b) / sigma)^2).

    Notes
    -----
    Each problem's columns are scaled to unit norm. With a ``guess``, all problems are first solved at
    once on their guessed faces (the columns left free): a solution that is feasible and satisfies the
    Karush-Kuhn-Tucker conditions (no column left out lowers the objective) is, for this convex
    problem, the optimum (Lawson & Hanson 1974, ch. 23). The bootstrap's refits mostly keep the support
    of the fit they start from, so few problems remain; those, and all of them without a guess, go to
    :func:`scipy.optimize.nnls` one at a time. tests/test_fit_reference.py holds the result, with and
    without guesses, to :func:`scipy.optimize.nnls`.
    """
    from scipy.optimize import nnls

    a = basis[None, :, :] / sigma[:, :, None]
    scale = np.linalg.norm(a, axis=1)  # (B, p)
    scale[scale == 0] = 1.0
    a = a / scale[:, None, :]
    data = b / sigma
    n_batch, p = scale.shape
    x = np.zeros((n_batch, p))
    todo = np.arange(n_batch)
    if guess is not None:
        solved, on_faces = _solve_on_guessed_faces(a, data, np.broadcast_to(guess, x.shape) > 0)
        x[solved] = on_faces[solved]
        todo = np.flatnonzero(~solved)
    for i in todo:
        x[i] = nnls(a[i], data[i], maxiter=50 * p)[0]
    return x / scale


KKT_TOLERANCE = 1e-12  # of the column-scaled gradient (columns of unit norm, data of order 1 per point)


def _solve_on_guessed_faces(a: np.ndarray, data: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each problem min |a x - data| (a: (B, n, p), columns of unit norm; data: (B, n)) solved with
    only its columns ``free`` (B, p) non-zero: whether that solution is the non-negative optimum
    (feasible and the KKT conditions hold), and the solutions (B, p)."""
    gram = np.matmul(a.transpose(0, 2, 1), a)
    rhs = np.matmul(a.transpose(0, 2, 1), data[:, :, None])[:, :, 0]
    x = np.zeros(rhs.shape)
    code = free @ (1 << np.arange(free.shape[1]))  # a face as the bits of its free columns
    for face in np.unique(code):
        columns = np.flatnonzero(free[np.argmax(code == face)])
        mine = np.flatnonzero(code == face)
        if columns.size:
            g = gram[mine][:, columns[:, None], columns[None, :]]
            x[mine[:, None], columns[None, :]] = _solve_stack(g, rhs[mine][:, columns])
    gradient = np.matmul(gram, x[:, :, None])[:, :, 0] - rhs
    feasible = np.all((x > 0) == free, axis=1)
    return feasible & np.all((gradient >= -KKT_TOLERANCE) | free, axis=1), x


def _solve_stack(g: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Solutions (B, k) of the systems g (B, k, k) x = c (B, k); least squares where some g is singular."""
    try:
        return np.linalg.solve(g, c[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a face whose columns are dependent in some problem
        return np.matmul(np.linalg.pinv(g), c[:, :, None])[:, :, 0]


PAPER_POWERS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def fit_paper(table: pl.DataFrame) -> dict:
    """The study's procedure: ordinary least squares of sigma(tau) = sum A_i tau^i, then its factors.

    Returns the raw A_i, the coefficients as the study converts them (study units: m/s, m/s/sqrt(h),
    m/s^2, m/s/h^1.5, m/s/h^2), and the consistent SI values from the same A_i. The study's K and R
    conversions drop the sqrt(3) and sqrt(2) of its own Table 1: K = 60*3600 A_1/2 where the model
    gives K = sqrt(3) A_1/2, and R = 3600^2 A_1 where it gives R = sqrt(2) A_1.
    """
    tau = table["tau_s"].to_numpy()
    dev = table["adev"].to_numpy()
    basis = np.column_stack([tau**p for p in PAPER_POWERS])
    coef, *_ = np.linalg.lstsq(basis, dev, rcond=None)
    a = dict(zip(("A_-1", "A_-1/2", "A_0", "A_1/2", "A_1"), coef.tolist()))
    study = {
        "Q": a["A_-1"] / math.sqrt(3),
        "N": 60 * a["A_-1/2"],
        "B": a["A_0"] / 0.664,
        "K": 60 * 3600 * a["A_1/2"],
        "R": 3600**2 * a["A_1"],
    }
    consistent_si = {
        "Q": a["A_-1"] / math.sqrt(3),
        "N": a["A_-1/2"],
        "B": a["A_0"] / 0.664,
        "K": math.sqrt(3) * a["A_1/2"],
        "R": math.sqrt(2) * a["A_1"],
    }
    return {"A": a, "study_units": study, "consistent_si": consistent_si}


SLOPE_TOLERANCE = 0.15  # local log-log slope within this of the term's slope: inside its region
SLOPE_REGION_SEGMENTS = 3  # consecutive segments a region spans at least (a factor 2 of tau at 10 a decade)


def fit_slopes(table: pl.DataFrame) -> dict:
    """Straight-line method of the MathWorks example "Inertial Sensor Noise Analysis Using Allan Variance".

    Parameters
    ----------
    table : polars.DataFrame
        One axis' rows of allan.parquet (``tau_s`` in s, ``adev`` in the axis' SI unit), sorted by tau.

    Returns
    -------
    dict
        Per term its value (SI) or None, and under ``"reasons"`` why a term has no value.

    Notes
    -----
    As published: the local slope of log10 ADEV against log10 tau between consecutive points; for a
    term of slope s the segment whose slope is closest to s fixes the line sigma = c tau^s through its
    first point, and the term is read off that line: N at tau = 1 s (s = -1/2), K at tau = 3 s
    (s = +1/2), B = sigma / sqrt(2 ln2 / pi) on the flat line (s = 0); Q at tau = sqrt(3) s (s = -1) and
    R at tau = sqrt(2) s (s = +1) by the same construction (IEEE Std 952-1997 Annex C, eq. C.5, C.9, C.12).
    The example looks for the slope anywhere; here only within a region of it, at least
    SLOPE_REGION_SEGMENTS consecutive segments within SLOPE_TOLERANCE of s. Where the curve has no such
    region the term gets no value, and its reason says so.
    """
    tau = table["tau_s"].to_numpy()
    dev = table["adev"].to_numpy()
    out: dict = dict.fromkeys(TERMS)
    reasons: dict[str, str] = {}
    if tau.size < SLOPE_REGION_SEGMENTS + 1:
        return out | {"reasons": dict.fromkeys(TERMS, f"fewer than {SLOPE_REGION_SEGMENTS + 1} points")}
    log_tau, log_dev = np.log10(tau), np.log10(dev)
    local_slope = np.diff(log_dev) / np.diff(log_tau)
    readings = {
        "Q": (-1.0, math.sqrt(3.0), 1.0),
        "N": (-0.5, 1.0, 1.0),
        "B": (0.0, 1.0, 1 / math.sqrt(BIAS_FACTOR)),
        "K": (0.5, 3.0, 1.0),
        "R": (1.0, math.sqrt(2.0), 1.0),
    }
    for term, (slope, at_tau, factor) in readings.items():
        region = _slope_region(local_slope, slope)
        if region is None:
            reasons[term] = (
                f"no region of slope {slope:+g} (at least {SLOPE_REGION_SEGMENTS} consecutive "
                f"segments within ±{SLOPE_TOLERANCE:g}) on the curve"
            )
            continue
        i = int(region[np.argmin(np.abs(local_slope[region] - slope))])
        intercept = log_dev[i] - slope * log_tau[i]
        out[term] = float(factor * 10 ** (slope * math.log10(at_tau) + intercept))
    return out | {"reasons": reasons}


def _slope_region(local_slope: np.ndarray, slope: float) -> np.ndarray | None:
    """Indices of the segments inside runs of at least SLOPE_REGION_SEGMENTS within SLOPE_TOLERANCE of
    ``slope``, or None."""
    inside = np.abs(local_slope - slope) <= SLOPE_TOLERANCE
    edges = np.diff(np.concatenate(([0], inside.astype(np.int8), [0])))
    runs = [np.arange(a, b) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]
    runs = [r for r in runs if r.size >= SLOPE_REGION_SEGMENTS]
    return np.concatenate(runs) if runs else None


def model_adev(tau: np.ndarray, coefficients: dict[str, float]) -> np.ndarray:
    """The Allan deviation of the IEEE model.

    Parameters
    ----------
    tau : array_like
        Averaging times (s).
    coefficients : dict
        Q, N, B, K, R in SI (see :func:`fit_ieee`).

    Returns
    -------
    numpy.ndarray
        ADEV at ``tau`` (SI unit of the rate), IEEE Std 952-1997 Annex C, eq. C.2-C.14 summed.
    """
    theta = np.array([coefficients[t] ** 2 for t in TERMS])
    return np.sqrt(design(np.asarray(tau, dtype=float)) @ theta)


def term_adev(tau: np.ndarray, term: str, value: float) -> np.ndarray:
    """One term's asymptote: the ADEV (SI) at ``tau`` (s) of term ``term`` alone at ``value`` (SI)
    (IEEE Std 952-1997 Annex C, the term's equation among C.2-C.14)."""
    theta = np.zeros(len(TERMS))
    theta[TERMS.index(term)] = value**2
    return np.sqrt(design(np.asarray(tau, dtype=float)) @ theta)


def term_units(axis: str) -> dict[str, str]:
    return ACCEL_UNITS if is_accel(axis) else GYRO_UNITS


def fit_session(
    table: pl.DataFrame, seed: int = 0, filter_tau_s: dict[str, float] | None = None, theo1: pl.DataFrame | None = None
) -> dict:
    """All axes of one session: the IEEE fit held to each curve, and the other methods.

    Parameters
    ----------
    table : polars.DataFrame
        allan.parquet rows of every axis (``axis`` ax .. gz, ``m``, ``tau_s`` s, ``adev`` SI, ``n_terms``,
        ``alpha``, ``edf``).
    seed : int
        Seed of the parametric bootstrap.
    filter_tau_s : dict, optional
        Per axis the time constant (s) of a low-pass filter the checks found.
    theo1 : polars.DataFrame, optional
        Theo1 rows without bias correction (``axis``, ``m`` even factor, ``tau_s`` = 0.75 m tau0 in s,
        ``adev`` the Theo1 deviation in SI, ``edf``); those beyond each axis' last OADEV tau join its fit,
        each term expected at its own Theo1 / AVAR ratio (:func:`theo1_design`).

    Returns
    -------
    dict
        ``{"axes": {axis: {term: {value, lo, hi, identifiable, unit}}}, "methods": {"slopes": ...,
        "paper": ...}, "fit_quality": {axis: ...}}``, SI.

    Notes
    -----
    Axes measured over the same taus share one bootstrap simulation (see :func:`bootstrap_ratios`); each
    axis is fitted over the tau range its model holds (see :func:`checked_fits`) and held to its whole
    curve (see :func:`honest_terms`).
    """
    rows = {a: table.filter(pl.col("axis") == a).sort("tau_s") for a in table["axis"].unique(maintain_order=True)}
    fit_rows = rows if theo1 is None else {a: with_theo1(r, theo1.filter(pl.col("axis") == a)) for a, r in rows.items()}
    fits, ratios, quality = checked_fits(dict(fit_rows), seed, filter_tau_s or {})
    axes: dict[str, dict] = {}
    methods: dict[str, dict] = {"slopes": {}, "paper": {}}
    for axis, axis_rows in rows.items():
        units = term_units(axis)
        fitted = honest_terms(fits[axis], ratios[axis], quality[axis], axis_rows)
        axes[axis] = {term: {**fitted[term], "unit": units[term]} for term in TERMS}
        methods["slopes"][axis] = fit_slopes(axis_rows)
        methods["paper"][axis] = fit_paper(axis_rows)
    return {"axes": axes, "methods": methods, "fit_quality": quality}


def read_theo1(path: str, flat: list[str]) -> pl.DataFrame | None:
    """The Theo1 rows of allan_theo1.parquet for the fit (the constant axes left out); None when the
    table is failed or empty."""
    from allanflow.files import read_table

    table, meta = read_table(path)
    if meta.get("status") != "pass" or table.height == 0:
        return None
    return table.filter(~pl.col("axis").is_in(flat) & (pl.col("adev") > 0))


def with_theo1(rows: pl.DataFrame, theo1: pl.DataFrame) -> pl.DataFrame:
    """One axis' OADEV rows (``theo1_m`` 0) and its Theo1 rows beyond their last tau (``theo1_m`` their
    factor), sorted by tau."""
    beyond = theo1.filter(pl.col("tau_s") > rows["tau_s"].max())
    columns = ["axis", "m", "tau_s", "adev", "n_terms", "edf"]
    oadev = rows.with_columns(pl.lit(0, dtype=pl.Int64).alias("theo1_m"))
    extra = beyond.select(columns).with_columns(pl.col("m").cast(pl.Int64).alias("theo1_m"))
    return pl.concat([oadev, extra], how="diagonal_relaxed").sort("tau_s")


def _same_shape(fits: dict[str, PointFit]) -> list[list[str]]:
    """The axes grouped by taus and record shape, in order of first appearance."""
    groups: dict[tuple, list[str]] = {}
    for axis, f in fits.items():
        groups.setdefault((f.tau.tobytes(), f.rate_hz, f.n_samples), []).append(axis)
    return list(groups.values())


def run(
    allan_path: str,
    qc_path: str,
    settings: dict,
    noise_out: str,
    trimmed_path: str | None = None,
    theo1_path: str | None = None,
) -> dict:
    """The fit stage: allan.parquet (+ qc.json: the output filter, the temperature coefficients) ->
    noise.json, the methods of ``fit.methods`` beside the IEEE fit, which is always made (the estimator
    files come from it, see exports.py). ``theo1_path``: the session's allan_theo1.parquet, whose rows
    beyond the last OADEV tau join the fit (see :func:`fit_session`); None or a failed table: OADEV only."""
    import numba

    from allanflow.contracts import QC, AllanMeta, Noise
    from allanflow.files import read_table

    numba.set_num_threads(1)  # the bootstrap's records are short: threads would only contend with other jobs
    table, raw_meta = read_table(allan_path)
    meta = AllanMeta.from_json(raw_meta)
    qc = QC.read(qc_path)
    if meta.status != "pass" or table.height == 0:
        reason = meta.reason or "no Allan deviation to fit"
        return write_failed(settings, reason, noise_out, stage=meta.stage or "allan")
    flat = constant_axes(table)
    if len(flat) == table["axis"].n_unique():
        reason = "the Allan deviation is zero on every axis (constant output: a stuck or disconnected sensor?)"
        return write_failed(settings, reason, noise_out, stage="fit")
    noise = {
        "session": settings["session"],
        "sensor": settings["sensor_id"],
        "confidence": CONFIDENCE,
        "method": "ieee",
        "status": "pass",
        "axes": {},
    }
    fitted = table.filter(~pl.col("axis").is_in(flat))
    theo1 = read_theo1(theo1_path, flat) if theo1_path else None
    noise |= fit_session(fitted, seed=int(settings["fit"]["seed"]), filter_tau_s=qc.filter_time_constant_s, theo1=theo1)
    if flat:
        noise["excluded_axes"] = {axis: "zero Allan deviation at some tau (constant output)" for axis in flat}
    wanted = settings["fit"]["methods"]
    noise["methods"] = {name: values for name, values in noise["methods"].items() if name in wanted}
    noise["warnings"] = fit_warnings(noise["fit_quality"])
    temperature = (qc.trim.temperature if qc.trim else None) or {}
    noise["temperature"] = {
        axis: {k: c[k] for k in ("value", "lo", "hi", "unit")}
        for axis, c in temperature.get("coefficients", {}).items()
    }
    if trimmed_path is not None:
        noise["spectral"] = spectral_levels(trimmed_path, noise, qc)
    written = Noise.from_json(noise)
    written.write(noise_out)
    return written


def spectral_levels(trimmed_path: str, noise: dict, qc) -> dict[str, dict]:
    """Per fitted axis the Welch PSD's white level beside the Allan N (:mod:`allanflow.stats.spectrum`);
    a disagreement is also a warning.

    Parameters
    ----------
    trimmed_path : str
        The session's trimmed.parquet (samples in SI: m/s^2, rad/s).
    noise : dict
        noise.json as built so far: its ``axes`` (the fitted terms, SI) are read, its ``warnings``
        extended.
    qc : allanflow.contracts.QC
        The session's qc.json (its ``rate_hz`` and each axis' filter time constant).

    Returns
    -------
    dict
        Per axis the noise.json ``spectral`` entry (:func:`allanflow.stats.spectrum.cross_check`).
    """
    from allanflow.files import ColumnTable
    from allanflow.stats import spectrum

    trimmed = ColumnTable(trimmed_path)  # the fitted axes only (the allan stage checked the table's schema)
    out = {}
    for axis, terms in noise["axes"].items():
        level = spectrum.white_level(trimmed[axis].to_numpy(), qc.rate_hz)
        out[axis] = spectrum.cross_check(level, terms["N"], qc.filter_time_constant_s.get(axis))
        if out[axis]["agrees"] is False:
            noise["warnings"].append(f"{axis}: {out[axis]['reason']}")
    return out


def fit_warnings(quality: dict) -> list[str]:
    """One line per axis whose fit left out a tau range or does not describe its curve."""
    out = []
    for axis, q in quality.items():
        for e in q.get("excluded", []):
            out.append(f"{axis}: τ = {e['tau_lo_s']:.3g}-{e['tau_hi_s']:.3g} s left out of the fit: {e['reason']}")
        if q.get("warning"):
            out.append(f"{axis}: {q['warning']}")
        out += [f"{axis}: {n}" for n in q.get("notes", [])]
    return out


def constant_axes(table: pl.DataFrame) -> list[str]:
    """Axes whose Allan deviation is zero at some tau: no noise model fits a constant output."""
    return sorted(table.filter(pl.col("adev") <= 0)["axis"].unique().to_list())


def write_failed(settings: dict, reason: str, noise_out: str, stage: str = "fit"):
    """noise.json of a failed session, saying why and in which stage it failed."""
    from allanflow.contracts import Noise

    noise = Noise.failed(settings["session"], settings["sensor_id"], reason, stage, CONFIDENCE)
    noise.write(noise_out)
    return noise


# --- where the model holds: excluded tau ranges and the goodness of fit ---------------------------
#
# A curve the five terms cannot describe (the short-tau hump of an output low-pass filtered inside the
# sensor, a bump from a periodic disturbance) pulls the weighted fit away from the points it could
# describe, and the terms of such a fit carry intervals that mean nothing. So: the weighted residual sum
# of squares of every axis' fit is compared with the distribution the parametric bootstrap gives it
# (the draws have the points' own chi-squared spread and their correlation across tau); a fit beyond
# the GOF_QUANTILE percentile of the scaled chi-squared matched to those draws does not describe its
# curve. Its worst run of same-signed residuals is then excluded (from the shortest tau on when it
# starts there: a filter's hump), the fit redone, and the test repeated on the kept range. Taus below
# FILTER_TAU_FACTOR time constants of a low-pass filter the checks found are excluded from the start.
# What remains a misfit keeps its values, with intervals widened by the Birge ratio (see below).

GOF_QUANTILE = 99.0  # percent, of the scaled chi-squared fitted to the refitted draws
FILTER_TAU_FACTOR = 10.0
FILTER_REASON_START = "below"  # how the reason of a range left out for a low-pass filter begins
MIN_FIT_POINTS = 6
RUN_SIGMAS = 2.0  # a residual run: consecutive points of one sign this many sigmas from the model
MAX_EXCLUSIONS = 8
# The search's yardstick: the chi-squared expectation of independent points. Correlated AVAR points sit
# well below it when the model holds (bootstrap medians of 0.3-0.4 per point), and a broken model's own
# bootstrap says nothing about the range that would hold, so the search uses this fixed scale and the
# kept range is then tested with its own bootstrap.
SEARCH_WRSS_PER_POINT = 1.0
MAX_BUMP_RATIO = 4.0  # an interior range left out spans at most this factor of tau (0.6 decade)


def refit_wrss(fit: PointFit, ratios: np.ndarray) -> np.ndarray:
    """Per bootstrap draw, the weighted residual sum of squares of the refitted model (the statistic's
    distribution when the model holds)."""
    draws = fit.model * ratios
    sigma = np.broadcast_to(fit.sigma, draws.shape)
    return _rows_wrss(fit.basis, draws, sigma, nnls_batch(fit.basis, draws, sigma, guess=fit.theta))


def goodness_of_fit(fit: PointFit, ratios: np.ndarray) -> dict:
    """The fit's weighted residual sum of squares against its bootstrap distribution.

    Parameters
    ----------
    fit : PointFit
        The fit over its kept range.
    ratios : numpy.ndarray
        Its bootstrap draws (see :func:`bootstrap_ratios`).

    Returns
    -------
    dict
        ``wrss`` (dimensionless), ``threshold`` (its GOF_QUANTILE percentile under the model, see
        :func:`scaled_chi2_quantile`), ``median`` of the refitted draws, ``p_value``, ``consistent``
        (WRSS at or below the threshold) and ``n_points``.
    """
    simulated = refit_wrss(fit, ratios)
    wrss = _wrss(fit.basis, fit.avar, fit.sigma, fit.theta)
    threshold = scaled_chi2_quantile(simulated, GOF_QUANTILE / 100)
    return {
        "wrss": wrss,
        "threshold": threshold,
        "median": float(np.median(simulated)),
        "p_value": scaled_chi2_sf(simulated, wrss),
        "consistent": bool(wrss <= threshold),
        "n_points": int(fit.tau.size),
    }


def _scaled_chi2(samples: np.ndarray) -> tuple[float, float] | None:
    """Scale g and degrees of freedom h of g·χ²_h with the samples' mean and variance; None when they
    do not vary."""
    mean, var = float(np.mean(samples)), float(np.var(samples, ddof=1))
    if not (mean > 0 and var > 0 and math.isfinite(var)):
        return None
    return var / (2 * mean), 2 * mean**2 / var


def scaled_chi2_quantile(samples: np.ndarray, q: float) -> float:
    """The ``q`` quantile of the scaled chi-squared g·χ²_h fitted to ``samples`` by their mean and
    variance.

    Parameters
    ----------
    samples : numpy.ndarray
        Draws of a non-negative statistic, a weighted sum of squares (at least two).
    q : float
        Probability, 0 < q < 1.

    Returns
    -------
    float
        The quantile, in the samples' unit; their largest value when they do not vary.

    Notes
    -----
    A weighted residual sum of squares of correlated, nearly Gaussian points is a quadratic form, a sum
    of chi-squared variables of one degree of freedom with unequal weights. Its distribution is close to
    g·χ²_h with the same mean g·h and variance 2·g²·h (Satterthwaite 1946; Box 1954). The
    two moments use every draw, where a high empirical percentile of a few dozen draws rests on the
    largest one or two: with 40 draws, on records where the five-term model holds, the 99th percentile of
    this fit flags 1.5 % of good fits, the empirical one 2.6 % (``benchmarks/gof_false_alarm.py``).

    References
    ----------
    F. E. Satterthwaite, "An approximate distribution of estimates of variance components," Biometrics
    Bulletin 2 (1946), 110-114.
    G. E. P. Box, "Some theorems on quadratic forms applied in the study of analysis of variance
    problems, I," Ann. Math. Statist. 25 (1954), 290-302.
    """
    from allanflow.stats.confidence import chi2_quantile

    fitted = _scaled_chi2(samples)
    if fitted is None:
        return float(np.max(samples))
    scale, dof = fitted
    return float(scale * chi2_quantile(q, dof))


def scaled_chi2_sf(samples: np.ndarray, value: float) -> float:
    """P(X ≥ ``value``) for X the scaled chi-squared of :func:`scaled_chi2_quantile` fitted to
    ``samples`` (when they do not vary: 1 at or below their value, else 0)."""
    from allanflow.stats.confidence import chi2_sf

    fitted = _scaled_chi2(samples)
    if fitted is None:
        return float(value <= np.max(samples))
    scale, dof = fitted
    return chi2_sf(value / scale, dof)


def residual_run(fit: PointFit) -> tuple[int, int]:
    """Index range [lo, hi] of the worst run of same-signed residuals beyond RUN_SIGMAS around the worst point."""
    r = (fit.avar - fit.model) / fit.sigma
    j = int(np.argmax(np.abs(r)))
    sign = np.sign(r[j])
    lo = hi = j
    while lo > 0 and np.sign(r[lo - 1]) == sign and abs(r[lo - 1]) > RUN_SIGMAS:
        lo -= 1
    while hi < r.size - 1 and np.sign(r[hi + 1]) == sign and abs(r[hi + 1]) > RUN_SIGMAS:
        hi += 1
    if lo > 0 and np.all(np.abs(r[:lo]) > 1.0):  # all before it is off too: a hump from the start
        lo = 0
    return lo, hi


def filter_exclusion(rows: pl.DataFrame, filter_tau_s: float) -> tuple[np.ndarray, list[dict]]:
    """Mask of the rows at or above FILTER_TAU_FACTOR time constants of the output's low-pass filter,
    and the excluded range (none when too few points would remain)."""
    tau = rows["tau_s"].to_numpy()
    keep = np.ones(tau.size, dtype=bool)
    if not (filter_tau_s and np.isfinite(filter_tau_s) and filter_tau_s > 0):
        return keep, []
    below = tau < FILTER_TAU_FACTOR * filter_tau_s
    if not below.any() or np.count_nonzero(~below) < MIN_FIT_POINTS:
        return keep, []
    reason = (
        f"{FILTER_REASON_START} {FILTER_TAU_FACTOR:g} time constants ({filter_tau_s:.3g} s) of the output's low-pass "
        "filter, where white noise does not fall as τ^-1/2"
    )
    return ~below, [{"tau_lo_s": float(tau[below][0]), "tau_hi_s": float(tau[below][-1]), "reason": reason}]


def fit_range(rows: pl.DataFrame, per_point: float) -> tuple[np.ndarray, list[dict]]:
    """Mask of the rows the model describes and the excluded tau ranges with their reasons.

    Humps are removed one by one, each found by refitting: the run of same-signed residuals (beyond
    RUN_SIGMAS) whose curve lies furthest from the model in relative terms, left out only where it lies
    at least HUMP_MIN_DEVIATION from it (a filter's roll-off, a periodic disturbance). A smaller misfit
    (quantization steps, points whose tiny spread no smooth model meets) stays in the fit and widens its
    intervals instead. ``per_point``: the weighted residual sum of squares per point at which the search
    stops (SEARCH_WRSS_PER_POINT)."""
    tau = rows["tau_s"].to_numpy()
    keep = np.ones(tau.size, dtype=bool)
    reasons: dict[int, str] = {}
    for _ in range(MAX_EXCLUSIONS):
        kept = np.flatnonzero(keep)
        fit = point_fit(rows[kept])
        if _wrss(fit.basis, fit.avar, fit.sigma, fit.theta) / kept.size <= per_point:
            break
        run = hump_run(fit)
        if run is None:
            break
        lo, hi, deviation = run
        drop = kept[: hi + 1] if lo == 0 else kept[lo : hi + 1]
        if kept.size - drop.size < MIN_FIT_POINTS:
            break
        keep[drop] = False
        where = "short-tau hump" if lo == 0 else "hump"
        side = "above" if deviation > 0 else "below"
        reasons[int(drop[0])] = (
            f"{where} the five-term model cannot describe: the curve lies up to "
            f"{abs(deviation):.0%} {side} the model fitted to the rest"
        )
    return keep, _ranges(tau, keep, reasons)


HUMP_MIN_DEVIATION = 0.10  # relative ADEV deviation from the refitted model a left-out hump reaches


def hump_run(fit: PointFit) -> tuple[int, int, float] | None:
    """Index range [lo, hi] and the largest relative ADEV deviation of the run of same-signed residuals
    (beyond RUN_SIGMAS) that lies furthest from the model in relative terms, among the runs that may be
    left out (from the shortest tau on, or at most MAX_BUMP_RATIO wide); None where none reaches
    HUMP_MIN_DEVIATION."""
    r = (fit.avar - fit.model) / fit.sigma
    deviation = np.sqrt(fit.avar / np.where(fit.model > 0, fit.model, np.inf)) - 1.0
    beyond = np.abs(r) > RUN_SIGMAS
    best = None
    start = 0
    for i in range(1, r.size + 1):
        if i < r.size and beyond[i] == beyond[start] and np.sign(r[i]) == np.sign(r[start]):
            continue
        lo, hi = start, i - 1
        start = i
        if not beyond[lo] or (lo > 0 and fit.tau[hi] > MAX_BUMP_RATIO * fit.tau[lo]):
            continue
        j = lo + int(np.argmax(np.abs(deviation[lo : hi + 1])))
        if abs(deviation[j]) >= HUMP_MIN_DEVIATION and (best is None or abs(deviation[j]) > abs(best[2])):
            best = (lo, hi, float(deviation[j]))
    return best


def _ranges(tau: np.ndarray, keep: np.ndarray, reasons: dict[int, str]) -> list[dict]:
    """The excluded runs of ``keep`` as tau ranges, each with the reason of the hump it starts with."""
    edges = np.diff(np.concatenate(([0], (~keep).astype(np.int8), [0])))
    out = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        inside = [reasons[i] for i in range(a, b) if i in reasons]
        out.append({"tau_lo_s": float(tau[a]), "tau_hi_s": float(tau[b - 1]), "reason": "; ".join(inside)})
    return out


def _merged(excluded: list[dict]) -> list[dict]:
    """A filter's range and the short-tau range just above it, as one range with both reasons."""
    out: list[dict] = []
    for e in sorted(excluded, key=lambda e: e["tau_lo_s"]):
        if out and out[-1]["reason"].startswith(FILTER_REASON_START) and e["reason"].startswith("short-tau"):
            out[-1] = {
                **out[-1],
                "tau_hi_s": max(out[-1]["tau_hi_s"], e["tau_hi_s"]),
                "reason": out[-1]["reason"] + "; above it, a " + e["reason"],
            }
        else:
            out.append(e)
    return out


def white_region(tau: np.ndarray, adev: np.ndarray) -> tuple[float, float] | None:
    """The widest tau range (at least half a decade) where the curve falls as τ^-1/2 (local slope within
    ±0.15), or None."""
    if tau.size < 3:
        return None
    slope = np.diff(np.log(adev)) / np.diff(np.log(tau))
    white = np.abs(slope + 0.5) < 0.15
    best, start = None, None
    for i, w in enumerate([*white, False]):
        if w and start is None:
            start = i
        elif not w and start is not None:
            if tau[i] / tau[start] >= math.sqrt(10) and (best is None or tau[i] / tau[start] > best[1] / best[0]):
                best = (float(tau[start]), float(tau[i]))
            start = None
    return best


def checked_fits(rows: dict[str, pl.DataFrame], seed: int, filter_tau_s: dict[str, float]) -> tuple[dict, dict, dict]:
    """Per axis (``rows`` is updated to the kept rows) the fit over the range its model holds, its bootstrap ratios and its fit quality
    (excluded ranges, goodness of fit); see the section comment above."""
    by_kind: dict[str, float] = {}  # one filter per sensor kind: its axes keep one tau set, one bootstrap
    for axis, value in filter_tau_s.items():
        by_kind[kind_of(axis)] = max(by_kind.get(kind_of(axis), 0.0), value or 0.0)
    quality: dict[str, dict] = {}
    for axis, r in list(rows.items()):
        keep, excluded = filter_exclusion(r, by_kind.get(kind_of(axis), 0.0))
        rows[axis] = r.filter(pl.Series(keep)) if excluded else r
        quality[axis] = {"excluded": excluded}
    fits = {axis: point_fit(r) for axis, r in rows.items()}
    ratios = _grouped_ratios(fits, seed)
    redo: dict[str, pl.DataFrame] = {}
    for axis, r in rows.items():
        gof = quality[axis]["gof"] = goodness_of_fit(fits[axis], ratios[axis])
        if gof["consistent"]:
            continue
        keep, excluded = fit_range(r, SEARCH_WRSS_PER_POINT)
        if excluded:
            redo[axis] = r.filter(pl.Series(keep))
            quality[axis]["excluded"] = _merged(quality[axis]["excluded"] + excluded)
    if redo:
        refits = {axis: point_fit(r) for axis, r in redo.items()}
        fits |= refits
        ratios |= _grouped_ratios(refits, seed)
        for axis in redo:
            quality[axis]["gof"] = goodness_of_fit(fits[axis], ratios[axis])
    for axis, q in quality.items():
        q["tau_min_s"], q["tau_max_s"] = float(fits[axis].tau[0]), float(fits[axis].tau[-1])
        q["consistent"] = q["gof"]["consistent"]
    return fits, ratios, quality


def _grouped_ratios(fits: dict[str, PointFit], seed: int) -> dict[str, np.ndarray]:
    ratios: dict[str, np.ndarray] = {}
    for group in _same_shape(fits):
        ratios |= dict(zip(group, bootstrap_ratios([fits[a] for a in group], N_BOOT, seed)))
    return ratios


def honest_terms(fit: PointFit, ratios: np.ndarray, quality: dict, rows: pl.DataFrame) -> dict[str, dict]:
    """Per term value and interval, held to the whole measured curve.

    Parameters
    ----------
    fit : PointFit
        The fit over the kept range.
    ratios : numpy.ndarray
        Its bootstrap draws (see :func:`bootstrap_ratios`).
    quality : dict
        Its fit quality (goodness of fit; a misfit's warning and range are added).
    rows : polars.DataFrame
        Every row of the axis, left-out taus included.

    Returns
    -------
    dict
        Per term value, lo, hi (SI) and identifiable.

    Notes
    -----
    A fit that does not describe its kept range within the points' spread gets intervals widened by its
    misfit (the sigmas scaled by sqrt(WRSS / median simulated WRSS), the Birge ratio) and keeps its
    values; what the curve contradicts, :func:`held_to_curve` then turns into bounds.
    """
    gof = quality["gof"]
    if gof["consistent"]:
        return held_to_curve(profile_intervals(fit, ratios), rows, quality)
    scale = math.sqrt(max(gof["wrss"] / max(gof["median"], 1e-300), 1.0))
    widened = dataclasses.replace(fit, sigma=fit.sigma * scale)
    terms = profile_intervals(widened, ratios)
    lo, hi = residual_run(fit)
    quality["misfit_tau_s"] = [float(fit.tau[lo]), float(fit.tau[hi])]
    quality["warning"] = (
        f"the five-term model does not follow the curve within its points' spread (weighted residuals "
        f"{gof['wrss']:.3g} against a {GOF_QUANTILE:g}th percentile of {gof['threshold']:.3g}), worst at "
        f"τ = {fit.tau[lo]:.3g}-{fit.tau[hi]:.3g} s: the intervals are widened {scale:.3g}-fold"
    )
    return held_to_curve(terms, rows, quality)


def curve_interval(rows: pl.DataFrame, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """tau (s) and the curve's two-sided ``confidence`` interval of ADEV at each row (chi-squared with the
    row's EDF, NIST SP 1065 sec. 5.3, eq. 56)."""
    from allanflow.stats.confidence import chi2_quantile

    edf = _edf_of(rows)
    adev = rows["adev"].to_numpy()
    tail = (1 - confidence) / 2
    lo = adev * np.sqrt(edf / chi2_quantile(1 - tail, edf))
    hi = adev * np.sqrt(edf / chi2_quantile(tail, edf))
    return rows["tau_s"].to_numpy(), lo, hi


LEFT_OUT_FACTOR = 2.0


def curve_ceiling(rows: pl.DataFrame, quality: dict) -> tuple[np.ndarray, np.ndarray]:
    """tau (s) and the most the measured curve allows the model's ADEV at each row (SI), at CONFIDENCE
    over all the rows together.

    The rows are judged together (a model is contradicted when it rises above the curve at any one tau),
    so each row's interval is at 1 - (1 - CONFIDENCE) / rows (Bonferroni): per-row 95 % limits would let
    a true model rise above one of a curve's thirty-odd noisy points far more often than one time in
    twenty (pure white noise did, on a third of its axes).

    Over the fitted range, the curve's upper bound at that level (:func:`curve_interval`); over a range left
    out for a hump, LEFT_OUT_FACTOR times it (a hump or roll-off lowers the curve below the model by its
    stated share); over a range left out for a low-pass filter, no limit (the filter lowers the curve
    below any white-noise asymptote, without bound as tau -> 0).
    """
    tau, _, curve_hi = curve_interval(rows, 1 - (1 - CONFIDENCE) / max(rows.height, 1))
    fitted = (tau >= quality["tau_min_s"] * (1 - 1e-9)) & (tau <= quality["tau_max_s"] * (1 + 1e-9))
    filtered = np.zeros(tau.size, dtype=bool)
    for e in quality["excluded"]:
        inside = (tau >= e["tau_lo_s"]) & (tau <= e["tau_hi_s"])
        fitted &= ~inside
        filtered |= inside & e["reason"].startswith(FILTER_REASON_START)
    return tau, np.where(fitted, curve_hi, np.where(filtered, np.inf, LEFT_OUT_FACTOR * curve_hi))


def curve_limits(tau: np.ndarray, ceiling: np.ndarray) -> np.ndarray:
    """Per term (order of TERMS) the largest coefficient the curve shows for it (SI).

    Parameters
    ----------
    tau : numpy.ndarray
        Averaging times (s).
    ceiling : numpy.ndarray
        The most the curve allows the ADEV at each tau (SI; see :func:`curve_ceiling`).

    Returns
    -------
    numpy.ndarray
        c_j = min over tau of ceiling(tau) / s_j(tau), with s_j(tau) the ADEV of term j at unit
        coefficient: sqrt(3)/tau (Q), 1/sqrt(tau) (N), sqrt(2 ln2/pi) = 0.664 (B), sqrt(tau/3) (K),
        tau/sqrt(2) (R).

    Notes
    -----
    The five terms' Allan variances add and none is negative, so sigma^2(tau) >= c_j^2 s_j(tau)^2 at
    every tau: term j alone never rises above the curve. The largest c_j the curve shows is the one whose
    asymptote touches the curve's upper confidence limit, at the tau where term j would dominate. For the
    flicker floor B that is the lowest point of the curve's upper limit over 0.664 (IEEE Std 952-1997,
    Annex C, eq. C.9: sigma = B sqrt(2 ln2 / pi)); for N, the curve's upper limit times sqrt(tau) at its
    lowest (eq. C.5); for K and R, near the longest tau (eq. C.12, C.14); for Q, near the shortest
    (eq. C.2). A reported upper bound below c_j would claim the term smaller than the curve can tell
    apart from it, on the strength of the model's share given to the other terms there.
    """
    shape = np.sqrt(design(tau))
    return np.min(ceiling[:, None] / shape, axis=0)


def held_to_curve(terms: dict[str, dict], rows: pl.DataFrame, quality: dict) -> dict[str, dict]:
    """Terms no part of the measured curve (``rows``, left-out taus included) contradicts, with upper
    bounds no lower than the curve shows.

    Parameters
    ----------
    terms : dict
        Per term value, lo, hi (SI) and identifiable, from :func:`profile_intervals`.
    rows : polars.DataFrame
        Every row of the axis, left-out taus included.
    quality : dict
        The axis' fit quality (fitted tau range, excluded ranges); notes are added to it.

    Returns
    -------
    dict
        Per term value, lo, hi (SI) and identifiable.

    Notes
    -----
    An identifiable term whose asymptote, even at the lower end of its interval, rises above the most
    the curve allows (:func:`curve_ceiling`) at some tau is not what the curve shows: it becomes an upper
    bound, the most the curve allows that term (:func:`curve_limits`). Every upper bound (a term not
    identifiable) is then at least the term's curve limit (:func:`curve_limits`); an identifiable term
    keeps its profile interval, whose coverage is calibrated, and an N given as
    a bound at least the level of a clear τ^-1/2 region (:func:`white_region`) at the upper end of that
    level's chi-squared interval (NIST SP 1065, sec. 5.3).
    """
    tau, ceiling = curve_ceiling(rows, quality)
    limits = curve_limits(tau, ceiling)
    notes = quality.setdefault("notes", [])
    out = dict(terms)
    for j, term in enumerate(TERMS):
        out[term] = _bound_if_contradicted(out[term], term, tau, ceiling, limits[j], notes)
        if not out[term]["identifiable"]:
            out[term] = {**out[term], "hi": max(out[term]["hi"], float(limits[j]))}
    out["N"] = _white_floor(out["N"], rows, notes)
    if not notes:
        del quality["notes"]
    return out


def _bound_if_contradicted(c: dict, term: str, tau, ceiling, limit: float, notes: list[str]) -> dict:
    """The term as the bound the curve allows where its interval's lower end rises above ``ceiling``."""
    shape = np.sqrt(design(tau)[:, TERMS.index(term)])
    if not (c["identifiable"] and np.any(shape * c["lo"] > ceiling)):
        return c
    at = float(tau[np.argmax(shape * c["lo"] / ceiling)])
    notes.append(
        f"{term}: the fit's value would lie above the measured curve at τ = {at:.3g} s; given as the bound the curve allows"
    )
    return {"value": min(c["value"], limit), "lo": 0.0, "hi": limit, "identifiable": False}


def _white_floor(n: dict, rows: pl.DataFrame, notes: list[str]) -> dict:
    """An N bound raised to the upper confidence limit of a clear τ^-1/2 region's level."""
    tau, _, curve_hi = curve_interval(rows)
    adev = rows["adev"].to_numpy()
    region = white_region(tau, adev)
    if region is None or n["identifiable"]:
        return n
    inside = (tau >= region[0]) & (tau <= region[1])
    level = float(np.median(adev[inside] * np.sqrt(tau[inside])))
    level_hi = float(np.median(curve_hi[inside] * np.sqrt(tau[inside])))
    if n["hi"] >= level_hi:
        return n
    unit = term_units(rows["axis"][0])["N"]
    notes.append(
        f"N: the curve falls as τ^-1/2 over τ = {region[0]:.3g}-{region[1]:.3g} s at {level:.3g} {unit}; the bound is raised to that level's upper confidence limit"
    )
    return {**n, "value": max(n["value"], level), "hi": level_hi}
