"""Fit: the five IEEE 952/1293 noise terms from an Allan deviation curve, with 95 % intervals.

Default method ``ieee``: the Allan *variance* model
    sigma^2(tau) = 3 Q^2/tau^2 + N^2/tau + (2 ln2/pi) B^2 + K^2 tau/3 + R^2 tau^2/2
solved for the non-negative squares (Q^2 .. R^2) by weighted non-negative least squares, each point
weighted by its chi-squared spread (relative standard deviation sqrt(2/EDF) of an AVAR estimate), with
the weights re-evaluated once at the fitted model. Intervals: profile likelihood, calibrated by a
seeded parametric bootstrap that simulates the fitted model over the record (see
:func:`bootstrap_ratios`). A term that never dominates the fitted curve over the measured tau range is
``identifiable: false``: its ``lo`` is 0 and its ``hi`` the upper end of its profile interval, an upper
bound.

Also: ``paper`` (the study's least squares on the deviation, with its own conversion factors) and
``slopes`` (straight lines of the log-log curve); both are reported beside the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import polars as pl

from allanflow.simulate import TERMS

BIAS_FACTOR = 2 * math.log(2) / math.pi  # plateau of flicker noise in the Allan variance
CONFIDENCE = 0.95
N_BOOT = 100  # bootstrap draws per axis; the coverage figures in the README were measured with 100
IRLS_ROUNDS = 4

ACCEL_UNITS = {"Q": "m/s", "N": "m/s^1.5", "B": "m/s^2", "K": "m/s^2.5", "R": "m/s^3"}
GYRO_UNITS = {"Q": "rad", "N": "rad/s^0.5", "B": "rad/s", "K": "rad/s^1.5", "R": "rad/s^2"}


def design(tau: np.ndarray) -> np.ndarray:
    """Columns of the AVAR model for the squared coefficients, in the order of TERMS."""
    return np.column_stack([3.0 / tau**2, 1.0 / tau, np.full_like(tau, BIAS_FACTOR), tau / 3.0, tau**2 / 2.0])


def _weighted_nnls(basis: np.ndarray, avar: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    from scipy.optimize import nnls  # here, so the report (which only draws the model) does not pay for it

    a = basis / sigma[:, None]
    b = avar / sigma
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    theta, _ = nnls(a / scale, b, maxiter=50 * a.shape[1])
    return theta / scale


def fit_avar(tau: np.ndarray, avar: np.ndarray, edf: np.ndarray) -> np.ndarray:
    """Non-negative squared coefficients (Q^2, N^2, B^2, K^2, R^2) of the AVAR model."""
    basis = design(tau)
    rel = np.sqrt(2.0 / edf)
    theta = _weighted_nnls(basis, avar, avar * rel)
    for _ in range(IRLS_ROUNDS):  # weights from the model, not the noisy data, which would pull low
        model = basis @ theta
        if not np.all(model > 0):
            break
        theta = _weighted_nnls(basis, avar, model * rel)
    return theta


def dominant_terms(tau: np.ndarray, theta: np.ndarray) -> set[str]:
    """Terms whose contribution is the largest of the five at one measured tau at least."""
    parts = design(tau) * theta
    winners = np.argmax(parts, axis=1)
    return {TERMS[i] for i in np.unique(winners) if theta[i] > 0}


def _edf_of(table: pl.DataFrame) -> np.ndarray:
    """EDF per row; falls back to the term count where no EDF could be identified."""
    edf = table["edf"].to_numpy().astype(float)
    fallback = table["n_terms"].to_numpy().astype(float)
    return np.where(np.isfinite(edf) & (edf > 0), edf, np.maximum(fallback, 1.0))


MAX_SIM_POINTS = 1 << 15
MIN_PIECE_POINTS = 1 << 12


def record_shape(table: pl.DataFrame) -> tuple[float, int]:
    """Sampling rate (Hz) and sample count of the record behind an overlapping-ADEV table."""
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

    @property
    def basis(self) -> np.ndarray:
        return design(self.tau)

    @property
    def model(self) -> np.ndarray:
        return self.basis @ self.theta


def point_fit(table: pl.DataFrame) -> PointFit:
    """The weighted non-negative fit of one axis' rows of allan.parquet (sorted by tau)."""
    tau = table["tau_s"].to_numpy()
    avar = table["adev"].to_numpy() ** 2
    edf = _edf_of(table)
    theta = fit_avar(tau, avar, edf)
    model = design(tau) @ theta
    sigma = np.where(model > 0, model, avar) * np.sqrt(2.0 / edf)
    rate_hz, n_samples = record_shape(table)
    return PointFit(tau, avar, edf, theta, sigma, rate_hz, n_samples)


