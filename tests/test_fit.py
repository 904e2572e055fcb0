"""Fit: recovery of planted terms, identifiability, the study's method, the slopes method, units."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest
from allanflow.stats.allan import allan_deviation
from allanflow.stats.fit import (
    BIAS_FACTOR,
    fit_ieee,
    fit_paper,
    fit_session,
    fit_slopes,
    model_adev,
    scaled_chi2_quantile,
    scaled_chi2_sf,
)
from allanflow.stats.simulate import TERMS, NoiseTerms, noise_series, term_series
from scipy.stats import chi2

RATE = 100.0


def adev_table(terms: NoiseTerms, hours: float, seed: int, rate: float = RATE) -> pl.DataFrame:
    y = noise_series(int(hours * 3600 * rate), rate, terms, np.random.default_rng(seed))
    return allan_deviation(y, rate, taus=10).rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"})


def test_recovers_white_noise_and_random_walk():
    truth = NoiseTerms(N=3e-3, K=3e-5)
    fitted = fit_ieee(adev_table(truth, 400, seed=1, rate=2.0))  # K dominates 170 s .. 3e5 s
    assert fitted["N"]["value"] == pytest.approx(truth.N, rel=0.10)
    assert fitted["K"]["value"] == pytest.approx(truth.K, rel=0.10)
    assert fitted["N"]["identifiable"] and fitted["K"]["identifiable"]


def test_recovers_quantization_and_bias_instability():
    truth = NoiseTerms(Q=1e-3, N=1e-4, B=1e-4)
    fitted = fit_ieee(adev_table(truth, 4, seed=2))
    assert fitted["Q"]["value"] == pytest.approx(truth.Q, rel=0.25)
    assert fitted["B"]["value"] == pytest.approx(truth.B, rel=0.15)
    assert fitted["B"]["identifiable"]


def test_term_planted_below_what_the_data_show_is_not_identifiable():
    truth = NoiseTerms(N=3e-3, K=1e-9)
    fitted = fit_ieee(adev_table(truth, 2, seed=3))
    assert not fitted["K"]["identifiable"]
    assert fitted["K"]["lo"] == 0.0 and fitted["K"]["hi"] >= fitted["K"]["value"]
    assert not fitted["R"]["identifiable"] and not fitted["Q"]["identifiable"]


def test_axes_fitted_together_get_the_intervals_each_gets_alone():
    """The session's axes share one bootstrap simulation; an axis' result still depends only on its own
    curve and the seed."""
    accel = adev_table(NoiseTerms(N=3e-3, B=2e-4), 2, seed=11).with_columns(pl.lit("ax").alias("axis"))
    gyro = adev_table(NoiseTerms(Q=1e-5, N=8e-5, K=1e-6), 2, seed=12).with_columns(pl.lit("gz").alias("axis"))
    together = fit_session(pl.concat([accel, gyro]), seed=4)["axes"]
    for axis, table in (("ax", accel), ("gz", gyro)):
        alone = fit_session(table, seed=4)["axes"][axis]
        assert together[axis] == alone


def test_unit_term_series_scale_into_the_simulated_record():
    """The bootstrap mixes unit-coefficient series; with the same random numbers that is the record."""
    terms = NoiseTerms(Q=2e-4, N=3.9e-3, B=3.9e-4, K=2e-5, R=1e-6)
    record = noise_series(5000, RATE, terms, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    mixed = sum(getattr(terms, t) * term_series(t, 1.0, 5000, RATE, rng) for t in TERMS)
    assert np.allclose(mixed, record, rtol=1e-12, atol=1e-12 * np.abs(record).max())


def test_paper_method_reproduces_the_study_factors():
    tau = np.geomspace(0.3, 3000, 40)
    coefficients = {"A_-1": 1e-4, "A_-1/2": 2e-3, "A_0": 1e-4, "A_1/2": 1e-6, "A_1": 1e-9}
    powers = [-1.0, -0.5, 0.0, 0.5, 1.0]
    dev = sum(c * tau**p for c, p in zip(coefficients.values(), powers))
    result = fit_paper(pl.DataFrame({"tau_s": tau, "adev": dev}))
    for key, value in coefficients.items():
        assert result["A"][key] == pytest.approx(value, rel=1e-6)
    assert result["study_units"]["N"] == pytest.approx(60 * 2e-3)
    assert result["study_units"]["K"] == pytest.approx(60 * 3600 * 1e-6)
    assert result["study_units"]["R"] == pytest.approx(3600**2 * 1e-9)
    assert result["consistent_si"]["K"] == pytest.approx(math.sqrt(3) * 1e-6)
    assert result["consistent_si"]["R"] == pytest.approx(math.sqrt(2) * 1e-9)


def test_slopes_method_reads_lines_from_the_curve():
    tau = np.geomspace(0.01, 1e4, 80)
    truth = {"Q": 0.0, "N": 2e-3, "B": 0.0, "K": 1e-5, "R": 0.0}
    result = fit_slopes(pl.DataFrame({"tau_s": tau, "adev": model_adev(tau, truth)}))
    assert result["N"] == pytest.approx(truth["N"], rel=0.02)
    assert result["K"] == pytest.approx(truth["K"], rel=0.02)


def mathworks_example(tau: np.ndarray, adev: np.ndarray) -> dict[str, float]:
    """The MathWorks example "Inertial Sensor Noise Analysis Using Allan Variance", line by line:
    logtau = log10(tau); logadev = log10(adev); dlogadev = diff(logadev) ./ diff(logtau);
    [~, i] = min(abs(dlogadev - slope)); b = logadev(i) - slope*logtau(i); then N = 10^(slope*log10(1) + b),
    K = 10^(slope*log10(3) + b), B = 10^(b - log10(scfB)) with scfB = sqrt(2*log(2)/pi)."""
    logtau, logadev = np.log10(tau), np.log10(adev)
    dlogadev = np.diff(logadev) / np.diff(logtau)

    def intercept(slope):
        i = np.argmin(np.abs(dlogadev - slope))
        return logadev[i] - slope * logtau[i]

    scf_b = math.sqrt(2 * math.log(2) / math.pi)
    return {
        "N": 10 ** (-0.5 * math.log10(1) + intercept(-0.5)),
        "K": 10 ** (0.5 * math.log10(3) + intercept(0.5)),
        "B": 10 ** (intercept(0.0) - math.log10(scf_b)),
    }


def test_slopes_follow_the_mathworks_procedure_on_a_simulated_record():
    truth = NoiseTerms(N=2e-3, B=2e-4, K=2e-5)  # white noise, then a flat floor, then a random walk
    table = adev_table(truth, 6, seed=11, rate=10.0)
    ours = fit_slopes(table)
    theirs = mathworks_example(table["tau_s"].to_numpy(), table["adev"].to_numpy())
    for term in ("N", "B", "K"):
        assert ours[term] == pytest.approx(theirs[term], rel=0.01), term
    assert ours["N"] == pytest.approx(truth.N, rel=0.1)  # and the procedure reads the planted white noise
    assert truth.B < ours["B"] < 3 * truth.B  # the flat line sits above B where the other terms add
    assert math.sqrt(BIAS_FACTOR) == pytest.approx(0.664, abs=1e-3)


def test_slopes_ignore_noisy_long_tau_points_below_the_white_noise_line():
    """A single low point at long tau would pull a line touching the curve from below; the local-slope
    rule reads N where the curve runs at -1/2."""
    tau = np.geomspace(0.01, 1e3, 50)
    dev = model_adev(tau, {"Q": 0.0, "N": 1e-3, "B": 0.0, "K": 0.0, "R": 0.0})
    dev[-1] *= 0.3
    result = fit_slopes(pl.DataFrame({"tau_s": tau, "adev": dev}))
    assert result["N"] == pytest.approx(1e-3, rel=1e-6)


def test_recovers_rate_ramp():
    truth = NoiseTerms(N=1e-3, R=1e-7)  # R dominates from about 600 s to the end of 30 h
    fitted = fit_ieee(adev_table(truth, 30, seed=5, rate=1.0))
    assert fitted["R"]["identifiable"]
    assert fitted["R"]["value"] == pytest.approx(truth.R, rel=0.25)


@pytest.mark.slow
def test_interval_coverage_on_a_reduced_count():
    """20 seeded records of white noise plus random walk: the 95 % intervals hold the truth in at least
    17 (the full 100-trial count is benchmarks/coverage_fit.py)."""
    truth = NoiseTerms(N=3e-3, K=3e-5)
    hits = {"N": 0, "K": 0}
    for trial in range(20):
        fitted = fit_ieee(adev_table(truth, 400, seed=100 + trial, rate=2.0), seed=trial, n_boot=100)
        for term in hits:
            hits[term] += fitted[term]["lo"] <= getattr(truth, term) <= fitted[term]["hi"]
    assert hits["N"] >= 17 and hits["K"] >= 17, hits


@pytest.mark.slow
def test_white_noise_alone_gives_n_resolved_and_nothing_else():
    # each axis' curve is judged as a whole: per-point 95 % limits made a true N rise above one noisy point
    # of the curve on a third of white-noise axes, which then showed N only as a bound
    axes = []
    for seed in range(3):
        parts = []
        for k, axis in enumerate(["ax", "ay", "az", "gx", "gy", "gz"]):
            truth = NoiseTerms(N=2e-3 if axis.startswith("a") else 1e-4)
            table = adev_table(truth, 1.0, seed=10 * seed + k)
            parts.append(table.with_columns(pl.lit(axis).alias("axis")))
        axes += fit_session(pl.concat(parts, how="diagonal_relaxed"), seed=0)["axes"].values()
    resolved = [terms["N"]["identifiable"] for terms in axes]
    others = [terms[t]["identifiable"] for terms in axes for t in ("Q", "B", "K", "R")]
    assert sum(resolved) >= len(axes) - 1, resolved
    assert sum(others) <= 1, others


@pytest.mark.parametrize(("scale", "dof"), [(0.5, 3.0), (2.0, 12.0), (1e-3, 40.0)])
def test_the_goodness_of_fit_threshold_is_the_scaled_chi_squared_of_the_draws(scale, dof):
    """On draws of g·χ²_h itself, the moment-matched quantile and tail are scipy's to within the
    sampling error of 20,000 draws (the variance's: about 2 % in h), and each is the other's inverse."""
    draws = scale * np.random.default_rng(7).chisquare(dof, 20_000)
    threshold = scaled_chi2_quantile(draws, 0.99)
    assert threshold == pytest.approx(scale * chi2.ppf(0.99, dof), rel=0.03)
    assert scaled_chi2_sf(draws, threshold) == pytest.approx(0.01, rel=1e-9)
    assert scaled_chi2_sf(draws, scale * chi2.ppf(0.5, dof)) == pytest.approx(0.5, abs=0.02)


def test_draws_that_do_not_vary_give_their_value_as_threshold():
    same = np.full(40, 3.0)
    assert scaled_chi2_quantile(same, 0.99) == 3.0
    assert scaled_chi2_sf(same, 3.0) == 1.0 and scaled_chi2_sf(same, 3.5) == 0.0
