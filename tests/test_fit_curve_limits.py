"""Upper ends held to the curve: no term's reported upper end lies below the most the measured curve
shows for that term, and bounds of terms the curve hides still cover planted truths."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest
from allanflow.stats.allan import allan_deviation
from allanflow.stats.fit import curve_interval, curve_limits, fit_session
from allanflow.stats.simulate import TERMS, NoiseTerms, noise_series

B_FLOOR = 0.664  # IEEE Std 952-1997 Annex C: sigma = B sqrt(2 ln2 / pi) on the flicker floor, as printed


def session_table(truth: NoiseTerms, hours: float, rate: float, seed: int) -> pl.DataFrame:
    y = noise_series(int(hours * 3600 * rate), rate, truth, np.random.default_rng(seed))
    table = allan_deviation(y, rate, taus=10).rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"})
    return table.with_columns(pl.lit("gx").alias("axis"))


def test_curve_limits_are_each_asymptote_touching_the_curve():
    tau = np.array([0.1, 1.0, 10.0, 100.0])
    ceiling = np.array([0.02, 0.004, 0.003, 0.005])
    q, n, b, k, r = curve_limits(tau, ceiling)
    assert q == pytest.approx(0.02 * 0.1 / math.sqrt(3))  # sigma_Q = sqrt(3) Q / tau, lowest at tau = 0.1
    assert n == pytest.approx(0.004)  # sigma_N = N / sqrt(tau): 0.02 * sqrt(0.1) = 0.0063, 0.004 at 1 s
    assert b == pytest.approx(0.003 / B_FLOOR, rel=1e-3)  # the curve's lowest point over 0.664
    assert k == pytest.approx(0.005 / math.sqrt(100 / 3))  # sigma_K = K sqrt(tau / 3)
    assert r == pytest.approx(0.005 * math.sqrt(2) / 100)  # sigma_R = R tau / sqrt(2)


def test_every_upper_bound_is_at_least_what_the_curve_shows():
    """A 2 h white-noise record with a flicker floor under it: each term reported as an upper bound (not
    identifiable) is at least its asymptote's touching value on the curve's 95 % upper limit, worked out
    here; an identifiable term keeps the interval its profile gives (its coverage is calibrated by
    benchmarks/coverage_study.py, and widening it to the curve's limit would overstate its uncertainty)."""
    table = session_table(NoiseTerms(N=3e-3, B=2e-4), hours=2, rate=10.0, seed=4)
    noise = fit_session(table, seed=1)
    assert noise["fit_quality"]["gx"]["excluded"] == []
    tau, _, curve_hi = curve_interval(table.sort("tau_s"))
    shapes = {
        "Q": math.sqrt(3) / tau,
        "N": 1 / np.sqrt(tau),
        "B": np.full(tau.size, B_FLOOR),
        "K": np.sqrt(tau / 3),
        "R": tau / math.sqrt(2),
    }
    bounds = [term for term in shapes if not noise["axes"]["gx"][term]["identifiable"]]
    assert set(bounds) >= {"Q", "R"}  # absent from the record: bounds
    for term in bounds:
        shown = float(np.min(curve_hi / shapes[term]))
        assert noise["axes"]["gx"][term]["hi"] >= shown * (1 - 2e-3), (term, noise["axes"]["gx"][term], shown)
    n = noise["axes"]["gx"]["N"]
    assert n["identifiable"] and n["lo"] < 3e-3 < n["hi"] < float(np.min(curve_hi * np.sqrt(tau)))


@pytest.mark.slow
def test_bounds_of_terms_the_curve_hides_cover_planted_truths():
    """20 seeded 2 h records at 10 Hz with B planted under the white-noise and random-walk lines (it mostly
    does not dominate) and Q and R absent: every term's truth lies under its reported upper end (a bound,
    or an interval's hi) in at least 18 of 20 (at a true 95 %, fewer has probability 8 %; the seeds make
    the count fixed), and B is a bound in most."""
    truth = NoiseTerms(N=3e-3, B=1e-4, K=2e-5)
    hits, b_bounds = dict.fromkeys(TERMS, 0), 0
    for trial in range(20):
        c = fit_session(session_table(truth, hours=2, rate=10.0, seed=500 + trial), seed=trial)["axes"]["gx"]
        b_bounds += not c["B"]["identifiable"]
        for term in TERMS:
            hits[term] += getattr(truth, term) <= c[term]["hi"]
    assert all(h >= 18 for h in hits.values()) and b_bounds >= 10, (hits, b_bounds)


@pytest.mark.parametrize(("axis", "unit"), [("gx", "rad/s^0.5"), ("ax", "m/s^1.5")])
def test_a_bound_raised_to_the_white_region_says_its_level_in_the_axis_unit(axis, unit):
    from allanflow.stats.fit import _white_floor

    rows = session_table(NoiseTerms(N=3e-3), hours=2, rate=10.0, seed=4).with_columns(pl.lit(axis).alias("axis"))
    notes: list[str] = []
    raised = _white_floor({"value": 0.0, "lo": 0.0, "hi": 1e-6, "identifiable": False}, rows.sort("tau_s"), notes)
    assert raised["hi"] > 3e-3 > 1e-6
    assert len(notes) == 1 and f" {unit}; the bound is raised" in notes[0], notes
