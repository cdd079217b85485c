"""Compiled twin of :mod:`solver.ipm`: the interior-point method of one level (Mehrotra's
predictor-corrector, appendix B), with the refinement attempts, the crossover at the cap
and the iterative refinement of an equality-only level; and :func:`retry_level`
(:func:`solver.nipm._retry_level`).

Options come as one float array ``opt`` (see :data:`OPT`): ``tol, tol_complementarity,
activation_threshold, rank_tol, regularization, fraction_to_boundary, polish_trigger,
max_iter, polish``.

:func:`solve_level` returns ``(status, z, r_eq, r, w, lam, iterations, kkt, converged,
form)``: ``status`` 0 done, -1 the refinement needs NNLS, -2 the normal equations did not
factorise (both: the caller falls back to the numpy solver); ``form`` the Newton form that
finished the level, -1 none (the trivial level, an accepted warm guess: the caller's).
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .blas import mv
from .jit_newton_system import LS, NF, begin, factor, solve
from .jit_polish import crossover_level, guessed_active_set, max_nan, polish_level

OPT_TOL, OPT_TOL_C, OPT_XI, OPT_RANK_TOL, OPT_REG, OPT_FTB, OPT_TRIGGER, OPT_MAX_ITER, \
    OPT_POLISH, OPT_MULT = range(10)
OPT = ("tol", "tol_complementarity", "activation_threshold", "rank_tol", "regularization",
       "fraction_to_boundary", "polish_trigger", "max_iter", "polish", "multipliers")

#: active-set steps of the crossover at the iteration cap (solver.ipm)
CROSSOVER_ROUNDS = 60
#: hard rows' starting multipliers, relative to the level's starting gradient (solver.ipm)
HARD_MULTIPLIER_START = 1e-2
#: see solver.nipm.STALL_KKT
STALL_KKT = 1e-6


@njit
def _max_step(x, dx):
    if x.size == 0:
        return np.inf
    worst = np.inf
    for i in range(x.size):
        worst = min(worst, dx[i] / x[i])
    return np.inf if worst >= 0.0 else -1.0 / worst


@njit
def _keep_hard_rows(z, A, r0, ne):
    """``(z shortened, changed)``: no hard row ends below ``min(r0, 0)``."""
    mi = A.shape[0]
    if ne >= mi:
        return z, False
    r = mv(A[ne:], z) + r0[ne:]
    worst = np.inf
    bad = False
    for j in range(mi - ne):
        lo = min(r0[ne + j], 0.0)
        if r[j] < lo:
            bad = True
            dr = r[j] - r0[ne + j]
            worst = min(worst, (r0[ne + j] - lo) / -dr)
    if not bad:
        return z, False
    return z * worst, True


@njit
def _all_finite(a):
    for v in a:
        if not np.isfinite(v):
            return False
    return True


@njit
def _amax(a):
    m = 0.0
    for v in a:
        m = max(m, abs(v))
    return m


@njit(inline="always")   # twice per Newton iteration: its 17 arrays taken once
def _direction(form, E, A, At, Et, fac, r_eq, lam, gamma, base, Kp, denom, dw, dlam, q):
    """The Newton direction for the complementarity right-hand side ``base``: ``dz``, ``t``;
    ``dw``, ``dlam`` in place (ipm.solve_level's ``direction``; ``q`` a work array)."""
    for i in range(lam.size):
        q[i] = base[i] / denom[i] - lam[i]
    dz = solve(form, E, A, At, Et, fac, r_eq, q)
    t = mv(A, dz)
    mi = lam.size
    for i in range(mi):
        dlam[i] = -(base[i] + lam[i] * t[i]) / denom[i]
        dw[i] = t[i] + Kp[i]
        dw[i] += gamma[i] * dlam[i]
    return dz, t


@njit
def _kkt_test(E, A, At, Et, r_eq, r, w, lam, gamma, compn, tol, tol_c):
    nr = A.shape[1]
    me = E.shape[0]
    g_eq = mv(Et, r_eq) if me else np.zeros(nr)
    g_in = mv(At, lam) if A.shape[0] else np.zeros(nr)
    Kx = g_eq - g_in
    stat = _amax(Kx)
    stat_scale = 1.0 + max(_amax(g_eq), _amax(g_in))
    prim = _amax(r - w + gamma * lam)
    prim_scale = 1.0 + _amax(r)
    ok = stat <= tol * stat_scale and prim <= tol * prim_scale and compn <= tol_c
    return max(stat, prim, compn), ok


@njit
def hard_multiplier_start(E, r_eq0, A, r0, ne):
    """:func:`solver.ipm.hard_multiplier_start`."""
    nr = A.shape[1]
    g0 = np.ascontiguousarray(A[:ne].T) @ np.minimum(r0[:ne], 0.0) if ne else np.zeros(nr)
    if E.shape[0]:
        g0 += np.ascontiguousarray(E.T) @ r_eq0
    return HARD_MULTIPLIER_START * _amax(g0)


@njit
def solve_level(E, r_eq0, A, r0, ne, row_scale, form, opt, has_guess, sat_guess,
                viol_guess, scaled_start):
    """:func:`solver.ipm.solve_level` (no explicit active rows: nf or ls)."""
    nr = E.shape[1]
    me = E.shape[0]
    mi = A.shape[0]
    tol, tol_c, rank_tol = opt[OPT_TOL], opt[OPT_TOL_C], opt[OPT_RANK_TOL]
    reg, ftb, trigger = opt[OPT_REG], opt[OPT_FTB], opt[OPT_TRIGGER]
    max_iter = int(opt[OPT_MAX_ITER])
    polish = opt[OPT_POLISH] != 0.0
    z = np.zeros(nr)
    gamma = np.zeros(mi)
    gamma[:ne] = 1.0
    if me == 0 and mi and np.all(r0 >= 0.0):
        return 0, z, r_eq0.copy(), r0.copy(), r0.copy(), np.zeros(mi), 0, 0.0, True, -1
    first_guess = True
    empty = np.zeros(0)
    if has_guess and polish and mi:
        st, pz, pre, pr, pw, pl, pk = polish_level(
            E, r_eq0, A, r0, ne, row_scale, z, empty, empty, True, sat_guess, viol_guess,
            True, rank_tol, min(mi + 3, 20), False)
        if st < 0:
            return -1, z, r_eq0.copy(), r0.copy(), r0.copy(), r0.copy(), 0, 0.0, False, -1
        if st == 1:
            return 0, pz, pre, pr, pw, pl, 0, pk, True, -1
        first_guess = sat_guess.any() or viol_guess.any()
    r_eq = r_eq0.copy()
    r = r0.copy()
    inv_s2 = np.ones(mi)
    for i in range(ne):
        inv_s2[i] = 1.0 / row_scale[i] ** 2
    delta = np.maximum(row_scale, 1e-8)
    wl = np.empty(2 * mi)
    w = wl[:mi]
    lam = wl[mi:]
    for i in range(mi):
        w[i] = max(r[i], delta[i])
    for i in range(ne):
        w[i] = max(r[i], 0.0) + 0.1 * delta[i]
    lam[:] = delta
    if scaled_start and ne < mi:
        start = hard_multiplier_start(E, r_eq0, A, r0, ne)
        for i in range(ne, mi):
            lam[i] = max(delta[i], start)
    for i in range(ne):
        lam[i] = 0.1 * delta[i] + max(-r[i], 0.0)
    dwl = np.empty(2 * mi)
    dw = dwl[:mi]
    dlam = dwl[mi:]
    iterations = 0
    kkt = np.inf
    converged = False
    last_try = np.inf
    has_failed = False
    failed_guess = np.zeros(2 * mi, np.bool_)
    EtE = begin(form, E)
    At = A.T          # (Fortran order: the product kernels numpy's ``A.T @ v`` takes)
    Et = E.T
    fac = (np.zeros((0, 0)), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), 0, 0)
    # work arrays of the iterations (elementwise steps written as loops: no temporaries)
    comp = np.empty(mi)
    Kp = np.empty(mi)
    denom = np.empty(mi)
    d = np.empty(mi)
    base = np.empty(mi)
    q = np.empty(mi)
    comp_aff = np.empty(mi)
    tau = np.empty(mi)
    Ec = np.ascontiguousarray(E)
    compn = 0.0
    for it in range(max_iter + 1):
        for i in range(mi):
            comp[i] = lam[i] * w[i]
        compn = max_nan(comp, inv_s2, False) if mi else 0.0
        if compn <= tol_c:
            kkt, converged = _kkt_test(E, A, At, Et, r_eq, r, w, lam, gamma, compn, tol, tol_c)
            if converged:
                break
        last = it == max_iter
        first = it == 0 and ne == 0 and me > 0 and first_guess
        # (a level of equalities alone is refined at the cap only, see solver.ipm)
        attempt = polish and (mi > 0 or last) and (first or last or (compn < trigger
                                                                     and compn < 0.1 * last_try))
        current = failed_guess
        if attempt and not (first or last):
            gs, gv = guessed_active_set(ne, w, lam)
            current = np.concatenate((gs, gv))
            attempt = (not has_failed) or np.any(current != failed_guess)
        if attempt:
            if not first:
                last_try = compn
            rounds = min(mi + 3, 30) if last else (1 if first else 3)
            # (the objective's rank against its rows' length: see solver.ipm)
            st, pz, pre, pr, pw, pl, pk = polish_level(
                E, r_eq0, A, r0, ne, row_scale, z, w, lam, False, sat_guess, viol_guess,
                False, rank_tol, rounds, True)
            if st < 0:
                return -1, z, r_eq, r, w.copy(), lam.copy(), iterations, kkt, False, form
            if st == 0 and last:
                zk = z
                if ne < mi:
                    zk, _ = _keep_hard_rows(z, A, r0, ne)
                    st, pz, pre, pr, pw, pl, pk = polish_level(
                        E, r_eq0, A, r0, ne, row_scale, zk, w, lam, False, sat_guess,
                        viol_guess, True, rank_tol, CROSSOVER_ROUNDS, True)
                if st == 0:
                    st, pz, pre, pr, pw, pl, pk = crossover_level(
                        E, r_eq0, A, r0, ne, row_scale, zk, rank_tol, CROSSOVER_ROUNDS)
                if st < 0:
                    return -1, z, r_eq, r, w.copy(), lam.copy(), iterations, kkt, False, form
            if st == 1:
                return 0, pz, pre, pr, pw, pl, iterations, pk, True, form
            if not (first or last):
                failed_guess = current
                has_failed = True
        if last:
            kkt, converged = _kkt_test(E, A, At, Et, r_eq, r, w, lam, gamma, compn, tol, tol_c)
            break
        if it == 0 and ne < mi:
            # Mehrotra's start of the hard rows (see solver.ipm.solve_level)
            for i in range(mi):
                lg = gamma[i] * lam[i]
                Kp[i] = r[i] - w[i] + lg
                denom[i] = w[i] + lg
                d[i] = lam[i] / denom[i]
                base[i] = lam[i] * (Kp[i] + w[i])
            fac = factor(form, E, A, EtE, d, reg, rank_tol)
            if fac[5] != 0:
                return -2, z, r_eq, r, w.copy(), lam.copy(), iterations, kkt, False, form
            _direction(form, E, A, At, Et, fac, r_eq, lam, gamma, base, Kp, denom, dw, dlam, q)
            if _all_finite(dw) and _all_finite(dlam):
                for i in range(ne, mi):
                    w[i] = max(delta[i], abs(w[i] + dw[i]))
                    lam[i] = max(delta[i], abs(lam[i] + dlam[i]))
                for i in range(mi):
                    comp[i] = lam[i] * w[i]
        iterations += 1
        for i in range(mi):
            lg = gamma[i] * lam[i]
            Kp[i] = r[i] - w[i] + lg
            denom[i] = w[i] + lg
            d[i] = lam[i] / denom[i]
        if not _all_finite(d):
            break
        fac = factor(form, E, A, EtE, d, reg, rank_tol)
        if fac[5] != 0:
            return -2, z, r_eq, r, w.copy(), lam.copy(), iterations, kkt, False, form
        for i in range(mi):
            base[i] = lam[i] * Kp[i] + comp[i]
        dz, t = _direction(form, E, A, At, Et, fac, r_eq, lam, gamma, base, Kp, denom, dw, dlam,
                           q)
        if mi:
            a_aff = min(1.0, _max_step(wl, dwl))
            for i in range(mi):
                comp_aff[i] = (wl[i] + a_aff * dwl[i]) * (wl[mi + i] + a_aff * dwl[mi + i])
            for g in range(2):
                lo = 0 if g == 0 else ne
                hi = ne if g == 0 else mi
                if hi <= lo:
                    continue
                mu = comp[lo:hi].sum()
                sigma = min((comp_aff[lo:hi].sum() / mu) ** 3, 1.0) if mu > 0 else 0.0
                tau[lo:hi] = sigma * mu / (hi - lo)
            for i in range(mi):
                base[i] = base[i] + dlam[i] * dw[i] - tau[i]
            dz, t = _direction(form, E, A, At, Et, fac, r_eq, lam, gamma, base, Kp, denom, dw,
                               dlam, q)
            alpha = min(1.0, ftb * _max_step(wl, dwl))
        else:
            alpha = 1.0
        if not (np.isfinite(alpha) and _all_finite(dz) and _all_finite(dwl)):
            break
        for i in range(nr):
            z[i] += alpha * dz[i]
        if me:
            Edz = mv(Ec, dz)
            for i in range(me):
                r_eq[i] += alpha * Edz[i]
        for i in range(mi):
            r[i] += alpha * t[i]
        for i in range(2 * mi):
            wl[i] += alpha * dwl[i]
    if mi == 0 and me and iterations and form != LS:
        # iterative refinement of an equality-only level (see solver.ipm.solve_level)
        for _ in range(2):
            dz = solve(form, E, A, At, Et, fac, r_eq, empty)
            r_new = r_eq + mv(Ec, dz)
            if not (_all_finite(dz) and r_new @ r_new < 0.5 * (r_eq @ r_eq)):
                break
            z += dz
            r_eq = r_new
    if not converged and ne < mi:
        z_kept, changed = _keep_hard_rows(z, A, r0, ne)
        if changed:
            z = z_kept
            r = A @ z + r0
            r_eq = mv(Ec, z) + r_eq0 if me else r_eq0.copy()
            for i in range(ne, mi):
                w[i] = max(r[i], 0.0)
    return 0, z, r_eq, r, w.copy(), lam.copy(), iterations, kkt, converged, form