def bootstrap_ratios(fits: list[PointFit], n_boot: int, seed: int) -> list[np.ndarray]:
    """Per fit, ``n_boot`` seeded draws of AVAR / model at its taus, shape (n_boot, n_tau), correlated
    across tau as real estimates are. The fits must share taus and record shape (the axes of a session).

    Each draw simulates the fitted model over the full record length; a record longer than
    MAX_SIM_POINTS samples is simulated at a rate k times lower, which has the statistics of the real
    record averaged over k samples (true of all five terms). Taus shorter than that coarse step come from
    a full-rate piece of 64 k samples or more, which has their correlation; its fluctuations shrink by
    sqrt(piece / record), as an estimate's spread does with length. Taus longer than the record can
    show keep independent chi-squared draws.

    One simulation serves every fit: each term is simulated once at unit coefficient and the fit's
    series is the sum of those scaled by its coefficients, which has exactly the distribution of a
    record simulated for that fit alone (the terms are independent and the phase is linear in them).
    """
    first = fits[0]
    tau, rate_hz, n_samples = first.tau, first.rate_hz, first.n_samples
    k = max(1, math.ceil(n_samples / MAX_SIM_POINTS))
    sim_rate, n_sim = rate_hz / k, n_samples // k
    m_sim = np.round(tau * sim_rate).astype(np.int64)
    usable = (m_sim >= 1) & (m_sim <= (n_sim - 1) // 2) & (n_sim >= 8)
    short = (m_sim < 1) & usable.any() & (k > 1)
    piece = min(MAX_SIM_POINTS, max(MIN_PIECE_POINTS, 64 * k))
    sim_seed, chi_seed = np.random.SeedSequence(seed).spawn(2)
    sim_rng = np.random.default_rng(sim_seed)
    # every fit draws from its own copy of one stream, and all five terms are always simulated: a fit's
    # intervals depend on its data and the seed only, never on the other axes fitted beside it
    chi_rngs = [np.random.default_rng(chi_seed) for _ in fits]
    out = [np.empty((n_boot, tau.size)) for _ in fits]
    for b in range(n_boot):
        record = _unit_phases(sim_rate, n_sim, sim_rng) if usable.any() else None
        short_record = _unit_phases(rate_hz, piece, sim_rng) if short.any() else None
        for f, chi_rng, ratios in zip(fits, chi_rngs, out):
            ratios[b] = chi_rng.chisquare(f.edf) / f.edf
            if record is None or not np.any(f.theta > 0):
                continue
            coefficients = np.sqrt(f.theta)
            ratios[b, usable] = _avar_over_model(coefficients @ record, tau[usable], f.theta, sim_rate)
            if short_record is not None:
                ratio = _avar_over_model(coefficients @ short_record, tau[short], f.theta, rate_hz)
                ratios[b, short] = 1.0 + (ratio - 1.0) * math.sqrt(piece / n_samples)
    return out


def _unit_phases(rate_hz: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Mean-free phases (5, n + 1) of one simulated record of each term at unit coefficient."""
    from allanflow.allan import rate_to_phase
    from allanflow.simulate import term_series

    return np.stack([rate_to_phase(term_series(term, 1.0, n, rate_hz, rng), 1.0 / rate_hz) for term in TERMS])


def _avar_over_model(x: np.ndarray, tau: np.ndarray, theta: np.ndarray, rate_hz: float) -> np.ndarray:
    """Overlapping AVAR of phase x over the model at each tau, both at tau rounded to whole samples."""
    from allanflow import _kernels

    m_all = np.maximum(np.round(tau * rate_hz).astype(np.int64), 1)
    ms = np.unique(m_all)
    tau_m = ms / rate_hz
    avar = _kernels.overlapping_diff_sums(x, ms, 2) / (x.size - 2 * ms) / (2.0 * tau_m**2)
    return (avar / (design(tau_m) @ theta))[np.searchsorted(ms, m_all)]


def _wrss(basis: np.ndarray, avar: np.ndarray, sigma: np.ndarray, theta: np.ndarray) -> float:
    return float(np.sum(((basis @ theta - avar) / sigma) ** 2))


def _profile_theta(basis, avar, sigma, j: int, value: float) -> np.ndarray:
    """Best non-negative fit with term j held at ``value`` (the other terms refitted)."""
    others = [i for i in range(basis.shape[1]) if i != j]
    rest = _weighted_nnls(basis[:, others], avar - basis[:, j] * value, sigma)
    theta = np.empty(basis.shape[1])
    theta[others] = rest
    theta[j] = value
    return theta


def profile_excess(basis, avar, sigma, j: int, value: float, best: float) -> float:
    """Increase of the weighted residual sum of squares when term j is held at ``value``."""
    return _wrss(basis, avar, sigma, _profile_theta(basis, avar, sigma, j, value)) - best


def _profile_bound(basis, avar, sigma, j, theta_hat, best, threshold, upward: bool) -> float:
    """The squared coefficient where the profile excess reaches ``threshold`` (bisection in log)."""
    start = theta_hat[j]
    scale = max(start, 1e-6 * float(np.max(avar) / np.max(basis[:, j])))
    if not upward:
        if start == 0 or profile_excess(basis, avar, sigma, j, 0.0, best) <= threshold:
            return 0.0
        lo, hi = 0.0, start
    else:
        hi = scale * 2
        for _ in range(60):
            if profile_excess(basis, avar, sigma, j, hi, best) > threshold:
                break
            hi *= 2
        lo = start
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        inside = profile_excess(basis, avar, sigma, j, mid, best) <= threshold
        if inside == upward:
            lo = mid
        else:
            hi = mid
    return lo if upward else hi


def fit_ieee(table: pl.DataFrame, seed: int = 0, n_boot: int = N_BOOT) -> dict[str, dict]:
    """Default method on one axis' rows of allan.parquet; returns per term value, lo, hi, identifiable."""
    fit = point_fit(table)
    return profile_intervals(fit, bootstrap_ratios([fit], n_boot, seed)[0])


def profile_intervals(fit: PointFit, ratios: np.ndarray) -> dict[str, dict]:
    """Per term: value, 95 % interval and whether the curve shows it, from the bootstrap ``ratios``.

    The intervals are profile-likelihood intervals calibrated by the parametric bootstrap: for each
    term the 95th percentile of the profile excess at the simulated truth (each draw is the fitted model
    times one row of ``ratios``, see :func:`bootstrap_ratios`) sets the threshold that the real data's
    profile must stay under. Profiling refits the other four terms, so a trade-off between terms widens
    the interval as it should.
    """
    basis, theta, sigma, model = fit.basis, fit.theta, fit.sigma, fit.model
    excess = np.empty((len(ratios), len(TERMS)))
    for b, ratio in enumerate(ratios):
        draw = model * ratio
        best = _wrss(basis, draw, sigma, _weighted_nnls(basis, draw, sigma))
        excess[b] = [profile_excess(basis, draw, sigma, j, theta[j], best) for j in range(len(TERMS))]
    thresholds = np.percentile(excess, 100 * CONFIDENCE, axis=0)
    best = _wrss(basis, fit.avar, sigma, theta)
    dominant = dominant_terms(fit.tau, theta)
    out = {}
    for j, term in enumerate(TERMS):
        identifiable = term in dominant
        lo = _profile_bound(basis, fit.avar, sigma, j, theta, best, thresholds[j], upward=False)
        hi = _profile_bound(basis, fit.avar, sigma, j, theta, best, thresholds[j], upward=True)
        value = math.sqrt(theta[j])
        out[term] = {
            "value": value,
            "lo": math.sqrt(lo) if identifiable else 0.0,
            "hi": max(math.sqrt(hi), value),
            "identifiable": identifiable,
        }
    return out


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


def fit_slopes(table: pl.DataFrame) -> dict[str, float | None]:
    """Straight-line method of the MathWorks example "Inertial Sensor Noise Analysis Using Allan Variance".

    For a term of log-log slope s, the point of the curve where the local slope (of consecutive
    points, d log10 sigma / d log10 tau, taken at the segment's first point) is closest to s fixes a
    line sigma = c tau^s through it; the term is read off that line: N at tau = 1 s (s = -1/2),
    K at tau = 3 s (s = +1/2), Q at tau = sqrt(3) s (s = -1), R at tau = sqrt(2) s (s = +1), and
    B = sigma / sqrt(2 ln2 / pi) on the flat line (s = 0). None where the curve has fewer than two points.
    """
    tau = table["tau_s"].to_numpy()
    dev = table["adev"].to_numpy()
    if tau.size < 2:
        return dict.fromkeys(TERMS)
    log_tau, log_dev = np.log10(tau), np.log10(dev)
    local_slope = np.diff(log_dev) / np.diff(log_tau)

    def on_line(slope: float, at_tau: float) -> float:
        i = int(np.argmin(np.abs(local_slope - slope)))
        intercept = log_dev[i] - slope * log_tau[i]
        return float(10 ** (slope * math.log10(at_tau) + intercept))

    return {
        "Q": on_line(-1.0, math.sqrt(3.0)),
        "N": on_line(-0.5, 1.0),
        "B": on_line(0.0, 1.0) / math.sqrt(BIAS_FACTOR),
        "K": on_line(0.5, 3.0),
        "R": on_line(1.0, math.sqrt(2.0)),
    }


def model_adev(tau: np.ndarray, coefficients: dict[str, float]) -> np.ndarray:
    """The Allan deviation of the IEEE model for given coefficients (SI)."""
    theta = np.array([coefficients[t] ** 2 for t in TERMS])
    return np.sqrt(design(np.asarray(tau, dtype=float)) @ theta)


def term_adev(tau: np.ndarray, term: str, value: float) -> np.ndarray:
    """One term's asymptote sigma_term(tau)."""
    theta = np.zeros(len(TERMS))
    theta[TERMS.index(term)] = value**2
    return np.sqrt(design(np.asarray(tau, dtype=float)) @ theta)


def term_units(axis: str) -> dict[str, str]:
    return ACCEL_UNITS if axis.startswith("a") else GYRO_UNITS


def fit_session(table: pl.DataFrame, seed: int = 0) -> dict:
    """All axes of one session: ``{"axes": {axis: {term: {...}}}, "methods": {...}}`` in SI units.

    Axes measured over the same taus share one bootstrap simulation (see :func:`bootstrap_ratios`).
    """
    rows = {a: table.filter(pl.col("axis") == a).sort("tau_s") for a in table["axis"].unique(maintain_order=True)}
    fits = {axis: point_fit(r) for axis, r in rows.items()}
    ratios: dict[str, np.ndarray] = {}
    for group in _same_shape(fits):
        ratios |= dict(zip(group, bootstrap_ratios([fits[a] for a in group], N_BOOT, seed)))
    axes: dict[str, dict] = {}
    methods: dict[str, dict] = {"slopes": {}, "paper": {}}
    for axis, axis_rows in rows.items():
        units = term_units(axis)
        fitted = profile_intervals(fits[axis], ratios[axis])
        axes[axis] = {term: {**fitted[term], "unit": units[term]} for term in TERMS}
        methods["slopes"][axis] = fit_slopes(axis_rows)
        methods["paper"][axis] = fit_paper(axis_rows)
    return {"axes": axes, "methods": methods}


def _same_shape(fits: dict[str, PointFit]) -> list[list[str]]:
    """The axes grouped by taus and record shape, in order of first appearance."""
    groups: dict[tuple, list[str]] = {}
    for axis, f in fits.items():
        groups.setdefault((f.tau.tobytes(), f.rate_hz, f.n_samples), []).append(axis)
    return list(groups.values())


def run(allan_path: str, settings: dict, noise_out: str) -> dict:
    """The fit stage: allan.parquet -> noise.json (the estimator files come from it, see exports.py)."""
    import numba

    from allanflow.io import read_table, write_json

    numba.set_num_threads(1)  # the bootstrap's records are short: threads would only contend with other jobs
    table, meta = read_table(allan_path)
    if meta.get("status") != "ok" or table.height == 0:
        return write_failed(settings, meta.get("reason") or "no Allan deviation to fit", noise_out)
    noise = {"session": settings["session"], "sensor": settings["sensor_id"], "confidence": CONFIDENCE,
             "method": "ieee", "status": "ok", "axes": {}}  # fmt: skip
    noise |= fit_session(table, seed=int(settings.get("fit", {}).get("seed", 0)))
    write_json(noise_out, noise)
    return noise


def write_failed(settings: dict, reason: str, noise_out: str) -> dict:
    """noise.json of a failed session, saying why."""
    from allanflow.io import write_json

    noise = {"session": settings["session"], "sensor": settings["sensor_id"], "confidence": CONFIDENCE,
             "method": "ieee", "status": "fail", "reason": reason, "axes": {}}  # fmt: skip
    write_json(noise_out, noise)
    return noise
