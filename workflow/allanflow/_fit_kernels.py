"""Numba kernels of the fit's batched non-negative least squares (:func:`allanflow.fit._nnls_weighted_batch`).

Each does, element by element, the arithmetic of the numpy expression named in its docstring, in the same
order and without fastmath (every quotient, product, sum and square root rounds as numpy's does), so it
gives the same bits; what it saves is numpy's per-call and broadcasting overhead on these small arrays,
which took half the fit's time. The matrix products and the linear solves stay with numpy: BLAS and
LAPACK sum in orders of their own. tests/test_fit.py holds every kernel to its numpy expression.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def scaled_problems(basis, b, sigma):  # pragma: no cover - compiled
    """Per problem k (a row of ``b`` and ``sigma``, (B, n)) the weighted basis a = basis / sigma (B, n, p)
    scaled by its column norms, the weighted data w = b / sigma and the norms (B, p), 0 taken as 1:
    ``a = basis[None] / sigma[:, :, None]``, ``scale = np.linalg.norm(a, axis=1)`` (a sum over the points
    in their order, as numpy reduces a middle axis), ``scale[scale == 0] = 1``, ``a / scale[:, None, :]``,
    for a C-contiguous basis of two columns or more (numpy lays ``a`` out after the basis, and a single
    column's norms it sums pairwise)."""
    n_problems, n = sigma.shape
    p = basis.shape[1]
    a = np.empty((n_problems, n, p))
    w = np.empty((n_problems, n))
    scale = np.empty((n_problems, p))
    for k in range(n_problems):
        for i in range(n):
            w[k, i] = b[k, i] / sigma[k, i]
            for c in range(p):
                a[k, i, c] = basis[i, c] / sigma[k, i]
        for c in range(p):
            s = 0.0  # + the first square: exact (squares are >= +0)
            for i in range(n):
                s += a[k, i, c] * a[k, i, c]
            s = np.sqrt(s)
            scale[k, c] = 1.0 if s == 0 else s
        for i in range(n):
            for c in range(p):
                a[k, i, c] = a[k, i, c] / scale[k, c]
    return a, w, scale


@njit(cache=True)
def face_systems(gram, rhs, index):  # pragma: no cover - compiled
    """The normal equations of each problem on each face of one size (``index``: (faces, size) columns),
    face by face: ``gram[:, index[:, :, None], index[:, None, :]].transpose(1, 0, 2, 3)`` and
    ``rhs[:, index].transpose(1, 0, 2)``, reshaped to (faces * B, size, size) and (faces * B, size, 1)."""
    n_problems = gram.shape[0]
    n_faces, size = index.shape
    g = np.empty((n_faces * n_problems, size, size))
    c = np.empty((n_faces * n_problems, size, 1))
    for f in range(n_faces):
        for k in range(n_problems):
            row = f * n_problems + k
            for i in range(size):
                c[row, i, 0] = rhs[k, index[f, i]]
                for j in range(size):
                    g[row, i, j] = gram[k, index[f, i], index[f, j]]
    return g, c


@njit(cache=True)
def store_faces(c, x, which, index, value, solutions):  # pragma: no cover - compiled
    """For the faces of one size (positions ``which``, columns ``index`` (faces, size)) and their
    minimisers x (faces * B, size) of the systems c (faces * B, size, 1): the objective there into
    ``value`` (all faces, B), ``f = -np.sum(c[:, :, 0] * x, axis=1)`` (a short row: numpy sums it in
    order) with ``f[~np.all(x > 0, axis=1)] = np.inf``, and x into ``solutions`` (all faces, B, p)."""
    n_problems = value.shape[1]
    size = index.shape[1]
    for f in range(index.shape[0]):
        for k in range(n_problems):
            row = f * n_problems + k
            s = 0.0
            inside = True
            for i in range(size):
                s += c[row, i, 0] * x[row, i]
                if not x[row, i] > 0:
                    inside = False
                solutions[which[f], k, index[f, i]] = x[row, i]
            value[which[f], k] = -s if inside else np.inf


@njit(cache=True)
def lowest_faces(value, solutions, scale):  # pragma: no cover - compiled
    """Per problem the solution on the lowest feasible face below 0 (the first of equal ones), 0 where
    none is, divided by the column scale: ``value`` (faces, B) with NaN as +inf, its first argmin over the
    faces, that face's row of ``solutions`` (faces, B, p; 0 off the face) where the minimum is < 0, / scale."""
    n_faces, n_problems = value.shape
    p = scale.shape[1]
    out = np.zeros((n_problems, p))
    for k in range(n_problems):
        first, low = 0, np.inf if np.isnan(value[0, k]) else value[0, k]
        for f in range(1, n_faces):
            v = np.inf if np.isnan(value[f, k]) else value[f, k]
            if v < low:
                first, low = f, v
        if low < 0:
            for c in range(p):
                out[k, c] = solutions[first, k, c]
        for c in range(p):
            out[k, c] = out[k, c] / scale[k, c]
    return out
