"""Robust statistics every stage shares: the median, the median absolute deviation and the weighted
median, in plain numpy.

Scale convention: :func:`mad` is the raw MAD, ``median(|x - median(x)|)``, in the unit of ``x``.
:func:`mad_sigma` is the MAD scaled by :data:`NORMAL_MAD_SCALE` (1 / Φ⁻¹(3/4) ≈ 1.4826), which makes it
a consistent estimator of the standard deviation of normally distributed data (Rousseeuw & Croux 1993,
section 1); the checks' thresholds in "robust sigmas" use that one.

A NaN anywhere in the input makes each of these NaN, as :func:`numpy.median` does.

References
----------
.. [1] P. J. Rousseeuw and C. Croux, "Alternatives to the median absolute deviation", Journal of the
   American Statistical Association 88 (424), 1273-1283 (1993).
"""

from __future__ import annotations

import math

import numpy as np

NORMAL_MAD_SCALE = 1.482602218505602  # 1 / Φ⁻¹(3/4): MAD -> standard deviation of normal data


def median(values: np.ndarray, axis: int | None = None) -> float | np.ndarray:
    """The median: the middle order statistic, or the mean of the two middle ones for an even count.

    :func:`numpy.median`, with NaN rather than a warning for no values.

    Parameters
    ----------
    values : array_like
        The data, in any unit (converted to float64).
    axis : int, optional
        The axis along which to take medians; None (default) takes the median of all values.

    Returns
    -------
    float or numpy.ndarray
        The median in the unit of ``values``: a float when ``axis`` is None, else an array with that
        axis removed. NaN where a value is NaN, and for no values.
    """
    x = np.asarray(values, dtype=np.float64)
    if axis is None:
        return float(np.median(x)) if x.size else math.nan
    if x.shape[axis] == 0:
        return np.full(np.delete(x.shape, axis), np.nan)
    return np.median(x, axis=axis)


def mad(values: np.ndarray, centre: float | None = None) -> float:
    """The raw median absolute deviation, ``median(|x - median(x)|)`` (no scale factor).

    Parameters
    ----------
    values : array_like
        The data, in any unit.
    centre : float, optional
        ``median(values)`` when the caller has it already (it is computed otherwise).

    Returns
    -------
    float
        The MAD in the unit of ``values``; NaN when a value is NaN.
    """
    x = np.asarray(values, dtype=np.float64)
    return median(np.abs(x - (median(x) if centre is None else centre)))


def mad_sigma(values: np.ndarray, centre: float | None = None) -> float:
    """The MAD scaled to a standard deviation: ``NORMAL_MAD_SCALE * mad(values)``.

    Parameters
    ----------
    values : array_like
        The data, in any unit.
    centre : float, optional
        ``median(values)`` when the caller has it already (it is computed otherwise).

    Returns
    -------
    float
        A robust standard deviation in the unit of ``values``: the standard deviation itself for
        normally distributed data ([1]_, section 1), insensitive to up to half the values being outliers.

    References
    ----------
    .. [1] P. J. Rousseeuw and C. Croux, "Alternatives to the median absolute deviation", JASA 88 (424),
       1273-1283 (1993).
    """
    return NORMAL_MAD_SCALE * mad(values, centre)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The lower weighted median: the smallest value whose cumulative weight reaches half the total.

    With integer weights it is the median of the values each repeated ``weight`` times, the lower of
    the two middle ones for an even total (``np.percentile(np.repeat(values, weights), 50,
    method="inverted_cdf")``). Used to pool per-chunk medians weighted by their chunks' counts.

    Parameters
    ----------
    values : array_like
        The values, in any unit (one per chunk, say).
    weights : array_like
        Their non-negative weights (counts), at least one positive.

    Returns
    -------
    float
        The weighted median in the unit of ``values``.

    Raises
    ------
    ValueError
        When there are no values, the lengths differ, or no weight is positive.
    """
    x = np.asarray(values, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if x.shape != w.shape or x.size == 0 or not np.all(w >= 0) or not np.any(w > 0):
        raise ValueError("weighted_median needs as many non-negative weights as values, one of them positive")
    order = np.argsort(x, kind="stable")
    cumulative = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cumulative, cumulative[-1] / 2.0, side="left")])
