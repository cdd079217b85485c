"""Primal-dual interior-point method of one level (paper section 2, appendix B).

The level is posed on the remaining variables ``z`` (``x = x0 + N z``):

* equality rows with residual ``r_eq = E z + r_eq0`` (least squares),
* inequality rows with value ``r = A z + r0`` that must satisfy ``r >= 0``.

Two kinds of inequality rows share one formulation, with slack ``w >= 0`` and
multiplier ``lam >= 0``, complementarity ``lam * w = sigma * mu``:

* the level's own rows are *elastic* (``gamma = 1``): ``r - w = v = -lam`` where
  ``v <= 0`` is the violation (the paper's ``v_I``, eqs. (3), (17));
* inactive rows of higher levels are *hard* (``gamma = 0``): ``r = w`` (eq. (18)).

The primal residual is ``r - w + gamma * lam``. Eliminating ``dw`` and ``dlam``
gives the weights ``d = lam / (w + gamma * lam)``: ``-v / (w - v)`` for elastic
rows, ``lam / w`` for hard rows, exactly the diagonal of ``C_l`` in (12).
Mehrotra's predictor-corrector (appendix B) uses one factorisation per Newton
iteration, with separate centring for the two groups.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .nullspace import lstsq_basic
from .polish import crossover_level, guessed_active_set, polish_level

__all__ = ["LevelIPMResult", "solve_level"]


@dataclass
class LevelIPMResult:
    z: np.ndarray          # step in the remaining variables
    r_eq: np.ndarray       # equality residuals at the end
    r: np.ndarray          # inequality values at the end
    w: np.ndarray          # slacks
    lam: np.ndarray        # multipliers (elastic rows: -violation)
    iterations: int
    kkt_norm: float
    converged: bool
    polished: bool = False
    form: str = ""         # the Newton form that finished the level (after a fallback)


def _max_step(x: np.ndarray, dx: np.ndarray) -> float:
    """Largest ``a`` with ``x + a dx >= 0`` (``x > 0``), ``inf`` when unbounded."""
    if x.size == 0:
        return np.inf
    worst = float(np.min(dx / x))
    return np.inf if worst >= 0.0 else -1.0 / worst


#: active-set steps of the crossover at the iteration cap
CROSSOVER_ROUNDS = 60

#: hard rows' starting multipliers, relative to the level's starting gradient
HARD_MULTIPLIER_START = 1e-2


def hard_multiplier_start(E: np.ndarray, r_eq0: np.ndarray, A: np.ndarray, r0: np.ndarray,
                          ne: int) -> float:
    """The hard rows' starting multiplier of the scaled start (``scaled_start``).

    :data:`HARD_MULTIPLIER_START` times the largest entry of the level's gradient at
    ``z = 0`` (the equality rows and the violated elastic rows); each hard row starts at
    the larger of this and its unit start.
    """
    g0 = A[:ne].T @ np.minimum(r0[:ne], 0.0)
    if E.shape[0]:
        g0 = g0 + E.T @ r_eq0
    return HARD_MULTIPLIER_START * float(np.max(np.abs(g0), initial=0.0))


def _keep_hard_rows(z: np.ndarray, A: np.ndarray, r0: np.ndarray, ne: int) -> np.ndarray:
    """``z`` shortened towards 0 so that no hard row ends below ``min(r0, 0)``."""
    if ne >= A.shape[0]:
        return z
    r = A[ne:] @ z + r0[ne:]
    lo = np.minimum(r0[ne:], 0.0)
    bad = r < lo
    if not bad.any():
        return z
    dr = r[bad] - r0[ne:][bad]
    return z * float(np.min((r0[ne:][bad] - lo[bad]) / -dr))


def solve_level(E, r_eq0, A, r0, n_elastic, row_scale, linear, options,
                fixed=None, guess=None, scaled_start: bool = False) -> LevelIPMResult:
    """Run the interior-point method of one level.

    Parameters
    ----------
    E : (me, nr) array
        Projected equality rows.
    r_eq0 : (me,) array
        Equality residuals ``E_orig x0 - e`` at the start point.
    A : (mi, nr) array
        Projected inequality rows (``r = A z + r0 >= 0``).
    r0 : (mi,) array
        Inequality values at the start point.
    n_elastic : int
        The first ``n_elastic`` rows are the level's own (elastic) rows, the
        others hard rows of higher levels.
    row_scale : (mi,) array
        Norm of each inequality row (scales the complementarity test).
    linear : NormalForm or LeastSquaresForm
        Newton-system solver.
    options : Options
    fixed : (ma, nr) array, optional
        Rows every step must leave unchanged (the Schur form's active rows);
        used by the active-set refinement.
    guess : tuple of two bool arrays, optional
        Warm start (:mod:`solver.warm_start`): masks of the rows guessed saturated
        and violated, tried by the active-set refinement before any iteration.
    scaled_start : bool
        Start the hard rows' multipliers at :data:`HARD_MULTIPLIER_START` times the
        level's starting gradient instead of 1 (the retry of a capped level).

    Returns
    -------
    LevelIPMResult
    """
    nr = E.shape[1]
    me = E.shape[0]
    mi = A.shape[0]
    ne = n_elastic  # rows [0, ne) are elastic, [ne, mi) hard
    z = np.zeros(nr)
    gamma = np.zeros(mi)
    gamma[:ne] = 1.0
    if me == 0 and mi and np.all(r0 >= 0.0):
        # every row already holds: z = 0 is optimal (f = 0), e.g. joint limits
        # that are not reached; no Newton iteration needed
        return LevelIPMResult(z=z, r_eq=r_eq0.copy(), r=r0.copy(), w=r0.copy(),
                              lam=np.zeros(mi), iterations=0, kkt_norm=0.0, converged=True)
    first_guess = True  # the plain least-squares step is still worth a try
    if guess is not None and options.polish and mi:
        # up to 20 active-set steps from the previous active set: on the humanoid
        # scenarios 9 in 10 accepted guesses need at most 10, and a failed guess
        # costs every round before the interior point runs (a cap of 40 doubled the
        # slowest push tick; 12 lost accepted guesses). Tried before the interior
        # point is set up: most warm-started levels need nothing else.
        pp = polish_level(E, r_eq0, A, r0, gamma, row_scale, z, None, None, options, fixed,
                          rounds=min(mi + 3, 20), guess=guess)
        if pp is not None:
            return LevelIPMResult(z=pp.z, r_eq=pp.r_eq, r=pp.r, w=pp.w, lam=pp.lam,
                                  iterations=0, kkt_norm=pp.kkt_norm, converged=True,
                                  polished=True)
        first_guess = bool(guess[0].any() or guess[1].any())  # else it was that step
    r_eq = r_eq0.copy()
    r = r0.copy()
    inv_s2 = np.ones(mi)
    inv_s2[:ne] = 1.0 / row_scale[:ne] ** 2

    # starting point: elastic rows are primal feasible by construction
    # (r = max(r,0) - max(-r,0)), shifted by a tenth of their norm; hard rows
    # start at their current value with unit multipliers (a weaker start for
    # them leaves the barrier too weak when the level pushes: measured on the
    # case set, 0.1 / 1 needs 451 iterations, 1 / 1 655, 1 / 0.1 fails cases).
    delta = np.maximum(row_scale, 1e-8)
    # slacks and multipliers share one buffer (one step-length test for both)
    wl = np.empty(2 * mi)
    w, lam = wl[:mi], wl[mi:]
    np.maximum(r, delta, out=w)
    w[:ne] = np.maximum(r[:ne], 0.0) + 0.1 * delta[:ne]
    lam[:] = delta
    if scaled_start and ne < mi:
        # hard rows balance the level's gradient at the optimum when its objective stays
        # positive: their multipliers start at a fraction of the starting gradient, in
        # the objective's units (badly scaled QPs, f ~ 1e7: level 2 of four
        # Maros-Meszaros problems takes 26-39 iterations from unit multipliers, 11-27
        # from this). A level that can be met has small multipliers at its optimum, and
        # this start costs it iterations: it is the retry of a capped level, not the rule
        lam[ne:] = np.maximum(delta[ne:], hard_multiplier_start(E, r_eq0, A, r0, ne))
    lam[:ne] = 0.1 * delta[:ne] + np.maximum(-r[:ne], 0.0)
    dwl = np.empty(2 * mi)
    dw, dlam = dwl[:mi], dwl[mi:]
    groups = [(lo, hi) for lo, hi in ((0, ne), (ne, mi)) if hi > lo]

    tol = options.tol
    tol_c = options.tol_complementarity
    ftb = options.fraction_to_boundary
    iterations = 0
    kkt = np.inf
    converged = False
    last_try = np.inf
    failed_guess = None
    has_fixed = fixed is not None and fixed.shape[0] > 0
    linear.begin(E, A)

    def direction(base, Kp, denom, d):
        """The Newton direction for the complementarity right-hand side ``base`` with the
        factorised weights ``d``: returns ``dz`` and ``t = A dz``; ``dlam``, ``dw`` in place."""
        q = base / denom
        q -= lam
        dz = linear.solve(r_eq, q, d)
        t = A @ dz
        np.divide(-(base + lam * t), denom, out=dlam)
        np.add(t, Kp, out=dw)
        dw[...] += gamma * dlam
        return dz, t

    def kkt_test():
        """Projected KKT residuals (25)/(26) and whether they pass the tolerances."""
        g_eq = E.T @ r_eq if me else np.zeros(nr)
        g_in = A.T @ lam
        Kx = g_eq - g_in
        stat = float(np.max(np.abs(Kx), initial=0.0))
        stat_scale = 1.0 + max(float(np.max(np.abs(g_eq), initial=0.0)),
                               float(np.max(np.abs(g_in), initial=0.0)))
        prim = float(np.max(np.abs(r - w + gamma * lam), initial=0.0))
        prim_scale = 1.0 + float(np.max(np.abs(r), initial=0.0))
        if has_fixed and prim <= tol * prim_scale and compn <= tol_c:
            # explicit active rows (Schur form): stationarity up to their multipliers
            lam_f = lstsq_basic(fixed.T, Kx, options.rank_tol)
            stat = float(np.max(np.abs(Kx - fixed.T @ lam_f), initial=0.0))
        ok = stat <= tol * stat_scale and prim <= tol * prim_scale and compn <= tol_c
        return max(stat, prim, compn), ok

    for it in range(options.max_iter + 1):
        comp = lam * w
        compn = float(np.max(comp * inv_s2)) if mi else 0.0
        if compn <= tol_c:  # the other residuals matter only once this one is small
            kkt, converged = kkt_test()
            if converged:
                break
        last = it == options.max_iter
        # a level of equalities only (besides the higher levels' rows) often leaves every
        # higher row inactive, e.g. contacts already held: try its plain least-squares
        # step before any Newton iteration (one round, no active-set steps)
        first = it == 0 and ne == 0 and me > 0 and first_guess
        # (a level of equalities alone is refined only at the cap, where its regularised
        # Newton steps can stop short of its tolerance: the Schur form on nearly dependent
        # active rows stalls at a stationarity of 4e-7, 2e-9 of its gradient; on rows of
        # norm 4e-3 beside 6e2 its regularisation of 1e-10 makes the steps converge
        # linearly, by a factor 0.6 per iteration, KKT 3.5e-10 after 20)
        attempt = options.polish and (mi or last) and (
            first or last or (compn < options.polish_trigger and compn < 0.1 * last_try))
        if attempt and not (first or last):
            # retrying an unchanged guess that failed before would only fail again
            current = np.concatenate(guessed_active_set(gamma, w, lam))
            attempt = failed_guess is None or not np.array_equal(current, failed_guess)
        if attempt:
            if not first:
                last_try = compn
            # at the iteration cap, let the refinement take more active-set steps. The
            # objective's rank in the guess's nullspace is decided against the length of
            # its rows (as the crossover does): near a degenerate optimum the projected
            # objective is flat to 1e-13 in some directions, and a relative rank rule
            # steps along them, breaks rows and ends at a vertex (the push's velocity
            # level, regressions/capped/push_velocity_level: every attempt failed so,
            # from iterates 1e-7 from the optimum with its exact active set)
            pp = polish_level(E, r_eq0, A, r0, gamma, row_scale, z, w, lam, options, fixed,
                              rounds=min(mi + 3, 30) if last else (1 if first else 3),
                              at_scale=True)
            if pp is None and last:
                # crossover: primal active-set steps with a ratio test, from the iterate
                # shortened to keep every hard row, finish the level exactly
                if ne < mi:
                    z_h = _keep_hard_rows(z, A, r0, ne)
                    pp = polish_level(E, r_eq0, A, r0, gamma, row_scale,
                                      z_h, w, lam, options, fixed,
                                      rounds=CROSSOVER_ROUNDS, ratio_test=True,
                                      at_scale=True)
                    if pp is None:
                        pp = crossover_level(E, r_eq0, A, r0, gamma, row_scale, z_h, options,
                                             fixed, rounds=CROSSOVER_ROUNDS)
                else:
                    # elastic rows only: an active-set method with a line search on the
                    # one-sided objective (the steps above cycle there)
                    pp = crossover_level(E, r_eq0, A, r0, gamma, row_scale, z, options,
                                         fixed, rounds=CROSSOVER_ROUNDS)
            if pp is not None:
                return LevelIPMResult(z=pp.z, r_eq=pp.r_eq, r=pp.r, w=pp.w, lam=pp.lam,
                                      iterations=iterations, kkt_norm=pp.kkt_norm,
                                      converged=True, polished=True, form=linear.name)
            if not (first or last):
                failed_guess = current
        if last:
            kkt, converged = kkt_test()
            break
        if it == 0 and ne < mi:
            # hard rows: Mehrotra's start (Nocedal & Wright, section 16.6): one affine-scaling
            # step from the start above (not an iteration: no step is taken; after the
            # first refinement attempt, which often needs no Newton step at all), then the hard
            # rows' slacks and multipliers at the magnitudes it asks for. A level pushing
            # against higher-level rows from unit multipliers spends its first iterations on
            # steps of 1e-3 and less (level 2 of ext_mm_qpcboei2: 39 iterations, 20 from this
            # start; on the case set it saves an iteration). For elastic rows it cost 9 %
            # more iterations on the case set: they keep the start above.
            Kp = r - w + gamma * lam
            denom = w + gamma * lam
            d0 = lam / denom
            linear.factor(d0)
            direction(lam * (Kp + w), Kp, denom, d0)
            if np.isfinite(dw).all() and np.isfinite(dlam).all():
                h = slice(ne, mi)
                w[h] = np.maximum(delta[h], np.abs(w[h] + dw[h]))
                lam[h] = np.maximum(delta[h], np.abs(lam[h] + dlam[h]))
                comp = lam * w
        iterations += 1
        Kp = r - w
        lamg = gamma * lam
        Kp += lamg
        denom = w + lamg
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            d = lam / denom
        if not np.isfinite(d).all():
            break  # weights beyond floating point: keep the last finite iterate, unconverged
        linear.factor(d)
        if has_fixed:  # explicit active rows (Schur form): correct their drift too
            linear.drift = fixed @ z

        # an iterate near the end of its floating-point range overflows here; the step
        # is then refused below (never taken), so the warnings would only be noise
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            # predictor (affine scaling, sigma = 0): (Kc + lam Kp) with Kc = comp
            base = lam * Kp
            base += comp
            dz, t = direction(base, Kp, denom, d)
            if mi:
                a_aff = min(1.0, _max_step(wl, dwl))
                wl_aff = wl + a_aff * dwl
                # one duality measure per group (paper (B6)); measured in row-normalised
                # units it cycled on a property-test problem with row norms up to 270
                comp_aff = wl_aff[:mi] * wl_aff[mi:]
                tau = np.empty(mi)
                for lo, hi in groups:
                    mu = float(comp[lo:hi].sum())
                    sigma = min((float(comp_aff[lo:hi].sum()) / mu) ** 3, 1.0) if mu > 0 else 0.0
                    tau[lo:hi] = sigma * mu / (hi - lo)
                # corrector: Kc = comp + dlam_aff dw_aff - sigma mu
                base += dlam * dw
                base -= tau
                dz, t = direction(base, Kp, denom, d)
                alpha = min(1.0, ftb * _max_step(wl, dwl))
            else:
                alpha = 1.0
        if not (np.isfinite(alpha) and np.isfinite(dz).all() and np.isfinite(dwl).all()):
            break  # a non-finite step is never taken: the level stays unconverged
        z += alpha * dz
        if me:
            r_eq += alpha * (E @ dz)
        r += alpha * t
        wl += alpha * dwl
    if mi == 0 and me and iterations and linear.name != "ls":
        # a level of equalities alone: its Newton step is one regularised normal-equations
        # solve, biased by the regularisation (on a consistent level the residual stays
        # at ~reg |e|, which the gradient test accepts: f = 4e-22 with nf and 4e-18 with
        # snf on the LIPM dynamics, exact 1e-31). Iterative refinement with the same
        # factorisation removes the bias; a step that does not lower the residual (an
        # inconsistent level at its optimum) is not taken.
        no_rows = np.zeros(0)
        for _ in range(2):
            if has_fixed:
                linear.drift = fixed @ z
            dz = linear.solve(r_eq, no_rows, no_rows)
            r_new = r_eq + E @ dz
            if not (np.isfinite(dz).all() and r_new @ r_new < 0.5 * (r_eq @ r_eq)):
                break
            z += dz
            r_eq = r_new
    if not converged and ne < mi:
        # an unconverged iterate may still violate hard rows (infeasible start):
        # shorten the step so that no higher level ends worse than it started
        z_kept = _keep_hard_rows(z, A, r0, ne)
        if z_kept is not z:
            z = z_kept
            r = A @ z + r0
            r_eq = E @ z + r_eq0
            w[ne:] = np.maximum(r[ne:], 0.0)
    return LevelIPMResult(z=z, r_eq=r_eq, r=r, w=w.copy(), lam=lam.copy(),
                          iterations=iterations, kkt_norm=kkt, converged=converged,
                          form=linear.name)
