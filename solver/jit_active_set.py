"""Compiled twin of :mod:`solver.active_set`: the inactive set in preallocated arrays.

State (one tuple, see :func:`new_inactive`): ``A (cap, n)``, ``b``, ``level``, ``src``,
``idx``, ``side``, ``scale`` (first ``m`` rows valid), ``slot (n, 2)``, the row holding
the bound of (variable, side), and every row's nonzero columns ``cols``, ``count`` (see
:func:`solver.jit_subspace.sparsity`: found once when the row joins, not again at every
level that projects it). Functions return the new row count ``m``.
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .jit_subspace import SPARSE_FRACTION, row_sparsity

SRC_BOUND = 2


@njit
def new_inactive(n, capacity):
    cap = max(capacity, 1)
    return (np.empty((cap, n)), np.zeros(cap), np.zeros(cap, np.int64), np.zeros(cap, np.int64),
            np.zeros(cap, np.int64), np.zeros(cap, np.int64), np.zeros(cap),
            np.full((n, 2), -1, np.int64),
            np.empty((cap, max(int(SPARSE_FRACTION * n), 1)), np.int64),
            np.zeros(cap, np.int64))


@njit
def _index_bounds(st, m):
    A, b, level, src, idx, side, scale, slot, cols, count = st
    slot[:, :] = -1
    for i in range(m):
        if src[i] == SRC_BOUND:
            slot[idx[i], (1 - side[i]) // 2] = i


@njit
def remove(st, m, mask):
    """Drop rows ``i < m`` with ``mask[i]``; returns the new ``m``."""
    A, b, level, src, idx, side, scale, slot, cols, count = st
    j = 0
    for i in range(m):
        if not mask[i]:
            if j != i:
                A[j] = A[i]; b[j] = b[i]; level[j] = level[i]; src[j] = src[i]
                idx[j] = idx[i]; side[j] = side[i]; scale[j] = scale[i]
                cols[j] = cols[i]; count[j] = count[i]
            j += 1
    _index_bounds(st, j)
    return j


@njit
def add(st, m, lev, G, g, gsrc, gidx, gside, norms, sel):
    """Add rows ``sel`` of ``G`` (satisfied rows of level ``lev``); bounds merge."""
    A, b, level, src, idx, side, scale, slot, cols, count = st
    start = m
    limit = int(SPARSE_FRACTION * A.shape[1])   # entries of a row kept as sparse
    for t in range(sel.size):
        i = sel[t]
        if not norms[i] > 0.0:
            continue
        if gsrc[i] == SRC_BOUND:
            s = slot[gidx[i], (1 - gside[i]) // 2]
            if s >= 0 and s < start:   # an older bound on the same variable and side
                if g[i] > b[s]:
                    b[s] = g[i]
                    level[s] = lev
                continue
        for j in range(A.shape[1]):
            A[m, j] = G[i, j] / norms[i]
        count[m] = row_sparsity(A[m], limit, cols[m])
        b[m] = g[i] / norms[i]
        level[m] = lev; src[m] = gsrc[i]; idx[m] = gidx[i]; side[m] = gside[i]
        scale[m] = norms[i]
        if gsrc[i] == SRC_BOUND:
            slot[gidx[i], (1 - gside[i]) // 2] = m
        m += 1
    return m
