"""Compiled twin of :mod:`solver.standard_form`, on packed levels.

Packed input (all levels at once, offsets per level): ``A_eq`` rows with ``eq_off``,
``A_in`` rows with ``in_off``, per-level bound vectors ``x_lb``, ``x_ub`` (``has_x``).
Output: ``E, e, e_src, e_idx, e_off`` and ``G, g, g_src, g_idx, g_side, g_off`` in the
row order of :func:`solver.standard_form.standardize`, and the row norms.
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .jit_nullspace import row_norms

SRC_EQ, SRC_IN, SRC_BOUND = 0, 1, 2


@njit(inline="always")
def _copy_row(dst, p, src, i, sign):
    """``dst[p] = sign * src[i]`` entry by entry (no row views; ``sign`` 1 or -1: exact)."""
    for j in range(src.shape[1]):
        dst[p, j] = sign * src[i, j]


@njit
def standardize_packed(n, A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x):
    L = eq_off.size - 1
    # sizes first
    me_tot = eq_off[L]
    mi_tot = 0
    for k in range(L):
        for i in range(in_off[k], in_off[k + 1]):
            if lb[i] == ub[i]:
                me_tot += 1
            else:
                mi_tot += int(np.isfinite(lb[i])) + int(np.isfinite(ub[i]))
        if has_x[k]:
            for j in range(n):
                if x_lb[k, j] == x_ub[k, j]:
                    me_tot += 1
                else:
                    mi_tot += int(np.isfinite(x_lb[k, j])) + int(np.isfinite(x_ub[k, j]))
    E = np.zeros((me_tot, n)); e = np.empty(me_tot)
    e_src = np.empty(me_tot, np.int64); e_idx = np.empty(me_tot, np.int64)
    G = np.zeros((mi_tot, n)); g = np.empty(mi_tot)
    g_src = np.empty(mi_tot, np.int64); g_idx = np.empty(mi_tot, np.int64)
    g_side = np.empty(mi_tot, np.int64)
    e_off = np.zeros(L + 1, np.int64); g_off = np.zeros(L + 1, np.int64)
    pe = 0
    pg = 0
    for k in range(L):
        for i in range(eq_off[k], eq_off[k + 1]):
            _copy_row(E, pe, A_eq, i, 1.0)
            e[pe] = b_eq[i]; e_src[pe] = SRC_EQ; e_idx[pe] = i - eq_off[k]
            pe += 1
        i0 = in_off[k]
        for i in range(i0, in_off[k + 1]):        # A_in twins
            if lb[i] == ub[i]:
                _copy_row(E, pe, A_in, i, 1.0)
                e[pe] = lb[i]; e_src[pe] = SRC_IN; e_idx[pe] = i - i0
                pe += 1
        if has_x[k]:
            for j in range(n):
                if x_lb[k, j] == x_ub[k, j]:
                    E[pe, j] = 1.0; e[pe] = x_lb[k, j]; e_src[pe] = SRC_BOUND; e_idx[pe] = j
                    pe += 1
        for i in range(i0, in_off[k + 1]):        # A_in lower sides
            if lb[i] != ub[i] and np.isfinite(lb[i]):
                _copy_row(G, pg, A_in, i, 1.0)
                g[pg] = lb[i]; g_src[pg] = SRC_IN; g_idx[pg] = i - i0
                g_side[pg] = 1
                pg += 1
        for i in range(i0, in_off[k + 1]):        # A_in upper sides
            if lb[i] != ub[i] and np.isfinite(ub[i]):
                _copy_row(G, pg, A_in, i, -1.0)
                g[pg] = -ub[i]; g_src[pg] = SRC_IN; g_idx[pg] = i - i0
                g_side[pg] = -1
                pg += 1
        if has_x[k]:
            for j in range(n):
                if x_lb[k, j] != x_ub[k, j] and np.isfinite(x_lb[k, j]):
                    G[pg, j] = 1.0; g[pg] = x_lb[k, j]; g_src[pg] = SRC_BOUND; g_idx[pg] = j
                    g_side[pg] = 1
                    pg += 1
            for j in range(n):
                if x_lb[k, j] != x_ub[k, j] and np.isfinite(x_ub[k, j]):
                    G[pg, j] = -1.0; g[pg] = -x_ub[k, j]; g_src[pg] = SRC_BOUND; g_idx[pg] = j
                    g_side[pg] = -1
                    pg += 1
        e_off[k + 1] = pe
        g_off[k + 1] = pg
    return (E, e, e_src, e_idx, e_off, row_norms(E), G, g, g_src, g_idx, g_side, g_off,
            row_norms(G))
