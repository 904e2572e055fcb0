"""Numba kernels: the Allan-family sums (the ingest kernel is in _ingest_kernels.py).

The Allan kernels take the phase series ``x`` (seconds of integrated rate, i.e. ``x[k] = tau0 * sum(y[:k])``)
and a vector of averaging factors ``ms``; they return the raw sums of squared differences, one per m.
Scaling by ``tau`` and the term count is done by the caller, so each kernel does one thing.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# Work is split in blocks of this many phase points: small enough that the block's leading stream stays
# in the L2 cache while every averaging factor walks over it, large enough to amortise the loop set-up.
BLOCK_POINTS = 1 << 15


@njit(parallel=True, fastmath=True, cache=True)
def overlapping_diff_sums(x, ms, order):  # pragma: no cover - compiled
    """Sum over every start i of the squared ``order``-th difference of x at lag m (2: Allan, 3: Hadamard).

    Blocked over i and parallel over blocks, all m fused inside a block, so the two cores share the work
    evenly and each block's data is read from cache for every m.
    """
    n = x.size
    n_blocks = (n + BLOCK_POINTS - 1) // BLOCK_POINTS
    partial = np.zeros((n_blocks, ms.size))
    for b in prange(n_blocks):
        lo = b * BLOCK_POINTS
        hi = min(n, lo + BLOCK_POINTS)
        for k in range(ms.size):
            m = ms[k]
            end = min(hi, n - order * m)
            s = 0.0
            if order == 2:
                for i in range(lo, end):
                    d = x[i + 2 * m] - 2.0 * x[i + m] + x[i]
                    s += d * d
            else:
                for i in range(lo, end):
                    d = x[i + 3 * m] - 3.0 * x[i + 2 * m] + 3.0 * x[i + m] - x[i]
                    s += d * d
            partial[b, k] = s
    return partial.sum(axis=0)


@njit(cache=True)
def strided_diff_sums(x, ms, order):  # pragma: no cover - compiled
    """Like :func:`overlapping_diff_sums` with starts i = 0, m, 2m, ... (the non-overlapped estimators)."""
    out = np.zeros(ms.size)
    n = x.size
    for k in range(ms.size):
        m = ms[k]
        s = 0.0
        for i in range(0, n - order * m, m):
            if order == 2:
                d = x[i + 2 * m] - 2.0 * x[i + m] + x[i]
            else:
                d = x[i + 3 * m] - 3.0 * x[i + 2 * m] + 3.0 * x[i + m] - x[i]
            s += d * d
        out[k] = s
    return out


MODIFIED_CHUNKS = 8  # fixed, so the summation order (and so the result) never depends on the thread count


@njit(parallel=True, cache=True)
def modified_sums(x, ms):  # pragma: no cover - compiled
    """Sum over j of (sum_{i=j}^{j+m-1} second difference of x at lag m)^2, for MVAR.

    The inner window sum is updated incrementally (add the new difference, drop the old one) instead of
    differencing a double cumulative sum, which would lose digits on long records. Each m is split in
    MODIFIED_CHUNKS ranges of j that run in parallel, each starting its own window.
    """
    n = x.size
    partial = np.zeros((ms.size, MODIFIED_CHUNKS))
    for job in prange(ms.size * MODIFIED_CHUNKS):
        k = job // MODIFIED_CHUNKS
        c = job % MODIFIED_CHUNKS
        m = ms[k]
        n_terms = n - 3 * m + 1
        if n_terms < 1:
            continue
        per = (n_terms + MODIFIED_CHUNKS - 1) // MODIFIED_CHUNKS
        j0 = c * per
        j1 = min(n_terms, j0 + per)
        if j0 >= j1:
            continue
        w = 0.0
        for i in range(j0, j0 + m):
            w += x[i + 2 * m] - 2.0 * x[i + m] + x[i]
        s = w * w
        for j in range(j0 + 1, j1):
            i_new = j + m - 1
            i_old = j - 1
            w += (x[i_new + 2 * m] - 2.0 * x[i_new + m] + x[i_new]) - (x[i_old + 2 * m] - 2.0 * x[i_old + m] + x[i_old])
            s += w * w
        partial[k, c] = s
    return partial.sum(axis=1)


@njit(cache=True)
def quadratic_trend(z):  # pragma: no cover - compiled
    """Least-squares c0 + c1 t + c2 t^2 of z over t in [-1, 1] (one pass, no Vandermonde matrix)."""
    n = z.size
    g = np.zeros((3, 3))
    b = np.zeros(3)
    step = 2.0 / (n - 1) if n > 1 else 0.0
    for i in range(n):
        t = -1.0 + i * step
        p0, p1, p2 = 1.0, t, t * t
        g[0, 0] += p0 * p0
        g[0, 1] += p0 * p1
        g[0, 2] += p0 * p2
        g[1, 1] += p1 * p1
        g[1, 2] += p1 * p2
        g[2, 2] += p2 * p2
        b[0] += p0 * z[i]
        b[1] += p1 * z[i]
        b[2] += p2 * z[i]
    g[1, 0], g[2, 0], g[2, 1] = g[0, 1], g[0, 2], g[1, 2]
    return np.linalg.solve(g, b)


@njit(cache=True)
def lag1_of_differenced_residual(z, coef, d):  # pragma: no cover - compiled
    """Lag-1 autocorrelation of the d-th difference w of the residual z - quadratic trend, in one pass.

    Sums of w, w^2 and w_i w_(i+1) give the centred sums algebraically; w is already near zero mean
    (the trend is removed), so nothing cancels. The last d+1 residuals sit in a small ring buffer.
    """
    n_z = z.size
    n = n_z - d
    if n < 2:
        return 0.0
    step = 2.0 / (n_z - 1)
    ring = np.zeros(d + 1)
    weights = np.zeros(d + 1)  # binomial weights of the d-th difference, newest residual first
    weights[0] = 1.0
    for k in range(1, d + 1):
        weights[k] = -weights[k - 1] * (d - k + 1) / k
    s1 = 0.0
    s2 = 0.0
    lag = 0.0
    first = 0.0
    prev = 0.0
    for i in range(n_z):
        t = -1.0 + i * step
        ring[i % (d + 1)] = z[i] - (coef[0] + coef[1] * t + coef[2] * t * t)
        if i < d:
            continue
        w = 0.0
        for k in range(d + 1):
            w += weights[k] * ring[(i - k) % (d + 1)]
        if i == d:
            first = w
        else:
            lag += prev * w
        s1 += w
        s2 += w * w
        prev = w
    mu = s1 / n
    den = s2 - n * mu * mu
    # sum over i < n-1 of (w_i - mu)(w_i+1 - mu) = lag - mu (2 s1 - first - last) + (n - 1) mu^2
    num = lag - mu * (2.0 * s1 - first - prev) + (n - 1) * mu * mu
    return num / den if den > 0 else 0.0


@njit(parallel=True, cache=True)
def _partial_sums(y, shift):  # pragma: no cover - compiled
    """Sum of y - shift over each fixed block of BLOCK_POINTS samples."""
    n = y.size
    n_blocks = (n + BLOCK_POINTS - 1) // BLOCK_POINTS
    out = np.zeros(n_blocks)
    for b in prange(n_blocks):
        s = 0.0
        for i in range(b * BLOCK_POINTS, min(n, (b + 1) * BLOCK_POINTS)):
            s += y[i] - shift
        out[b] = s
    return out


@njit(parallel=True, cache=True)
def integrate_mean_free(y, tau0, mean, block_sums):  # pragma: no cover - compiled
    """x[0] = 0, x[k] = tau0 * sum(y[:k] - mean), float64; blocks integrate in parallel from offsets
    given by ``block_sums`` (sums of y - mean over the same fixed blocks, so the offsets carry no
    gravity-sized cancellation and the result never depends on the thread count)."""
    n = y.size
    n_blocks = block_sums.size
    offsets = np.zeros(n_blocks)
    acc = 0.0
    for b in range(n_blocks):
        offsets[b] = acc
        acc += block_sums[b]
    x = np.empty(n + 1)
    x[0] = 0.0
    for b in prange(n_blocks):
        run = offsets[b]
        for i in range(b * BLOCK_POINTS, min(n, (b + 1) * BLOCK_POINTS)):
            run += y[i] - mean
            x[i + 1] = run * tau0
    return x


def mean_free_phase(y, tau0):
    """The mean-free phase of rate data y (see integrate_mean_free), in two parallel passes."""
    mean = float(np.sum(_partial_sums(y, 0.0))) / y.size
    return integrate_mean_free(y, tau0, mean, _partial_sums(y, mean))
