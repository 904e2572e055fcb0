"""The fit with Theo1 rows beyond the last OADEV tau: each term expected at its own Theo1 / AVAR ratio."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from allanflow.stats.allan import allan_deviation
from allanflow.stats.fit import design, fit_session, rate_ramp_theo1_ratio, theo1_design
from allanflow.stats.simulate import NoiseTerms, noise_series


def test_rate_ramp_ratio_matches_theo1_of_a_ramp():
    """A deterministic ramp y = R t has AVAR R^2 tau^2 / 2 (IEEE 952 eq. C.14): its Theo1 (the package's
    eq. (30), checked against Stable32) times the ratio gives it back, tending to 81/22."""
    rate, ramp = 1.0, 1e-3
    y = ramp * np.arange(2000) / rate
    table = allan_deviation(y, rate, taus=[10, 100, 500, 1998], kind="theo1")
    tau, theo1 = table["tau_s"].to_numpy(), table["dev"].to_numpy() ** 2
    ratios = np.array([rate_ramp_theo1_ratio(int(m)) for m in table["m"]])
    assert np.allclose(theo1 * ratios, ramp**2 * tau**2 / 2, rtol=1e-9)
    assert rate_ramp_theo1_ratio(10**6) == pytest.approx(81 / 22, rel=1e-5)


def test_theo1_rows_expect_each_term_at_its_ratio():
    """Random-walk rate (K): the mean Theo1 of 60 seeded 2 h records at the factors beyond OADEV's reach
    is the theo1_design expectation within 10 % (Howe & Tasset's fits, against a Monte-Carlo mean whose own
    spread is about 5 %)."""
    rate, n = 1 / 0.257, 28016
    ms = [10000, 15848, 25118]
    means = np.zeros(len(ms))
    for seed in range(60):
        y = noise_series(n, rate, NoiseTerms(K=1.0), np.random.default_rng(seed))
        table = allan_deviation(y, rate, taus=ms, kind="theo1")
        means += table["dev"].to_numpy() ** 2 / 60
    tau, m = table["tau_s"].to_numpy(), table["m"].to_numpy()
    expected = theo1_design(tau, m)[:, 3]
    assert np.allclose(means, expected, rtol=0.10), means / expected
    assert np.all(expected < design(tau)[:, 3] / 2)  # Theo1 reads random-walk rate at about 1/2.7 of AVAR


def test_fit_with_theo1_rows_reaches_the_record_end_and_keeps_same_bytes():
    rate = 1 / 0.257
    y = noise_series(28016, rate, NoiseTerms(N=2.4e-3, K=2.3e-5), np.random.default_rng(3))
    table = allan_deviation(y, rate, taus=10).rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"})
    last = float(table["tau_s"].max())
    ms = [10700, 13612, 17314, 22024]
    theo1 = allan_deviation(y, rate, taus=ms, kind="theo1").rename({"dev": "adev"}).with_columns(axis=pl.lit("ax"))
    session = table.with_columns(axis=pl.lit("ax"))
    first, again = (fit_session(session, seed=1, theo1=theo1) for _ in range(2))
    assert first == again
    assert first["fit_quality"]["ax"]["tau_max_s"] == pytest.approx(0.75 * ms[-1] / rate)
    assert 0.75 * ms[0] / rate > last
    k = first["axes"]["ax"]["K"]
    # two hours at 3.9 Hz: K's interval reaches zero, so K is an upper bound, and it holds the planted K
    assert not k["identifiable"] and k["lo"] == 0.0 and 2.3e-5 <= k["hi"] < 4 * 2.3e-5
