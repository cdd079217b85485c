"""Compiled NIPM-HLSP level loop (paper algorithm 1), ONE call per solve.

:func:`solve_packed_ipm` (issue 11, steps 4-5) standardises the packed levels, runs the
level loop (projection, the interior point of each level with its refinement, crossover
and retry (:mod:`solver.jit_ipm`), virtual level, nullspace update, inactive set) and the
result's residuals, cold or warm-started. It returns two arrays:

* ``fout`` (float64): ``x (n)``, ``kkt (L)``, ``f (L)``, then per level its ``eq_residual``,
  ``in_violation`` and (if it has bounds) ``bound_violation``; with multipliers (the option
  ``OPT_MULT``) then ``L`` flags (1: level ``k``'s multipliers computed, 0: the level was
  skipped) and per level ``k`` the multipliers of the rows of levels ``j < k``, per level
  its equality rows, inequality rows and (if it has them) bounds, in the user's order
  (:func:`level_multipliers`);
* ``iout`` (int64): ``[status, level]`` then per level ``[status, method, n_remaining,
  n_virtual, iterations, c, active_eq (c), c, active_in (c), c, active_bounds (c), c,
  saturated keys (c), c, violated keys (c)]`` (``c = -1``: not recorded; level status 1
  converged, 2 stopped at the cap). :func:`solver.packed.PackedResult` decodes them.

After the per-level lists ``iout`` holds the warm-start record in the call's layout
(:func:`_append_warm_record`; ``iout[-1]`` is where it starts), so that a result needs no
second call to read it.

With a trust region (``tr_half`` not empty: the real-time controller's tick, issue 11) the
call prepends level 0 ``|dx_j| <= tr_half_j`` and merges the first level's bounds into it
(:func:`solver.jit_packed.trust_region_packed`, as
:meth:`solver.packed.PackedLevels.with_trust_region`), solves those levels, and appends to
``fout`` the objectives of the given levels at the solution
(:func:`solver.jit_packed.objectives_packed`, the model's prediction; ``L`` values, after
everything else).

``status != 0``: the numpy solver must take the solve (2: NNLS reached its iteration cap,
where scipy raises; 4: invalid values; 5: the normal equations did not factorise).
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .blas import mv
from .jit_active_set import add, new_inactive, remove
from .jit_ipm import OPT_MULT, OPT_POLISH, OPT_RANK_TOL, OPT_XI, retry_level
from .jit_packed import objectives_packed, trust_region_packed, warm_record
from .jit_polish import gather_rows
from .jit_standard_form import SRC_BOUND, SRC_EQ, SRC_IN, standardize_packed
from .jit_subspace import (active_multipliers, add_active, choose_method, project,
                           project_with, scale_of)
from .jit_warm_start import member, row_keys

HOLD_TOL = 1e-12


@njit(inline="always")   # 5 calls a level: see solver.jit, "What the first compile costs"
def _put(iout, p, arr):
    iout[p] = arr.size
    iout[p + 1:p + 1 + arr.size] = arr
    return p + 1 + arr.size


@njit
def _sorted_unique(a, n):
    """``np.unique(a[:n])`` in place (``a`` int64, sorted only when it holds two or more)."""
    if n < 2:
        return a[:n]
    b = np.sort(a[:n])
    k = 1
    for i in range(1, n):
        if b[i] != b[k - 1]:
            b[k] = b[i]
            k += 1
    return b[:k]


@njit
def _active_lists(e_src, e_idx, g_src, g_idx, ag, n_e):
    """active_eq, active_in, active_bounds of a level (see nipm._make_result)."""
    eq = np.empty(n_e, np.int64)
    ins = np.empty(n_e + ag.size, np.int64)
    bnd = np.empty(n_e + ag.size, np.int64)
    a = b = c = 0
    for t in range(n_e + ag.size):     # the level's equality rows, then its active ones
        if t < n_e:
            src, idx = e_src[t], e_idx[t]
        else:
            src, idx = g_src[ag[t - n_e]], g_idx[ag[t - n_e]]
        if src == SRC_EQ and t < n_e:
            eq[a] = idx
            a += 1
        elif src == SRC_IN:
            ins[b] = idx
            b += 1
        elif src == SRC_BOUND:
            bnd[c] = idx
            c += 1
    return eq[:a], _sorted_unique(ins, b), _sorted_unique(bnd, c)


@njit
def _sorted_where(keys, mask):
    """``np.sort(keys[mask])``."""
    out = np.empty(keys.size, np.int64)
    k = 0
    for i in range(keys.size):
        if mask[i]:
            out[k] = keys[i]
            k += 1
    if k > 1:
        return np.sort(out[:k])
    return out[:k]


@njit
def valid_packed(A_eq, b_eq, A_in, lb, ub, x_lb, x_ub, has_x):
    """What :func:`solver.level.validate_levels` checks on the values (the numpy solver
    then names the level and field)."""
    if not (np.all(np.isfinite(A_eq)) and np.all(np.isfinite(b_eq))
            and np.all(np.isfinite(A_in))):
        return False
    for i in range(lb.size):
        if np.isnan(lb[i]) or np.isnan(ub[i]) or lb[i] == np.inf or ub[i] == -np.inf \
                or lb[i] > ub[i]:
            return False
    for k in range(has_x.size):
        if has_x[k]:
            for j in range(x_lb.shape[1]):
                a, b = x_lb[k, j], x_ub[k, j]
                if np.isnan(a) or np.isnan(b) or a == np.inf or b == -np.inf or a > b:
                    return False
    return True


@njit
def solve_packed_ipm(n, A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x,
                     ws_levels, sat_keys, sat_off, viol_keys, viol_off, method_code, opt,
                     tr_half):
    """The whole solve, cold or warm (``ws_levels = 0``: no warm start), with the
    interior point where a level needs it; options in ``opt`` (see
    :data:`solver.jit_ipm.OPT`); five integers per level (the fifth: Newton iterations).
    ``tr_half`` not empty: the trust-region level first (see the module docstring)."""
    ni = 5      # integers per level before its row lists
    rank_tol = opt[OPT_RANK_TOL]
    xi = opt[OPT_XI]
    polish = opt[OPT_POLISH] != 0.0
    want_mult = opt[OPT_MULT] != 0.0
    tick = tr_half.size > 0
    given = (eq_off, in_off, x_lb, x_ub, has_x)   # the levels the prediction is of
    if tick:
        eq_off, in_off, x_lb, x_ub, has_x = trust_region_packed(eq_off, in_off, x_lb, x_ub,
                                                                has_x, tr_half)
    if not valid_packed(A_eq, b_eq, A_in, lb, ub, x_lb, x_ub, has_x):
        iout = np.zeros(2, np.int64)
        iout[0] = 4
        return np.zeros(0), iout
    (E, e, e_src, e_idx, e_off, e_norm, G, g, g_src, g_idx, g_side, g_off,
     g_norm) = standardize_packed(n, A_eq, b_eq, eq_off, A_in, lb, ub, in_off, x_lb, x_ub, has_x)
    L = eq_off.size - 1
    cap = g_off[L]
    x = np.zeros(n)
    N = np.eye(n)
    n_scale = 1.0
    n_cols = np.ones(n)
    st = new_inactive(n, cap)
    ones = np.ones(cap)
    inA, inb, inlev, insrc, inidx, inside, inscale = st[0], st[1], st[2], st[3], st[4], st[5], st[6]
    incols, incount = st[8], st[9]     # the inactive rows' nonzero columns
    mh = 0
    last_with_rows = -1
    for k in range(L):
        if e_off[k + 1] > e_off[k] or g_off[k + 1] > g_off[k]:
            last_with_rows = k
    iout = np.empty(64 + 24 * L + 4 * (e_off[L] + cap) + L * (cap + 2) + n * L, np.int64)
    iout[0] = 0
    iout[1] = -1
    p = 2
    kkt = np.zeros(L)
    empty_i = np.zeros(0, np.int64)
    # multipliers: level k's vector holds those of levels j < k from cum[j] on
    cum = np.zeros(L + 1, np.int64)
    for j in range(L):
        cum[j + 1] = (cum[j] + eq_off[j + 1] - eq_off[j] + in_off[j + 1] - in_off[j]
                      + (n if has_x[j] else 0))
    mout = np.zeros(L + int(cum[:L].sum()) if want_mult else 0)
    # the nullspace updates kept for the multipliers; each list is typed by a first
    # element, then emptied (numba cannot type an empty list passed on before it grows)
    stage_N, stage_rows, stage_norms, stage_owner = [N], [N], [kkt], [N]
    stage_N.pop()
    stage_rows.pop()
    stage_norms.pop()
    stage_owner.pop()
    for k in range(L):
        Ek = E[e_off[k]:e_off[k + 1]]
        ek = e[e_off[k]:e_off[k + 1]]
        enk = e_norm[e_off[k]:e_off[k + 1]]
        Gk = G[g_off[k]:g_off[k + 1]]
        gk = g[g_off[k]:g_off[k + 1]]
        gnk = g_norm[g_off[k]:g_off[k + 1]]
        gsk = g_src[g_off[k]:g_off[k + 1]]
        gik = g_idx[g_off[k]:g_off[k + 1]]
        gdk = g_side[g_off[k]:g_off[k + 1]]
        esk = e_src[e_off[k]:e_off[k + 1]]
        eik = e_idx[e_off[k]:e_off[k + 1]]
        me, mi = Ek.shape[0], Gk.shape[0]
        nr = N.shape[1]
        if nr == 0 or (me == 0 and mi == 0):
            iout[p:p + 5] = (0, -1, nr, 0, 0)
            p += ni
            for _ in range(3):
                p = _put(iout, p, empty_i)
            iout[p] = -1
            iout[p + 1] = -1
            p += 2
            continue
        if me == 0 and not want_mult:
            hold = True
            vals = mv(Gk, x) - gk
            for i in range(mi):
                if not vals[i] >= -HOLD_TOL * (gnk[i] + abs(gk[i])):
                    hold = False
                    break
            if hold:
                if method_code == 0:
                    # rule (28) as the IPM path applies it: frozen inactive rows not counted
                    live = 0
                    if mh:
                        P = np.empty((mh, nr))
                        project_with(inA[:mh], incols, incount, ones[:mh], N, n_scale,
                                     n_cols, P)
                        for i in range(mh):
                            for j in range(nr):
                                if P[i, j] != 0.0:
                                    live += 1
                                    break
                    form = choose_method(nr, live, 0, mi)
                else:
                    form = method_code - 1
                iout[p:p + 5] = (1, form, nr, 0, 0)
                p += ni
                for _ in range(5):
                    p = _put(iout, p, empty_i)
                if k < last_with_rows:
                    mh = add(st, mh, k, Gk, gk, gsk, gik, gdk, gnk, np.arange(mi))
                continue
        # project the inactive rows, drop those the active set fixes
        A_h = np.empty((mh, nr))
        project_with(inA[:mh], incols, incount, ones[:mh], N, n_scale, n_cols, A_h)
        frozen = np.zeros(mh, np.bool_)
        for i in range(mh):
            frozen[i] = True
            for j in range(nr):
                if A_h[i, j] != 0.0:
                    frozen[i] = False
                    break
        if frozen.any():
            mh = remove(st, mh, frozen)
            A_h = gather_rows(A_h, np.nonzero(~frozen)[0])
        A_g = np.empty((mi, nr))
        project(Gk, gnk, N, n_scale, n_cols, A_g)
        # (a level of equalities alone, or without inactive rows: no copy)
        A = A_h if mi == 0 else (A_g if A_h.shape[0] == 0 else np.vstack((A_g, A_h)))
        r0 = np.empty(mi + mh)
        row_scale = np.ones(mi + mh)
        Gx = mv(Gk, x)
        for i in range(mi):
            r0[i] = Gx[i] - gk[i]
            if gnk[i] > 0:
                row_scale[i] = gnk[i]
        Hx = mv(inA[:mh], x)
        for i in range(mh):
            r0[mi + i] = Hx[i] - inb[i]
        own_keys = row_keys(np.full(mi, k, np.int64), gsk, gik, gdk)
        hard_keys = row_keys(inlev[:mh], insrc[:mh], inidx[:mh], inside[:mh])
        E_level = np.empty((me, nr))
        project(Ek, enk, N, n_scale, n_cols, E_level)
        e_level = mv(Ek, x) - ek
        mt = mi + mh
        # the Newton form, rule (28) on the rows left after the frozen ones
        form = choose_method(nr, mh, me, mi) if method_code == 0 else method_code - 1
        sat_g = np.zeros(mt, np.bool_)
        viol_g = np.zeros(mt, np.bool_)
        has_guess = polish and k < ws_levels
        if has_guess:
            sat_g[mi:] = member(hard_keys, sat_keys[sat_off[k]:sat_off[k + 1]])
            viol_g[:mi] = member(own_keys, viol_keys[viol_off[k]:viol_off[k + 1]])
        status, z, r_eq, r, w, lam, its, kk, converged, used = retry_level(
            E_level, e_level, A, r0, mi, row_scale, form, opt, has_guess, sat_g, viol_g)
        if status != 0:
            iout[0] = 2 if status == -1 else 5
            iout[1] = k
            return np.zeros(0), iout[:p]
        if used >= 0:
            form = used
        kkt[k] = kk
        Nz = mv(N, z)
        for i in range(n):
            x[i] += Nz[i]
        w_g, lam_g = w[:mi], lam[:mi]
        w_h, lam_h = w[mi:], lam[mi:]
        if want_mult:
            # the level's objective gradient (v = -lam_g is the violation) minus the
            # inactive rows' share
            y = np.zeros(n)
            for i in range(me):
                y += r_eq[i] * Ek[i]
            for i in range(mi):
                y -= lam_g[i] * Gk[i]
            for i in range(mh):
                y -= lam_h[i] * inA[i]
            mout[k] = 1.0
            at = L + cum[:k].sum()   # after the flags and the levels above's vectors
            level_multipliers(y, st, mh, lam_h, stage_N, stage_rows, stage_norms,
                              stage_owner, eq_off, in_off, cum, mout[at:at + cum[k]],
                              rank_tol)
        act_h = (w_h < xi) & (lam_h > xi)
        viol = (w_g < xi * row_scale[:mi]) & (lam_g > xi * row_scale[:mi])
        vi = np.nonzero(viol)[0]
        iout[p:p + 5] = (1 if converged else 2, form, nr, np.count_nonzero(act_h), its)
        p += ni
        eq_l, in_l, bnd_l = _active_lists(esk, eik, gsk, gik, vi, me)
        p = _put(iout, p, eq_l)
        p = _put(iout, p, in_l)
        p = _put(iout, p, bnd_l)
        p = _put(iout, p, _sorted_where(hard_keys, w_h < 1e-2 * lam_h))
        p = _put(iout, p, _sorted_where(own_keys, lam_g > w_g))
        if k >= last_with_rows:
            continue
        rows = np.vstack((np.ascontiguousarray(Ek), gather_rows(Gk, vi)))
        norms = np.concatenate((enk, gnk[vi]))
        dependency = np.concatenate((-lam_h[act_h], r_eq, -lam_g[vi]))   # if converged
        ah = np.nonzero(act_h)[0]
        # origins of the active rows (level, block, index, sign), for the multipliers:
        # the virtual level's (a stored row is side * a / scale), then the level's own
        owner = np.zeros((ah.size + me + vi.size if want_mult else 0, 4))
        if want_mult:
            for t in range(ah.size):
                i = ah[t]
                _origin(owner[t], inlev[i], insrc[i], inidx[i], inside[i] / inscale[i])
            for i in range(me):
                _origin(owner[ah.size + i], k, esk[i], eik[i], 1.0)
            for t in range(vi.size):
                i = vi[t]
                _origin(owner[ah.size + me + t], k, gsk[i], gik[i], float(gdk[i]))
        if ah.size:
            rows = np.vstack((gather_rows(inA, ah), rows))
            norms = np.concatenate((np.ones(ah.size), norms))
            mh = remove(st, mh, act_h)
        if rows.shape[0] and N.shape[1]:
            N_new, changed, implied = add_active(N, rows, norms, dependency, converged,
                                                 me + vi.size, rank_tol)
            if changed:
                if want_mult:   # the stage the multiplier recursion (A4) goes back over
                    kept = np.nonzero(np.arange(rows.shape[0]) != implied)[0]
                    stage_N.append(N)
                    stage_rows.append(gather_rows(rows, kept))
                    stage_norms.append(norms[kept])
                    stage_owner.append(gather_rows(owner, kept))
                N = N_new
                n_scale, n_cols = scale_of(N)
        mh = add(st, mh, k, Gk, gk, gsk, gik, gdk, gnk, np.nonzero(~viol)[0])
    # the result's residuals (nipm._make_result)
    n_f = n + 2 * L + eq_off[L] + in_off[L] + n * L
    fout = np.zeros(n_f)
    fout[:n] = x
    fout[n:n + L] = kkt
    q = n + 2 * L
    for k in range(L):
        f = 0.0
        for i in range(eq_off[k], eq_off[k + 1]):
            v = A_eq[i] @ x - b_eq[i]
            fout[q] = v
            f += v * v
            q += 1
        for i in range(in_off[k], in_off[k + 1]):
            a = A_in[i] @ x
            v = a - ub[i] if a > ub[i] else (a - lb[i] if a < lb[i] else 0.0)
            fout[q] = v
            f += v * v
            q += 1
        if has_x[k]:
            for j in range(n):
                a = x[j]
                v = a - x_ub[k, j] if a > x_ub[k, j] else (a - x_lb[k, j] if a < x_lb[k, j] else 0.0)
                fout[q] = v
                f += v * v
                q += 1
        fout[n + L + k] = f
    iout = _append_warm_record(iout, p, L)
    if tick:
        f_pred = objectives_packed(A_eq, b_eq, given[0], A_in, lb, ub, given[1], given[2],
                                   given[3], given[4], x, False)
        return np.concatenate((fout[:q], mout, f_pred)), iout
    if want_mult:
        return np.concatenate((fout[:q], mout)), iout
    return fout[:q], iout


@njit
def _append_warm_record(iout, p, L):
    """``iout[:p]`` followed by the warm-start record of its levels
    (:func:`solver.jit_packed.warm_record`): ``[levels, iterations, capped, n_s, n_v,
    s (n_s), so (levels + 1), v (n_v), vo (levels + 1)]``, and, last, where it starts."""
    m, s, so, v, vo, its, capped = warm_record(iout, L)
    out = np.empty(p + 5 + s.size + so.size + v.size + vo.size + 1, np.int64)
    out[:p] = iout[:p]
    out[p] = m
    out[p + 1] = its
    out[p + 2] = capped
    out[p + 3] = s.size
    out[p + 4] = v.size
    q = p + 5
    for part in (s, so, v, vo):
        out[q:q + part.size] = part
        q += part.size
    out[q] = p
    return out


@njit
def level_multipliers(y, st, mh, lam_h, stage_N, stage_rows, stage_norms, stage_owner,
                      eq_off, in_off, cum, out, rank_tol):
    """:func:`solver.nipm.level_multipliers` into ``out`` (level ``k``'s vector, level
    ``j``'s rows from ``cum[j]`` on: equality rows, inequality rows, bounds): the
    inactive rows' from the IPM (``lam_h``), the active rows' by recursion (A4).

    ``y`` is the level's objective gradient minus the inactive rows' share.
    """
    lev, src, idx, side, scale = st[2], st[3], st[4], st[5], st[6]
    for i in range(mh):
        if lam_h[i] != 0.0:
            out[_row_at(lev[i], src[i], idx[i], eq_off, in_off, cum)] += (
                side[i] * lam_h[i] / scale[i])
    for s, keep, mu in active_multipliers(y, stage_N, stage_rows, stage_norms, rank_tol):
        owner = stage_owner[s]
        for t in range(keep.size):
            o = owner[keep[t]]
            out[_row_at(int(o[0]), int(o[1]), int(o[2]), eq_off, in_off, cum)] += o[3] * mu[t]


@njit
def _origin(row, level, src, idx, sign):
    """One row of an origin table: ``(level, block, index, sign)``."""
    row[0] = level
    row[1] = src
    row[2] = idx
    row[3] = sign


@njit
def _row_at(level, src, idx, eq_off, in_off, cum):
    """Where row ``idx`` of block ``src`` of ``level`` sits in a multiplier vector."""
    if src == SRC_EQ:
        return cum[level] + idx
    n_eq = eq_off[level + 1] - eq_off[level]
    if src == SRC_IN:
        return cum[level] + n_eq + idx
    return cum[level] + n_eq + in_off[level + 1] - in_off[level] + idx
