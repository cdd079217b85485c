"""Compiled twin of :mod:`solver.polish` for the warm start (a guess, the ratio test, no
explicit active rows): the active-set refinement of one level and its KKT check.

``_GuessedRows`` becomes :func:`guessed_rows` (its factors as a tuple) with
:func:`guessed_step` and :func:`guessed_multipliers`.
Status of :func:`polish_level`: 1 accepted, 0 no candidate passed (the IPM must run),
-1 NNLS reached its iteration cap (scipy raises there: the caller falls back).
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .blas import mv
from . import lapack
from .jit_nullspace import (apply_q, lstsq_min_norm, lstsq_min_norm_at_scale, qr_rank,
                            row_norms, upper_solve_vec, widest_column)


@njit
def guessed_rows(C, norms, rank_tol, has_prio, priority):
    """Pivoted QR of ``(D C)^T`` (``_GuessedRows``; ``priority`` when ``has_prio``, ranked
    by a stable sort as the numpy twin). Returns ``(qr, tau, rank, rows, d)``."""
    m = C.shape[0]
    ok = np.arange(m)
    nz = 0
    for i in range(m):
        if norms[i] > 0:
            nz += 1
    prio = priority
    if nz < m:
        if nz:
            ok = np.nonzero(norms > 0)[0]
            C, norms = C[ok], norms[ok]
            if has_prio:
                prio = priority[ok]
        else:
            ok = np.zeros(1, np.int64)
            C = C[:1]
            norms = np.full(1, np.inf)
    d = 1.0 / norms
    if has_prio and d.size > 1:
        order = np.argsort(np.argsort(prio, kind="mergesort"), kind="mergesort")
        for i in range(d.size):
            d[i] *= 1.0 + order[i] / d.size
    Cd = np.empty((C.shape[1], C.shape[0]))
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            Cd[j, i] = C[i, j] * d[i]
    qr, tau, perm, info = lapack.geqp3(Cd)
    rank = qr_rank(qr, tau.size, rank_tol)
    piv = perm[:rank]
    return qr, tau, rank, ok[piv], d[piv]


@njit
def guessed_step(qr, tau, rank, rows, d, O, o, c, rank_tol, scale):
    """The minimum-norm ``dz`` with ``C_rows dz = c_rows`` minimising ``||O dz + o||``
    (``scale`` > 0: the least-squares part's rank against it, as the numpy twin)."""
    r = rank
    nv = qr.shape[0]
    py = np.zeros(nv)
    if r:
        rhs = np.empty(r)
        for i in range(r):
            rhs[i] = d[i] * c[rows[i]]
        py[:r] = upper_solve_vec(qr, r, rhs, True)
    if O.shape[0] and nv > r:
        Wt, info = lapack.ormqr(qr, tau, np.ascontiguousarray(O.T), True)   # (O Q)^T
        rhs = -(o + np.ascontiguousarray(Wt[:r].T) @ py[:r])
        py[r:] = lstsq_min_norm_at_scale(np.ascontiguousarray(Wt[r:].T), rhs, rank_tol, scale)
    return apply_q(qr, tau, py, False)


@njit
def guessed_multipliers(qr, tau, rank, d, grad):
    r = rank
    qtg = apply_q(qr, tau, grad, True)
    return d * upper_solve_vec(qr, r, qtg, False)


@njit
def gather_rows(A, idx):
    """``A[idx]`` as a new C-contiguous array (row by row: numba's fancy indexing copies
    through a slower path)."""
    out = np.empty((idx.size, A.shape[1]))
    for i in range(idx.size):
        out[i] = A[idx[i]]
    return out


@njit
def guessed_active_set(n_elastic, w, lam):
    """``(saturated, violated)`` masks an interior point suggests (as the numpy twin)."""
    mi = w.size
    sat = np.zeros(mi, np.bool_)
    viol = np.zeros(mi, np.bool_)
    for i in range(mi):
        if i < n_elastic:
            viol[i] = lam[i] > w[i]
        else:
            sat[i] = w[i] < 1e-2 * lam[i]
    return sat, viol


@njit(inline="always")   # see solver.jit, "What the first compile costs"
def polish_level(E, r_eq0, A, r0, n_elastic, row_scale, z0, w, lam, has_guess, sat_guess,
                 viol_guess, ratio_test, rank_tol, rounds, at_scale):
    """:func:`solver.polish.polish_level` without explicit active rows: from ``z0``, the
    guess (``has_guess``) or the one ``w``, ``lam`` suggest (priorities by confidence);
    an accepted point that ran far along the level's optimal set is moved back towards
    the start (:func:`_toward_start`, as in the numpy twin).

    Returns ``(status, z, r_eq, r, w, lam, kkt_norm)``; status 1 accepted, 0 none passed,
    -1 NNLS reached its iteration cap (scipy raises there: the caller falls back).
    """
    st, z, r_eq, r, w_new, lam_new, kk, sat, viol, S, V = _polish_rounds(
        E, r_eq0, A, r0, n_elastic, row_scale, z0, w, lam, has_guess, sat_guess, viol_guess,
        ratio_test, rank_tol, rounds, at_scale)
    if st == 1 and _far_from_start(A, r0, z):
        moved, z_near = _toward_start(E, r_eq0, A, r0, z, V, S, sat, viol, rank_tol)
        if moved:
            st2, z2, r_eq2, r2, w2, lam2, kk2, _, _, _, _ = _polish_rounds(
                E, r_eq0, A, r0, n_elastic, row_scale, z_near, w, lam, True, sat.copy(),
                viol.copy(), False, rank_tol, 1, False)
            if st2 == 1 and np.abs(z2).max() < np.abs(z).max():
                return st2, z2, r_eq2, r2, w2, lam2, kk2
    return st, z, r_eq, r, w_new, lam_new, kk


#: see solver.polish.STAT_ROUNDING, FAR_FROM_START, TOWARD_START_ROUNDS, FIRST_PRIORITY
STAT_ROUNDING = 64 * np.finfo(np.float64).eps
FIRST_PRIORITY = 1e4
FAR_FROM_START = 1e3
TOWARD_START_ROUNDS = 10


@njit
def max_nan(a, s, absolute):
    """``np.abs(a).max()`` (``absolute``) or ``(a * s).max()`` of a non-empty ``a``, NaN
    if an entry is NaN (as numpy's)."""
    m = -np.inf
    for i in range(a.size):
        v = abs(a[i]) if absolute else a[i] * s[i]
        if np.isnan(v):
            return v
        if v > m:
            m = v
    return m


@njit
def _on_bound(r, r0, feas_tol, S):
    """Saturated rows ``S`` on their bound (may carry a multiplier): within ``feas_tol`` of
    0, or, having started beyond it (``r0 < 0``), of their start (solver.polish._on_bound
    of ``r[S], r0[S], feas_tol[S]``)."""
    on = np.empty(S.size, np.bool_)
    for t in range(S.size):
        i = S[t]
        on[t] = abs(r[i]) <= feas_tol[i] or (r0[i] < 0.0 and abs(r[i] - r0[i]) <= feas_tol[i])
    return on


# The products of absolute values below (tolerances and the refinement's gradient terms)
# are loops over the rows: no |M| or transposed copy per round (each was an allocation
# the size of the level's rows), sums reassociated (vectorised).

@njit(fastmath={"reassoc"})
def _add_transposed(out, M, v, absolute):
    """``out += M^T v`` (``|M|^T |v|`` with ``absolute``), row by row."""
    for i in range(M.shape[0]):
        vi = abs(v[i]) if absolute else v[i]
        for j in range(M.shape[1]):
            out[j] += (abs(M[i, j]) if absolute else M[i, j]) * vi


@njit(fastmath={"reassoc"})
def _abs_normal_max(M, az, c):
    """``max_j (|M|^T (|M| az + |c|))_j``, at least 0 (NaN sums are passed over, as the
    ``max(out, v.max())`` this replaced passed over a NaN maximum)."""
    v = np.zeros(M.shape[1])
    for i in range(M.shape[0]):
        t = 0.0
        for k in range(M.shape[1]):
            t += abs(M[i, k]) * az[k]
        t += abs(c[i])
        for j in range(M.shape[1]):
            v[j] += abs(M[i, j]) * t
    out = 0.0
    for j in range(v.size):
        if v[j] > out:
            out = v[j]
    return out


@njit
def _rounding(E, r_eq0, AV, r0V, z):
    """:func:`solver.polish._rounding`: rounding level of the one-sided gradient."""
    az = np.abs(z)
    out = 0.0
    if E.shape[0]:
        out = max(out, _abs_normal_max(E, az, r_eq0))
    if AV.shape[0]:
        out = max(out, _abs_normal_max(AV, az, r0V))
    return STAT_ROUNDING * out


@njit(fastmath={"reassoc"})
def _far_from_start(A, r0, z):
    """:func:`solver.polish._far_from_start` (False where a product is NaN, as the
    comparison of numpy's NaN maximum is)."""
    if A.shape[0] == 0:
        return False
    big = -np.inf
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += abs(A[i, j]) * abs(z[j])
        if np.isnan(s):
            return False
        if s > big:
            big = s
    return big > FAR_FROM_START * (1.0 + max_nan(r0, r0, True))


@njit
def _toward_start(E, r_eq0, A, r0, z, V, S, sat, viol, rank_tol):
    """:func:`solver.polish._toward_start` without explicit active rows: the point of
    the same active set nearest the start, as far as the rows outside the guess allow
    (rows that block are held, a few rounds). Returns ``(moved, z_near)``; the caller
    checks it (one round of :func:`_polish_rounds`)."""
    mi, nr = A.shape
    Ec = np.ascontiguousarray(E)
    AV = gather_rows(A, V)
    O = np.vstack((Ec, AV)) if V.size else Ec
    o0 = np.concatenate((r_eq0, r0[V])) if V.size else r_eq0.copy()
    free = ~(sat | viol)
    hold = np.zeros(mi, np.bool_)
    a_norm = row_norms(A)
    z_cur = z.copy()
    empty = np.zeros(0)
    for _ in range(TOWARD_START_ROUNDS):
        H = np.concatenate((S, np.nonzero(hold)[0]))
        if H.size:
            C = gather_rows(A, H)
            c = -r0[H]
            qr, tau, grank, grows, gd = guessed_rows(C, a_norm[H], rank_tol, False, empty)
            z_near = guessed_step(qr, tau, grank, grows, gd, O, o0, c, rank_tol, 0.0)
        elif O.shape[0]:
            z_near = lstsq_min_norm(O, -o0, rank_tol)
        else:
            z_near = np.zeros(nr)
        d = z_near - z_cur
        if not np.all(np.isfinite(d)):
            return False, z
        r = mv(A, z_cur) + r0
        sd = mv(A, d)
        block = np.nonzero(free & ~hold & (sd < 0.0))[0]
        t = 1.0
        tb = np.zeros(block.size)
        if block.size:
            for i in range(block.size):
                tb[i] = max(r[block[i]], 0.0) / -sd[block[i]]
            t = min(1.0, tb.min())
        if t >= 1.0:
            z_cur = z_near
            break
        z_cur = z_cur + t * d
        for i in range(block.size):
            if tb[i] <= t + 1e-12:
                hold[block[i]] = True
    return True, z_cur


@njit
def _polish_rounds(E, r_eq0, A, r0, n_elastic, row_scale, z0, w, lam, has_guess, sat_guess,
                   viol_guess, ratio_test, rank_tol, rounds, at_scale):
    """The active-set rounds of :func:`polish_level`; also returns the final guess
    ``sat``, ``viol`` and its rows ``S``, ``V``."""
    mi, nr = A.shape
    me = E.shape[0]
    elastic = np.zeros(mi, np.bool_)
    elastic[:n_elastic] = True
    hard_row = ~elastic
    if has_guess:
        sat = sat_guess & hard_row
        viol = viol_guess & elastic
        confidence = np.zeros(0)
    else:
        sat, viol = guessed_active_set(n_elastic, w, lam)
        confidence = np.log10(np.maximum(lam, 1e-300) / np.maximum(w, 1e-300))
    feas_tol = 1e-9 * (row_scale + np.abs(r0))
    neg_tol = -feas_tol
    z_cur = z0.copy()
    r_cur = mv(A, z0) + r0 if nr else r0.copy()
    if ratio_test and not has_guess:
        sat &= r_cur <= feas_tol
    a_norm = row_norms(A)
    Ec = np.ascontiguousarray(E)
    EcT = np.ascontiguousarray(Ec.T)           # the gradient's matrix
    # saturated rows a step pushed past their bound: enforced first since (polish.py)
    first = np.zeros(mi)
    has_first = False
    qr = np.zeros((1, nr)).T; tau = np.zeros(0)       # a round with saturated rows sets them
    grows = np.zeros(0, np.int64); gd = np.zeros(0)
    for _ in range(rounds):
        S = np.nonzero(sat)[0]
        V = np.nonzero(viol)[0]
        AV = gather_rows(A, V)
        O = np.vstack((Ec, AV)) if V.size else Ec
        o0 = np.concatenate((r_eq0, r0[V])) if V.size else r_eq0
        o = (mv(O, z_cur) + o0) if O.shape[0] else o0.copy()
        have_rows = S.size > 0
        grank = 0
        if have_rows:
            C = gather_rows(A, S)
            c = -r_cur[S]
            # pivoting priorities: none from a warm guess, the IPM's confidences else;
            # rows pushed past their bound first
            if has_guess:
                prio = first[S]
            elif has_first:
                prio = confidence[S] + first[S]
            else:
                prio = confidence[S]
            qr, tau, grank, grows, gd = guessed_rows(C, a_norm[S], rank_tol,
                                                     has_first or not has_guess, prio)
            z = z_cur + guessed_step(qr, tau, grank, grows, gd, O, o, c, rank_tol,
                                     widest_column(O) if at_scale else 0.0)
        elif O.shape[0]:
            z = z_cur + lstsq_min_norm(O, -o, rank_tol)
        else:
            z = z_cur.copy()
        r = mv(A, z) + r0
        broken = (r < neg_tol) & ~(sat | viol)
        if have_rows and grank == nr and np.any(broken & hard_row):
            break   # a vertex that breaks a hard row: a wrong guess (see solver.polish)
        if broken.any():
            viol |= broken & elastic
            hard = broken & hard_row
            held = hard & (r_cur >= neg_tol)
            if ratio_test and held.any():
                blocking = np.nonzero(held)[0]
                t = np.maximum(r_cur[blocking], 0.0) / (r_cur[blocking] - r[blocking])
                t_min = t.min()
                z_cur = z_cur + t_min * (z - z_cur)
                r_cur = r_cur + t_min * (r - r_cur)
                for i in range(blocking.size):
                    if t[i] <= t_min + 1e-12:
                        sat[blocking[i]] = True
                sat |= hard & ~held
            else:
                sat |= hard
            continue
        z_last, r_last = z_cur, r_cur
        z_cur, r_cur = z, r
        released = viol & (r > feas_tol)
        if released.any():
            viol &= ~released
            continue
        if S.size:
            # dependent saturated rows pushed past their bound; a row that started
            # beyond it must only not end worse (see solver.polish.polish_level): they
            # are enforced first in the next round, from the point before this step;
            # if they were already, none passed
            n_pushed = 0
            again = False
            for i in S:
                if r[i] < min(r0[i], 0.0) - feas_tol[i]:
                    n_pushed += 1
                    if not first[i] > 0.0:
                        again = True
            if n_pushed:
                if not again:
                    return 0, z, r_eq0, r, r, r, 0.0, sat, viol, S, V
                for i in S:
                    if r[i] < min(r0[i], 0.0) - feas_tol[i]:
                        first[i] = FIRST_PRIORITY
                has_first = True
                z_cur, r_cur = z_last, r_last
                continue
        r_eq = mv(Ec, z) + r_eq0 if me else r_eq0.copy()
        rV = np.minimum(r[V], 0.0)
        grad = np.zeros(nr)
        if me:
            grad += mv(EcT, r_eq)
        if V.size:
            _add_transposed(grad, AV, rV, False)
        mult = np.zeros(S.size)
        on = _on_bound(r, r0, feas_tol, S)
        if have_rows and grank:
            mu = guessed_multipliers(qr, tau, grank, gd, grad)
            for i in range(grank):
                mult[grows[i]] = mu[i]
                on[grows[i]] = True
        lam_S = mult
        big = 0.0
        for v in lam_S:
            big = max(big, abs(v))
        neg = lam_S < -1e-9 * (1.0 + big)
        if neg.any():
            n_on = np.count_nonzero(on)
            if grank == S.size or n_on == 0:
                for i in range(S.size):
                    if lam_S[i] < 0:
                        sat[S[i]] = False
                continue
            # dependent rows: non-negative multipliers by NNLS, if they exist
            Con = gather_rows(A, S[on])
            sol, res, ninfo = nnls(Con, grad, 20 * Con.shape[0])
            if ninfo == 3:
                return -1, z, r_eq0, r, r, r, 0.0, sat, viol, S, V    # scipy raises
            if res > 1e-8 * (1.0 + np.sqrt(grad @ grad)):
                for i in range(S.size):
                    if lam_S[i] < 0:
                        sat[S[i]] = False
                continue
            lam_S = np.zeros(S.size)
            lam_S[np.nonzero(on)[0]] = sol
        lam_S = np.maximum(lam_S, 0.0)
        stat = grad.copy()
        for t in range(S.size):          # grad - A_S^T lam_S, row by row
            i = S[t]
            lt = lam_S[t]
            for j in range(nr):
                stat[j] -= A[i, j] * lt
        stat_n = max_nan(stat, stat, True) if nr else 0.0
        terms = np.zeros(nr)
        if me:
            _add_transposed(terms, Ec, r_eq, True)
        if V.size:
            _add_transposed(terms, AV, rV, True)
        # the gradient's terms only, not the multipliers' (see polish.polish_level)
        tmax = terms.max() if nr else 0.0
        rounding = _rounding(Ec, r_eq0, AV, r0[V], z)
        if stat_n > 1e-8 * (1.0 + max(tmax, 0.0)) + rounding:
            inside = viol & (r > 0.0)
            if inside.any():
                # "violated" rows left inside their bound: out of the guess, step again
                viol &= ~inside
                continue
            return 0, z, r_eq, r, r, r, stat_n, sat, viol, S, V
        lam_new = np.zeros(mi)
        lam_new[S] = lam_S
        for i in V:
            lam_new[i] = -r[i] if r[i] < -feas_tol[i] else 0.0
        w_new = np.maximum(r, 0.0)
        for i in range(S.size):
            if on[i]:
                w_new[S[i]] = 0.0
        return 1, z, r_eq, r, w_new, lam_new, stat_n, sat, viol, S, V
    return 0, z_cur, r_eq0, r_cur, r_cur, r_cur, 0.0, sat, viol, np.nonzero(sat)[0], \
        np.nonzero(viol)[0]


@njit
def _line_minimum(a0, a1, r, s, t_max):
    """:func:`solver.polish._line_minimum` (breakpoints by a stable sort)."""
    m = r.size
    c0 = a0
    c1 = a1
    for i in range(m):
        if r[i] < 0.0 or (r[i] == 0.0 and s[i] < 0.0):
            c0 += s[i] * r[i]
            c1 += s[i] * s[i]
    tb = np.full(m, np.inf)
    for i in range(m):
        if s[i] != 0.0:
            tb[i] = -r[i] / s[i]
    cand = np.nonzero((tb > 0.0) & (tb < t_max))[0]
    order = cand[np.argsort(tb[cand], kind="mergesort")]
    t_lo = 0.0
    broke = False
    for i in order:
        t_i = tb[i]
        if c0 + c1 * t_i >= 0.0:
            broke = True
            break
        t_lo = t_i
        sign = 1.0 if s[i] < 0.0 else -1.0
        c0 += sign * s[i] * r[i]
        c1 += sign * s[i] * s[i]
    if not broke:
        if c0 + c1 * t_max <= 0.0:
            return t_max
    if c1 <= 0.0:
        return t_max if c0 < 0.0 else t_lo
    return min(max(-c0 / c1, t_lo), t_max)


@njit
def crossover_level(E, r_eq0, A, r0, n_elastic, row_scale, z0, rank_tol, rounds):
    """:func:`solver.polish.crossover_level` without explicit active rows.

    Returns the status and point of :func:`polish_level` (0: none certified).
    """
    mi, nr = A.shape
    me = E.shape[0]
    elastic = np.zeros(mi, np.bool_)
    elastic[:n_elastic] = True
    hard_row = ~elastic
    feas_tol = 1e-9 * (row_scale + np.abs(r0))
    a_norm = row_norms(A)
    Ec = np.ascontiguousarray(E)
    z = z0.copy()
    r = A @ z + r0
    sat = hard_row & (r <= feas_tol)
    el = np.nonzero(elastic)[0]
    empty = np.zeros(0)
    for _ in range(rounds):
        V = np.nonzero(elastic & (r < -feas_tol))[0]
        S = np.nonzero(sat)[0]
        AV = gather_rows(A, V)
        O = np.vstack((Ec, AV)) if V.size else Ec
        o0 = np.concatenate((r_eq0, r0[V])) if V.size else r_eq0
        o = (O @ z + o0) if O.shape[0] else o0.copy()
        have_rows = S.size > 0
        qr = np.zeros((1, nr)).T; tau = np.zeros(0); grank = 0
        grows = np.zeros(0, np.int64); gd = np.zeros(0)
        if have_rows:
            qr, tau, grank, grows, gd = guessed_rows(gather_rows(A, S), a_norm[S], rank_tol,
                                                     False, empty)
            d = guessed_step(qr, tau, grank, grows, gd, O, o, -r[S], rank_tol,
                             widest_column(O))
        elif O.shape[0]:
            d = lstsq_min_norm(O, -o, rank_tol)
        else:
            return 0, z, r_eq0, r, r, r, 0.0
        if not np.all(np.isfinite(d)):
            return 0, z, r_eq0, r, r, r, 0.0
        s = A @ d
        t_max = 1.0
        has_block = False
        block = np.zeros(0, np.int64)
        hb = np.nonzero(hard_row & ~sat & (s < 0.0))[0]
        if hb.size:
            tb = np.maximum(r[hb], 0.0) / -s[hb]
            j = int(np.argmin(tb))
            if tb[j] < 1.0:
                t_max = tb[j]
                block = hb[tb <= tb[j] + 1e-12]
                has_block = True
        r_eq = mv(Ec, z) + r_eq0 if me else r_eq0.copy()
        Ed = Ec @ d if me else np.zeros(0)
        if t_max >= 1.0:
            r1 = r + s
            re1 = r_eq + Ed
            m0 = np.minimum(r[el], 0.0)
            m1 = np.minimum(r1[el], 0.0)
            f0 = (r_eq @ r_eq if me else 0.0) + (m0 @ m0 if el.size else 0.0)
            f1 = (re1 @ re1 if me else 0.0) + (m1 @ m1 if el.size else 0.0)
            full = f1 <= f0 * (1.0 + 1e-12)
        else:
            full = False
        if full:
            t = 1.0
        else:
            t = _line_minimum(r_eq @ Ed if me else 0.0, Ed @ Ed if me else 0.0,
                              r[el], s[el], t_max)
        z = z + t * d
        r = mv(A, z) + r0
        if has_block and t >= t_max:
            sat[block] = True
            continue
        if t == 0.0:
            # no move and no row joins: the next round would repeat this one exactly
            return 0, z, r_eq0, r, r, r, 0.0
        if t < 1.0:
            continue
        V_new = np.nonzero(elastic & (r < -feas_tol))[0]
        if V_new.size != V.size or np.any(V_new != V):
            continue
        if have_rows and grank and S.size:
            r_eq = mv(Ec, z) + r_eq0 if me else r_eq0.copy()
            grad = np.zeros(nr)
            if me:
                grad += mv(np.ascontiguousarray(Ec.T), r_eq)
            if V.size:
                grad += np.ascontiguousarray(AV.T) @ np.minimum(r[V], 0.0)
            lam_S = np.zeros(S.size)
            mu = guessed_multipliers(qr, tau, grank, gd, grad)
            for i in range(grank):
                lam_S[grows[i]] = mu[i]
            scale = 1.0 + np.abs(lam_S).max()
            if np.any(lam_S < -1e-9 * scale):
                # dependent working rows: non-negative multipliers by NNLS, if they exist
                # (solver.polish.crossover_level)
                on = _on_bound(r, r0, feas_tol, S)
                release = grank == S.size or not on.any()
                if not release:
                    Con = gather_rows(A, S[on])
                    sol, res, ninfo = nnls(Con, grad, 20 * Con.shape[0])
                    if ninfo == 3:
                        return -1, z, r_eq0, r, r, r, 0.0      # scipy raises
                    release = res > 1e-8 * (1.0 + np.sqrt(grad @ grad))
                if release:
                    sat[S[int(np.argmin(lam_S))]] = False
                    continue
        viol = elastic & (r < -feas_tol)
        return polish_level(E, r_eq0, A, r0, n_elastic, row_scale, z, empty, empty, True,
                            sat.copy(), viol, True, rank_tol, 3, True)
    return 0, z, r_eq0, r, r, r, 0.0


@njit
def _nrm2(a, lo, n):
    s = 0.0
    for i in range(lo, lo + n):
        s += a[i] * a[i]
    return np.sqrt(s)


@njit
def nnls(C, b, maxiter):
    """``min ||C^T x - b||, x >= 0`` by Lawson and Hanson's algorithm NNLS, step by step
    as scipy's C translation (``scipy.optimize.nnls``, scipy 1.15+), the Householder and
    Givens steps written out (LAPACK's ``dlarfgp``, ``dlarf``, ``dlartgp``).

    Returns ``(x, rnorm, info)``; ``info`` 3: ``maxiter`` reached (scipy raises).
    """
    n, m = C.shape                       # A = C^T is m x n; column j of A is row j of C
    a = np.ascontiguousarray(C).ravel().copy()
    b = b.copy()
    x = np.zeros(n)
    w = np.zeros(n)
    zz = np.zeros(m)
    indices = np.arange(n)
    info = 1
    if m <= 0 or n <= 0:
        return x, 0.0, 2
    indz = 0
    iteration = 0
    izmax = 0
    jj = 0
    tau = 0.0
    pivot = 1.0
    done = False
    while indz < min(m, n) and not done:
        for i in range(indz, n):
            j = indices[i]
            s = 0.0
            for t in range(indz, m):
                s += a[t + j * m] * b[t]
            w[j] = s
        j = 0
        iz = 0
        while True:
            wmax = 0.0
            for k in range(indz, n):
                jk = indices[k]
                if w[jk] > wmax:
                    wmax = w[jk]
                    izmax = k
            if wmax <= 0.0:
                done = True
                break
            iz = izmax
            j = indices[iz]
            # dlarfgp on a[indz + j m :], length m - indz
            alpha = a[indz + j * m]
            xnorm = _nrm2(a, indz + 1 + j * m, m - indz - 1)
            if xnorm == 0.0:
                if alpha >= 0.0:
                    tau = 0.0
                else:
                    tau = 2.0
                    for t in range(indz + 1 + j * m, (j + 1) * m):
                        a[t] = 0.0
                    alpha = -alpha
            else:
                hi = max(abs(alpha), xnorm)
                lo = min(abs(alpha), xnorm)
                beta = hi * np.sqrt(1.0 + (lo / hi) ** 2)
                if alpha < 0.0:
                    beta = -beta
                save = alpha
                alpha = alpha + beta
                if beta < 0.0:
                    beta = -beta
                    tau = -alpha / beta
                else:
                    alpha = xnorm * (xnorm / alpha)
                    tau = alpha / beta
                    alpha = -alpha
                if abs(tau) <= 2.004168360008973e-292:
                    if save >= 0.0:
                        tau = 0.0
                    else:
                        tau = 2.0
                        for t in range(indz + 1 + j * m, (j + 1) * m):
                            a[t] = 0.0
                        beta = -save
                else:
                    inv = 1.0 / alpha
                    for t in range(indz + 1 + j * m, (j + 1) * m):
                        a[t] *= inv
                alpha = beta
            pivot = alpha
            unorm = _nrm2(a, j * m, indz) if indz > 0 else 0.0
            if (unorm + abs(pivot) * 0.01) - unorm > 0.0:
                zz[:] = b
                pivot2 = a[indz + j * m]
                a[indz + j * m] = 1.0
                _apply_reflector(a, indz + j * m, tau, zz, indz, m - indz)
                ztest = zz[indz] / pivot
                if ztest > 0.0:
                    break
                a[indz + j * m] = pivot2
            w[j] = 0.0
        if done:
            break
        b[:] = zz
        indices[iz] = indices[indz]
        indices[indz] = j
        indz += 1
        if indz < n:
            for k in range(indz, n):
                jk = indices[k]
                _apply_reflector(a, indz - 1 + j * m, tau, a, indz - 1 + jk * m, m - indz + 1)
        a[indz - 1 + j * m] = pivot
        for i in range(indz, m):
            a[j * m + i] = 0.0
        w[j] = 0.0
        jj = _back_solve(a, m, indices, indz, zz, jj)
        while True:
            iteration += 1
            if iteration >= maxiter:
                info = 3
                done = True
                break
            alpha = 2.0
            for ip in range(indz):
                k = indices[ip]
                if zz[ip] <= 0.0:
                    T = -x[k] / (zz[ip] - x[k])
                    if alpha > T:
                        alpha = T
                        jj = ip
            if alpha == 2.0:
                break
            for ip in range(indz):
                k = indices[ip]
                x[k] = x[k] + alpha * (zz[ip] - x[k])
            i = indices[jj]
            while True:
                x[i] = 0.0
                if jj != indz - 1:
                    jj += 1
                    for jr in range(jj, indz):
                        ii = indices[jr]
                        indices[jr - 1] = ii
                        f = a[jr - 1 + ii * m]
                        g = a[jr + ii * m]
                        if g == 0.0:
                            cc = 1.0 if f >= 0.0 else -1.0
                            ss = 0.0
                            rr = abs(f)
                        elif f == 0.0:
                            cc = 0.0
                            ss = 1.0 if g >= 0.0 else -1.0
                            rr = abs(g)
                        else:
                            hi = max(abs(f), abs(g))
                            lo = min(abs(f), abs(g))
                            rr = hi * np.sqrt(1.0 + (lo / hi) ** 2)
                            cc = f / rr
                            ss = g / rr
                        a[jr - 1 + ii * m] = rr
                        a[jr + ii * m] = 0.0
                        for k in range(n):
                            if k != ii:
                                tmp = a[jr - 1 + k * m]
                                a[jr - 1 + k * m] = cc * tmp + ss * a[jr + k * m]
                                a[jr + k * m] = -ss * tmp + cc * a[jr + k * m]
                        tmp = b[jr - 1]
                        b[jr - 1] = cc * tmp + ss * b[jr]
                        b[jr] = -ss * tmp + cc * b[jr]
                indz -= 1
                indices[indz] = i
                nobreak = False
                for jq in range(indz):
                    jj = jq
                    i = indices[jq]
                    if x[i] <= 0.0:
                        break
                    if jq == indz - 1:
                        nobreak = True
                if nobreak:
                    break
                if indz == 0:
                    break
            zz[:] = b
            jj = _back_solve(a, m, indices, indz, zz, jj)
        if done:
            break
        for k in range(indz):
            x[indices[k]] = zz[k]
    if indz < m:
        rnorm = _nrm2(b, indz, m - indz)
    else:
        rnorm = 0.0
    return x, rnorm, info


@njit
def _apply_reflector(v, v0, tau, c, c0, length):
    """``c[c0:c0+length] -= tau v (v^T c)`` with ``v = v[v0:v0+length]`` (dlarf, one column)."""
    if tau == 0.0:
        return
    s = 0.0
    for t in range(length):
        s += v[v0 + t] * c[c0 + t]
    s *= tau
    for t in range(length):
        c[c0 + t] -= s * v[v0 + t]


@njit
def _back_solve(a, m, indices, indz, zz, jj):
    """The permuted triangular solve of NNLS, in ``zz``; returns the last column used."""
    for k in range(indz):
        ip = indz - 1 - k
        if k != 0:
            for i in range(ip + 1):
                zz[i] = zz[i] - a[i + jj * m] * zz[ip + 1]
        jj = indices[ip]
        zz[ip] = zz[ip] / a[ip + jj * m]
    return jj
