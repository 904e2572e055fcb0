"""Spectral cross-check of N: planted white noise read back at its Allan N, short records refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
from allanflow.stats.simulate import NoiseTerms, noise_series
from allanflow.stats.spectrum import cross_check, white_level

WHITE_RTOL = 0.03  # 350 segments of 4096 points: the level's own 95 % half-width is about 5 %


@pytest.mark.parametrize(("n_value", "rate"), [(3.9e-3, 100.0), (8.7e-5, 200.0)])
def test_planted_white_noise_gives_its_allan_n(n_value, rate):
    y = noise_series(int(2 * 3600 * rate), rate, NoiseTerms(N=n_value), np.random.default_rng(5))
    level = white_level(y, rate)
    assert level["N"] == pytest.approx(n_value, rel=WHITE_RTOL)
    assert level["lo"] <= n_value <= level["hi"] and level["segments"] >= 350 and level["reason"] is None


def test_white_level_found_beside_flicker_and_random_walk():
    terms = NoiseTerms(N=3.9e-3, B=3.9e-4, K=2e-5)  # the low-frequency rise must not lift the plateau
    y = noise_series(720_000, 100.0, terms, np.random.default_rng(6))
    assert white_level(y, 100.0)["N"] == pytest.approx(terms.N, rel=WHITE_RTOL)


def test_a_record_too_short_gives_a_reason_and_no_level():
    level = white_level(np.random.default_rng(1).standard_normal(300), 100.0)
    assert level["N"] is None and level["lo"] is None and level["hi"] is None
    assert level["reason"].startswith("record too short for a spectrum: 300 samples") and "\n" not in level["reason"]


def test_disagreement_names_its_likely_cause():
    spectral = {"N": 2e-3, "lo": 1.9e-3, "hi": 2.1e-3, "segments": 300, "reason": None}
    adev = {"value": 3e-3, "lo": 2.9e-3, "hi": 3.1e-3, "identifiable": True}
    filtered = cross_check(spectral, adev, 0.03)
    assert filtered["agrees"] is False and "filtering" in filtered["reason"] and "0.03 s" in filtered["reason"]
    assert cross_check(spectral, {**adev, "value": 2e-3, "lo": 1.95e-3}, None) == {**spectral, "agrees": True}
    empty = cross_check({"N": None, "lo": None, "hi": None, "segments": 3, "reason": "too short"}, adev, None)
    assert empty["agrees"] is None and empty["reason"] == "too short"


def test_welch_in_chunks_is_scipys_welch_of_the_whole_record(monkeypatch):
    from allanflow.stats import spectrum
    from scipy import signal

    monkeypatch.setattr(spectrum, "CHUNK_SEGMENTS", 7)  # many chunks, the last one short
    y = np.random.default_rng(5).normal(size=100_000) + 3.0
    y += np.linspace(0.0, 5.0, y.size)  # a drift: each segment's mean differs
    f, psd = spectrum.welch_in_chunks(y, 50.0, 512)
    # scipy's default removes each segment's own mean: a constant reaches only bins 0 and 1 of the
    # periodic Hann window's transform, so from bin 2 on (the plateau starts at MIN_BIN_FACTOR) they agree
    f_ref, psd_ref = signal.welch(y, fs=50.0, window="hann", nperseg=512, noverlap=256)
    assert np.array_equal(f, f_ref) and np.allclose(psd[2:], psd_ref[2:], rtol=1e-9)
    assert spectrum.MIN_BIN_FACTOR >= 2


@pytest.mark.parametrize("dof", [2, 16, 700, 20_000])
@pytest.mark.parametrize("q", [0.025, 0.5, 0.975])
def test_the_spectral_levels_chi2_quantile_is_scipy_stats(q, dof):
    from allanflow.stats.confidence import chi2_quantile
    from scipy import stats

    assert float(chi2_quantile(q, dof)) == pytest.approx(stats.chi2.ppf(q, dof), rel=1e-12)