@njit(inline="always")   # one caller: see solver.jit, "What the first compile costs"
def retry_level(E, r_eq0, A, r0, ne, row_scale, form, opt, has_guess, sat_guess,
                viol_guess):
    """:func:`solver.ipm.solve_level` then, at the cap with refinement on, the retry of
    :func:`solver.nipm._retry_level` (the least-squares form when the normal form stalled
    near the optimum, else the scaled start)."""
    res = solve_level(E, r_eq0, A, r0, ne, row_scale, form, opt, has_guess, sat_guess,
                      viol_guess, False)
    if res[0] != 0 or res[8] or opt[OPT_POLISH] == 0.0:
        return res
    # the guess failed the first time: not tried again; no retry that repeats the first
    # run exactly (a scaled start that raises no hard row's multiplier)
    if res[7] < STALL_KKT and form == NF:
        again = solve_level(E, r_eq0, A, r0, ne, row_scale, LS, opt, False, sat_guess,
                            viol_guess, False)
    else:
        mi = A.shape[0]
        if ne >= mi:
            return res
        unit = np.inf
        for i in range(ne, mi):
            unit = min(unit, max(row_scale[i], 1e-8))
        if not hard_multiplier_start(E, r_eq0, A, r0, ne) > unit:
            return res
        again = solve_level(E, r_eq0, A, r0, ne, row_scale, form, opt, False, sat_guess,
                            viol_guess, True)
    if again[0] != 0:
        return again
    st, z, r_eq, r, w, lam, its, kkt, conv, f = again
    its += res[6]
    if conv or kkt < res[7]:
        return st, z, r_eq, r, w, lam, its, kkt, conv, f
    return res
