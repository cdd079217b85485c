"""Compiled twin of :mod:`solver.packed`: objectives, trust region and warm-start record
on the packed arrays, one call each (the real-time tick's glue)."""

from __future__ import annotations

import numpy as np

from .jit import njit


@njit
def objectives_packed(A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x, dx,
                      at_zero):
    """Every level's objective at ``dx`` (at ``dx = 0`` when ``at_zero``), see
    :func:`solver.level_model.level_objectives_at`."""
    L = eq_off.size - 1
    n = x_lb.shape[1]
    f = np.zeros(L)
    for k in range(L):
        s = 0.0
        for i in range(eq_off[k], eq_off[k + 1]):
            e = -b_eq[i]
            if not at_zero:
                for j in range(n):
                    e += A_eq[i, j] * dx[j]
            s += e * e
        for i in range(in_off[k], in_off[k + 1]):
            a = 0.0
            if not at_zero:
                for j in range(n):
                    a += A_in[i, j] * dx[j]
            d = max(lb[i] - a, 0.0) + max(a - ub[i], 0.0)
            s += d * d
        if has_x[k]:
            for j in range(n):
                v = 0.0 if at_zero else dx[j]
                d = max(x_lb[k, j] - v, 0.0) + max(v - x_ub[k, j], 0.0)
                s += d * d
        f[k] = s
    return f


@njit
def trust_region_packed(eq_off, in_off, x_lb, x_ub, has_x, half):
    """Level 0 ``|dx_j| <= half_j`` prepended, the first level's bounds that can be met
    within it merged into it (see :func:`solver.sequential.with_trust_region`)."""
    L, n = x_lb.shape
    lo = np.empty((L + 1, n))
    up = np.empty((L + 1, n))
    hx = np.empty(L + 1, np.bool_)
    lo[1:] = x_lb
    up[1:] = x_ub
    hx[1:] = has_x
    hx[0] = True
    for j in range(n):
        lo[0, j] = -half[j]
        up[0, j] = half[j]
    if L > 0 and has_x[0]:
        keep = False
        for j in range(n):
            blo, bup = x_lb[0, j], x_ub[0, j]
            if blo <= up[0, j] and bup >= lo[0, j]:
                lo[0, j] = max(lo[0, j], blo)
                up[0, j] = min(up[0, j], bup)
                lo[1, j] = -np.inf
                up[1, j] = np.inf
            elif np.isfinite(blo) or np.isfinite(bup):
                keep = True
        hx[1] = keep
    e = np.zeros(L + 2, np.int64)
    g = np.zeros(L + 2, np.int64)
    e[1:] = eq_off
    g[1:] = in_off
    return e, g, lo, up, hx


@njit
def warm_record(iout, L):
    """From the compiled call's integer output (see :mod:`solver.jit_nipm`: five integers
    per level, then its five length-prefixed row lists): the warm-start record in the
    call's layout ``(levels, s, so, v, vo)`` (see :func:`solver.core.pack_warm`), the
    Newton iterations of all levels, and how many levels stopped at the cap."""
    p = 2
    last = -1
    n_s = 0
    n_v = 0
    its = 0
    capped = 0
    for k in range(L):
        if iout[p] == 2:
            capped += 1
        its += iout[p + 4]
        p += 5
        for j in range(5):
            c = iout[p]
            if j == 3 and c >= 0:
                last = k
                n_s += c
            if j == 4 and c >= 0:
                n_v += c
            p += 1 + max(c, 0)
    m = last + 1
    s = np.empty(n_s, np.int64)
    v = np.empty(n_v, np.int64)
    so = np.zeros(m + 1, np.int64)
    vo = np.zeros(m + 1, np.int64)
    p = 2
    a = 0
    b = 0
    for k in range(L):
        p += 5
        for j in range(5):
            c = iout[p]
            if k < m:
                if j == 3 and c > 0:
                    s[a:a + c] = iout[p + 1:p + 1 + c]
                    a += c
                if j == 4 and c > 0:
                    v[b:b + c] = iout[p + 1:p + 1 + c]
                    b += c
            p += 1 + max(c, 0)
        if k < m:
            so[k + 1] = a
            vo[k + 1] = b
    return m, s, so, v, vo, its, capped


@njit
def pack_stacked(out, n_rows, nx, eq_rows, in_rows, b_eq0, lb0, ub0, blo0, bhi0, bound_flat,
                 L, n_finite, eq_off, in_off, has_x):
    """The stacked output of a compiled hierarchy (``[J | b_eq | lb | ub | bound lo |
    bound hi]``, see :mod:`hlsp_model.stacked`) cut into the packed arrays, and every
    level's objective at ``dx = 0`` (:func:`objectives_packed`); ``ok`` is False when ``J``
    or ``b_eq`` holds a non-finite value or a bound is NaN (the caller then names it)."""
    ok = True
    for i in range(n_finite):
        if not np.isfinite(out[i]):
            ok = False
            break
    for i in range(n_finite, out.size):
        if np.isnan(out[i]):
            ok = False
            break
    m_eq = eq_rows.size
    m_in = in_rows.size
    A_eq = np.empty((m_eq, nx))
    A_in = np.empty((m_in, nx))
    for r in range(m_eq):
        base = eq_rows[r] * nx
        for j in range(nx):
            A_eq[r, j] = out[base + j]
    for r in range(m_in):
        base = in_rows[r] * nx
        for j in range(nx):
            A_in[r, j] = out[base + j]
    b_eq = out[b_eq0:b_eq0 + m_eq].copy()
    lb = out[lb0:lb0 + m_in].copy()
    ub = out[ub0:ub0 + m_in].copy()
    x_lb = np.full((L, nx), -np.inf)
    x_ub = np.full((L, nx), np.inf)
    fl = x_lb.reshape(L * nx)
    fu = x_ub.reshape(L * nx)
    for i in range(bound_flat.size):
        fl[bound_flat[i]] = out[blo0 + i]
        fu[bound_flat[i]] = out[bhi0 + i]
    f0 = objectives_packed(A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x,
                           np.zeros(0), True)
    return ok, A_eq, b_eq, A_in, lb, ub, x_lb, x_ub, f0


@njit
def scaled_max_abs(dx, scale, has_scale):
    """``max |dx_i| / scale_i`` (``scale`` ignored unless ``has_scale``), and whether
    every entry is finite."""
    m = 0.0
    finite = True
    for i in range(dx.size):
        v = dx[i]
        if not np.isfinite(v):
            finite = False
        a = abs(v) / scale[i] if has_scale else abs(v)
        if a > m:
            m = a
    return m, finite
