"""Spectral cross-check of white noise: the Welch PSD's white-noise level of one axis, as the IEEE N.

For white rate noise of Allan coefficient N (AVAR = N^2 / tau) the two-sided PSD is N^2 and the
one-sided PSD, which :func:`scipy.signal.welch` returns, 2 N^2 (IEEE Std 952-1997 Annex C, eq. C.4;
NIST SP 1065 sec. 7), so N = sqrt(PSD_one_sided / 2), in the axis' SI unit per sqrt(Hz) (m/s^1.5 for an
accelerometer, rad/s^0.5 for a gyro): a datasheet's noise density.
"""

from __future__ import annotations

import math

import numpy as np

SEGMENT_POINTS = 4096  # Welch segment length at most (41 s at 100 Hz: a resolution far below the plateau)
MIN_SEGMENTS = 8  # averaged segments at least, for an interval worth giving
BAND_DECADES = 0.5  # the plateau: the flattest band this wide in log frequency
MIN_BIN_FACTOR = 10  # the band starts at this many frequency resolutions at least (the window's leakage)
CONFIDENCE = 0.95


def white_level(y: np.ndarray, rate_hz: float) -> dict:
    """The white-noise level N of rate samples ``y`` from their Welch PSD, with its interval.

    Parameters
    ----------
    y : numpy.ndarray
        Rate samples (SI: m/s^2 or rad/s), evenly spaced.
    rate_hz : float
        Sampling rate (Hz).

    Returns
    -------
    dict
        ``N``, ``lo``, ``hi`` (SI per sqrt(Hz); None without a level), ``segments`` (Welch segments
        averaged), ``band_hz`` ([f_lo, f_hi] of the plateau or None) and ``reason`` (None, or one line
        saying why there is no level).

    Notes
    -----
    Hann-windowed segments of at most SEGMENT_POINTS samples, half overlapping
    (:func:`scipy.signal.welch`, one-sided density, the mean removed; :func:`welch_in_chunks`). The plateau is the band of
    BAND_DECADES decades whose halves' median PSDs differ least; its level is the band's median PSD,
    corrected for the median of chi-squared with 2K degrees of freedom (K segments), and its interval
    that of one bin, chi-squared with 2K degrees of freedom (Welch 1967; Percival & Walden 1993,
    sec. 6.17), which the averaging over the band's bins only narrows.
    """
    from allanflow.stats.confidence import chi2_quantile

    y = np.asarray(y, dtype=float)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        return _none(0, f"rate {rate_hz!r} Hz is not a positive number")
    nperseg = min(SEGMENT_POINTS, 2 ** int(math.log2(max(y.size // (MIN_SEGMENTS // 2 + 1), 1))))
    segments = (y.size - nperseg // 2) // (nperseg // 2) if nperseg >= 2 else 0
    if nperseg < 64 or segments < MIN_SEGMENTS:
        too_few = f"{y.size} samples, too few for {MIN_SEGMENTS} Welch segments of 64 samples or more"
        return _none(max(segments, 0), f"record too short for a spectrum: {too_few}")
    f, psd = welch_in_chunks(y, rate_hz, nperseg)
    band = _plateau(f, psd, MIN_BIN_FACTOR * rate_hz / nperseg)
    if band is None:
        return _none(segments, "no flat band of half a decade in the spectrum")
    dof = 2 * segments
    level = float(np.median(psd[band])) / float(chi2_quantile(0.5, dof)) * dof
    tail = (1 - CONFIDENCE) / 2
    lo, hi = level * dof / float(chi2_quantile(1 - tail, dof)), level * dof / float(chi2_quantile(tail, dof))
    return {
        "N": math.sqrt(level / 2),
        "lo": math.sqrt(lo / 2),
        "hi": math.sqrt(hi / 2),
        "segments": int(segments),
        "band_hz": [float(f[band][0]), float(f[band][-1])],
        "reason": None,
    }


CHUNK_SEGMENTS = 1024  # Welch segments transformed at a time: about 100 MB of work arrays at 4096 points


def welch_in_chunks(y: np.ndarray, rate_hz: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scipy.signal.welch` of ``y`` (Hann, half-overlapping segments, the record's mean removed,
    one-sided density) computed CHUNK_SEGMENTS segments at a time.

    Parameters
    ----------
    y : numpy.ndarray
        Rate samples (SI: m/s^2 or rad/s), evenly spaced.
    rate_hz : float
        Sampling rate (Hz).
    nperseg : int
        Samples per segment.

    Returns
    -------
    f, psd : numpy.ndarray
        Frequencies (Hz) and the one-sided PSD ((unit of y)^2 / Hz) there.

    Notes
    -----
    Each chunk starts where the previous one's last segment did not reach, so every segment of the whole
    record's Welch average is in exactly one chunk, and the segment-weighted mean of the chunks' PSDs is
    that average: a day at 1 kHz then needs a few hundred MB, not the record's size several times over.
    The record's mean is removed (from each chunk as it is taken) rather than each segment's (Welch's
    ``detrend="constant"``, a third of its time): a constant in a segment reaches only bins 0 and 1 of
    the periodic Hann window's transform, below the plateau's lowest bin (MIN_BIN_FACTOR), so the two
    give the same PSD there.

    References
    ----------
    Welch, P. D. (1967), IEEE Trans. Audio Electroacoust. 15(2), 70-73.
    """
    from scipy import signal

    mean = float(np.mean(y))
    step = nperseg // 2
    total = (y.size - step) // step
    psd_sum, f = 0.0, None
    for first in range(0, total, CHUNK_SEGMENTS):
        count = min(CHUNK_SEGMENTS, total - first)
        piece = y[first * step : (first + count + 1) * step] - mean
        f, psd = signal.welch(piece, fs=rate_hz, window="hann", nperseg=nperseg, noverlap=step, detrend=False)
        psd_sum = psd_sum + psd * count
    return f, psd_sum / total


def _plateau(f: np.ndarray, psd: np.ndarray, f_min: float) -> np.ndarray | None:
    """Indices of the flattest BAND_DECADES-wide band above ``f_min`` (Hz), or None."""
    usable = np.flatnonzero((f >= f_min) & (psd > 0))
    if usable.size < 8:
        return None
    log_f = np.log10(f[usable])
    best, flatness = None, np.inf
    for start in np.arange(log_f[0], log_f[-1] - BAND_DECADES + 1e-12, BAND_DECADES / 10):
        inside = usable[(log_f >= start) & (log_f <= start + BAND_DECADES)]
        if inside.size < 8:
            continue
        half = inside.size // 2
        ratio = abs(math.log10(np.median(psd[inside[half:]]) / np.median(psd[inside[:half]])))
        if ratio < flatness:
            best, flatness = inside, ratio
    return best


def _none(segments: int, reason: str) -> dict:
    return {"N": None, "lo": None, "hi": None, "segments": int(segments), "band_hz": None, "reason": reason}


def cross_check(spectral: dict, adev_n: dict, filter_tau_s: float | None) -> dict:
    """The spectral level beside the Allan N: whether they agree within their intervals, and if not the
    likely reason (the output's filter, aliasing, a short record).

    Parameters
    ----------
    spectral : dict
        :func:`white_level`'s result.
    adev_n : dict
        The fit's N (``value``, ``lo``, ``hi`` SI, ``identifiable``).
    filter_tau_s : float or None
        The time constant (s) of a low-pass filter the checks found on the axis.

    Returns
    -------
    dict
        The noise.json ``spectral`` entry: N, lo, hi, segments, agrees (None without a level), reason.
    """
    out = {k: spectral[k] for k in ("N", "lo", "hi", "segments", "reason")} | {"agrees": None}
    if spectral["N"] is None:
        return out
    low = adev_n["lo"] if adev_n["identifiable"] else 0.0
    agrees = spectral["lo"] <= adev_n["hi"] and spectral["hi"] >= low
    out["agrees"] = bool(agrees)
    if agrees:
        return out
    higher = spectral["N"] > adev_n["value"]
    if filter_tau_s:
        why = f"filtering: the output's low-pass filter (time constant {filter_tau_s:.3g} s) shapes the spectrum"
    elif spectral["segments"] < 4 * MIN_SEGMENTS:
        why = f"a short record: {spectral['segments']} Welch segments"
    elif higher:
        why = "aliasing or quantization: noise folded into the spectrum's flat band lifts it above the Allan N"
    else:
        why = "filtering: the spectrum's flat band lies where the output is attenuated, below the Allan N"
    side = "above" if higher else "below"
    out["reason"] = (
        f"the spectral N {spectral['N']:.3g} lies {side} the Allan N {adev_n['value']:.3g} beyond both intervals; "
        f"likely {why}"
    )
    return out
