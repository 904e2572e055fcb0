"""Temperature inside the analysed stretch: its span and steepest ramp against thresholds, and each axis'
bias temperature coefficient from block means.

The coefficient is the least-squares slope of the axis' block means against the block mean
temperature. Block means still carry the slow noise of the bias (bias instability, random walk), which
is correlated from block to block, so the 95 % interval widens the ordinary one by the residuals' lag-1
autocorrelation rho (effective block count n (1 - rho) / (1 + rho)).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from allanflow.domain import kind_of
from allanflow.stats.robust import median

LIMITS = ("temp_span_warn_c", "temp_span_fail_c", "temp_ramp_warn_c_per_h")  # qc keys (defaults: the schema)
MIN_BLOCKS = 10
TARGET_BLOCKS = 200
MIN_BLOCK_S = 10.0
RAMP_WINDOW_SHARE = 0.1  # the ramp is the steepest slope over a tenth of the stretch (at least 10 min)
MIN_SPAN_C = 0.2  # block means spanning less than this say nothing about a coefficient
JACKKNIFE_GROUPS = 10
UNITS = {"accel": "m/s^2/degC", "gyro": "rad/s/degC"}


def blocks(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre times (s) and means of about TARGET_BLOCKS equal blocks (at least MIN_BLOCK_S each)."""
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    per_block = max(1, int(round(max(MIN_BLOCK_S, duration / TARGET_BLOCKS) * (t.size - 1) / max(duration, 1e-12))))
    n = y.size // per_block
    shape = (n, per_block)
    return t[: n * per_block].reshape(shape).mean(axis=1), y[: n * per_block].reshape(shape).mean(axis=1)


def steepest_ramp(centres: np.ndarray, temp_means: np.ndarray) -> float:
    """Largest |slope| (degC/h) of a straight line through the block temperatures of any window of a
    tenth of the stretch (at least 10 min)."""
    if centres.size < 3:
        return 0.0
    span = float(centres[-1] - centres[0])
    width = max(600.0, RAMP_WINDOW_SHARE * span)
    step = median(np.diff(centres))
    k = max(3, int(round(width / step)))
    if k >= centres.size:
        return abs(float(np.polyfit(centres, temp_means, 1)[0])) * 3600.0
    slopes = [np.polyfit(centres[i : i + k], temp_means[i : i + k], 1)[0] for i in range(0, centres.size - k + 1)]
    return float(np.max(np.abs(slopes))) * 3600.0


def summary(t: np.ndarray, temp: np.ndarray) -> dict:
    """Span, drift and steepest ramp of the temperature over the analysed stretch."""
    centres, means = blocks(t, temp)
    return {
        "min_c": float(np.min(temp)),
        "max_c": float(np.max(temp)),
        "span_c": float(np.max(means) - np.min(means)) if means.size else 0.0,
        "ramp_c_per_h": steepest_ramp(centres, means),
        "settled_c": float(np.mean(means[-max(1, means.size // 10) :])) if means.size else float(np.mean(temp)),
    }


def temperature_check(info: dict, qc: dict, check) -> dict:
    """Warn or fail by the span and the steepest ramp inside the analysed stretch (thresholds in the
    resolved ``qc`` section)."""
    limits = {k: float(qc[k]) for k in LIMITS}
    span, ramp = info["span_c"], info["ramp_c_per_h"]
    status = "pass"
    if span > limits["temp_span_warn_c"] or ramp > limits["temp_ramp_warn_c_per_h"]:
        status = "warn"
    if span > limits["temp_span_fail_c"]:
        status = "fail"
    detail = (
        f"analysed stretch: {info['min_c']:.2f} to {info['max_c']:.2f} degC, block means span {span:.2f} degC "
        f"(warn > {limits['temp_span_warn_c']:g}, fail > {limits['temp_span_fail_c']:g}), steepest ramp "
        f"{ramp:.2f} degC/h (warn > {limits['temp_ramp_warn_c_per_h']:g})"
    )
    if status != "pass":
        measured = {"span": (span, "temp_span_warn_c"), "ramp": (ramp, "temp_ramp_warn_c_per_h")}
        over = [what for what, (value, key) in measured.items() if value > limits[key]]
        detail += f": the {' and the '.join(over)} past {'its' if len(over) == 1 else 'their'} limit; the bias "
        detail += "follows temperature (see the coefficients), and the Allan curve holds that drift"
    return check("temperature", status, span, detail)


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    xc = x - x.mean()
    return float(np.dot(xc, y - y.mean()) / np.dot(xc, xc))


def bias_coefficient(temp_means: np.ndarray, axis_means: np.ndarray, confidence: float = 0.95) -> dict | None:
    """Slope of the axis' block means against temperature with its interval (see module docstring):
    the wider of the ordinary interval widened by the residuals' lag-1 autocorrelation and a delete-one
    jackknife over JACKKNIFE_GROUPS contiguous groups of blocks (which also holds the slow, long-range
    correlated wander of flicker noise)."""
    n = temp_means.size
    if n < MIN_BLOCKS or float(np.ptp(temp_means)) < MIN_SPAN_C:
        return None
    slope = _slope(temp_means, axis_means)
    x = temp_means - temp_means.mean()
    resid = axis_means - axis_means.mean() - slope * x
    power = float(np.dot(resid, resid))
    rho = min(max(float(np.dot(resid[1:], resid[:-1]) / power) if power > 0 else 0.0, 0.0), 0.99)
    n_eff = max(3.0, n * (1 - rho) / (1 + rho))
    se_ols = math.sqrt(power / (n - 2) / float(np.dot(x, x))) * math.sqrt(n / n_eff)
    groups = np.array_split(np.arange(n), JACKKNIFE_GROUPS)
    partial = []
    for g in groups:
        mask = np.ones(n, dtype=bool)
        mask[g] = False
        if np.ptp(temp_means[mask]) > 0:
            partial.append(_slope(temp_means[mask], axis_means[mask]))
    k = len(partial)
    se_jack = (
        math.sqrt((k - 1) / k * float(np.sum((np.asarray(partial) - np.mean(partial)) ** 2))) if k > 2 else math.inf
    )
    quantile = 0.5 + confidence / 2
    half = max(float(special.stdtrit(n_eff - 2, quantile)) * se_ols, float(special.stdtrit(k - 1, quantile)) * se_jack)
    return {"value": slope, "lo": slope - half, "hi": slope + half, "n_blocks": int(n), "lag1": rho}


def coefficients(t: np.ndarray, temp: np.ndarray, columns: dict) -> tuple[dict[str, dict], dict[str, list]]:
    """Per axis (``columns``: axis -> function returning its kept values) the bias coefficient with its
    unit, and the block means behind them (temp_c and each axis, for the bias-against-temperature plot)."""
    _, temp_means = blocks(t, temp)
    out, block_means = {}, {"temp_c": temp_means.tolist()}
    for axis, column in columns.items():
        _, means = blocks(t, column())
        means = means[: temp_means.size]
        block_means[axis] = means.tolist()
        c = bias_coefficient(temp_means, means)
        if c is not None:
            out[axis] = {**c, "unit": UNITS[kind_of(axis)]}
    return out, block_means


def remove_term(chunk, coefs: dict[str, dict], reference_c: float):
    """The chunk with each axis' fitted temperature term, slope * (temp - reference), subtracted."""
    import polars as pl

    return chunk.with_columns(
        (pl.col(axis) - c["value"] * (pl.col("temp_c") - reference_c)).alias(axis) for axis, c in coefs.items()
    )
