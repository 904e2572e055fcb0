"""The chi-squared bounds of a deviation (allanflow.stats.confidence), against scipy.stats."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from allanflow.stats.confidence import chi2_bounds, chi2_quantile, chi2_sf
from scipy import stats


@pytest.mark.parametrize("q", [0.025, 0.5, 0.975])
def test_the_chi2_quantile_is_scipys_to_1e_12(q):
    df = np.array([0.5, 1.0, 2.5, 10.0, 123.4, 1e4])
    np.testing.assert_allclose(chi2_quantile(q, df), stats.chi2.ppf(q, df), rtol=1e-12)


@pytest.mark.parametrize("df", [0.5, 1.0, 2.5, 10.0, 123.4, 1e4])
def test_the_chi2_tail_is_scipys_to_1e_12(df):
    for x in stats.chi2.ppf([1e-6, 0.025, 0.5, 0.975, 1 - 1e-9], df):
        assert chi2_sf(x, df) == pytest.approx(stats.chi2.sf(x, df), rel=1e-12)


def test_the_bounds_are_nist_sp1065_eq_45():
    dev, edf = np.array([2.0, 3.0]), np.array([4.0, 40.0])
    lo, hi = chi2_bounds(dev, edf, 0.95)
    np.testing.assert_allclose(lo, dev * np.sqrt(edf / stats.chi2.ppf(0.975, edf)), rtol=1e-12)
    np.testing.assert_allclose(hi, dev * np.sqrt(edf / stats.chi2.ppf(0.025, edf)), rtol=1e-12)


def test_a_vanishing_edf_bounds_nothing_from_above_without_a_numpy_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # 1e-3: the quantile underflows to zero; 0.0101: to a subnormal, whose quotient overflows
        lo, hi = chi2_bounds(np.ones(4), np.array([1e-3, 0.0101, np.nan, 5.0]), 0.95)
    assert hi[0] == hi[1] == np.inf and 0 < lo[0] < np.inf
    assert np.isnan(lo[2]) and np.isnan(hi[2])
    assert lo[3] < 1 < hi[3] < np.inf
