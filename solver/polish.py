"""Active-set refinement of an interior point (an addition to the paper).

Near the end of a level's interior-point iterations the slack / multiplier
pairs already tell which rows act: hard rows with ``w < lam`` are saturated,
elastic rows with ``lam > w`` are violated. Given that guess, the level's
problem is an equality-constrained least-squares problem

    ``min ||E z + r_eq0||^2 + ||A_V z + r0_V||^2  s.t.  A_S z + r0_S = 0``

solved exactly, as the minimum-norm correction of the current point, through one
column-pivoted QR of the saturated rows (their independent subset, an orthonormal
basis of their nullspace, their multipliers). The candidate is accepted only if it
satisfies every KKT condition of the level's convex problem (primal feasibility of
all other rows, stationarity with the one-sided gradient of the violated rows, and
non-negative multipliers of the saturated rows); it is then the level's exact
optimum, to rounding. Otherwise primal active-set steps follow for a few rounds, and
then the interior-point iterations go on. The same steps start from the previous
problem's active set in a warm start (:mod:`solver.warm_start`).

Why: with saturated rows the IPM's normal equations grow weights ``lam / w``
without bound and the stationarity residual stalls well above ``1e-12`` (the
failure mode of the C++ reference on problems where lower levels push against
higher-level bounds). The refined point does not depend on those weights and
lets the level stop as soon as its active set is identified.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from scipy.linalg import lapack

from .nullspace import lstsq_min_norm, lstsq_min_norm_at_scale, upper_solve, widest_column

__all__ = ["PolishedPoint", "polish_level"]


@dataclass
class PolishedPoint:
    z: np.ndarray
    r_eq: np.ndarray
    r: np.ndarray
    w: np.ndarray
    lam: np.ndarray
    kkt_norm: float


def _nonnegative_multipliers(C: np.ndarray, grad: np.ndarray, lam: np.ndarray,
                             fixed: np.ndarray | None = None) -> bool:
    """Set ``lam`` to non-negative multipliers with ``C^T lam = grad`` if they exist.

    Dependent saturated rows (more of them than free directions) have many
    multiplier vectors; the basic one from the QR may be negative where a
    non-negative one exists. NNLS finds it, or proves there is none. With ``fixed``
    rows (free multipliers, the Schur form's active rows) the equations are taken on
    the orthogonal complement of their span: ``C^T lam = grad`` up to ``fixed^T mu``.
    (Without this, the Schur form released such a row, broke it, took it back, and
    cycled until the cap.)
    """
    Ct = C.T
    if fixed is not None and fixed.shape[0]:
        q, rr, _ = scipy.linalg.qr(fixed.T, mode="economic", pivoting=True)
        d = np.abs(np.diag(rr))
        q = q[:, : int(np.count_nonzero(d > 1e-10 * d[0]))] if d.size and d[0] > 0 else q[:, :0]
        Ct = Ct - q @ (q.T @ Ct)
        grad = grad - q @ (q.T @ grad)
    sol, res = scipy.optimize.nnls(Ct, grad, maxiter=20 * C.shape[0])
    if res > 1e-8 * (1.0 + float(np.linalg.norm(grad))):
        return False
    lam[:] = sol
    return True


def _on_bound(r: np.ndarray, r0: np.ndarray, feas_tol: np.ndarray) -> np.ndarray:
    """Which saturated rows (values ``r``, at the start ``r0``) are on their bound, so that
    they may carry a multiplier: within ``feas_tol`` of 0, or, for a row that started
    beyond its bound (``r0 < 0``: a higher level's violation below the activation
    threshold), of its value at the start, the bound it must keep.

    (Three hard rows in two variables, one of them 2.2e-9 beyond its bound at the start
    and the three contradicting each other by as much: the point where the row kept its
    start value is the level's optimum, but with the row counted off its bound the
    non-negative multipliers were not found, the refinement released rows and cycled,
    and which of the three the QR pivoted on, a choice of rounding noise in
    multipliers of 1e70, decided whether the level ended at the cap:
    ``tests/data/regressions/capped/schur_dependent_saturated`` with ls.)
    """
    return (np.abs(r) <= feas_tol) | ((r0 < 0.0) & (np.abs(r - r0) <= feas_tol))


class _GuessedRows:
    """One column-pivoted QR of the rows a guess enforces, transposed:
    ``(D C)^T P = Q R``, with ``D`` the row scaling that sets the pivoting priority.

    The pivots are a maximal independent subset of the rows (highest priority
    first), ``Q``'s last columns an orthonormal basis of their nullspace, and ``R``
    gives their multipliers: one factorisation serves the whole round.
    """

    def __init__(self, C: np.ndarray, norms: np.ndarray, priority: np.ndarray | None,
                 rank_tol: float):
        ok = None  # all rows (the common case), else the indices of the nonzero ones
        if norms.min() <= 0.0:
            ok = (norms > 0).nonzero()[0]
            if ok.size:
                C, norms = C[ok], norms[ok]
            else:  # only zero rows: nothing to enforce (Q = I)
                ok = np.zeros(1, dtype=int)
                C, norms = C[:1], np.full(1, np.inf)
        d = 1.0 / norms
        if priority is not None and d.size > 1:
            p = priority if ok is None else priority[ok]
            order = np.argsort(np.argsort(p, kind="stable"), kind="stable")  # as the twin
            d *= 1.0 + order / d.size      # weights in [1, 2) after normalising; 0 = lowest
        self.qr, jpvt, self.tau, _, info = lapack.dgeqp3((C * d[:, None]).T)
        if info != 0:  # pragma: no cover - LAPACK argument error
            raise RuntimeError(f"dgeqp3 failed with info={info}")
        k = self.tau.size
        diag = np.abs(self.qr.diagonal()[:k])
        self.rank = int(np.count_nonzero(diag > rank_tol * diag[0])) if k and diag[0] > 0 else 0
        piv = jpvt[: self.rank] - 1
        self.rows = piv if ok is None else ok[piv]  # the independent rows, in pivot order
        self.d = d[piv]

    def _q(self, B: np.ndarray, trans: bool) -> np.ndarray:
        """``Q^T B`` (``trans``) or ``Q B`` for ``B`` with one row per variable."""
        out, _, info = lapack.dormqr("L", "T" if trans else "N", self.qr[:, : self.tau.size],
                                     self.tau, B, max(1, 64 * B.shape[1]))
        return out

    def step(self, O: np.ndarray, o: np.ndarray, c: np.ndarray, rank_tol: float,
             scale: float = 0.0) -> np.ndarray:
        """The minimum-norm ``dz`` with ``C_rows dz = c_rows`` minimising ``||O dz + o||``;
        ``scale`` > 0: the least-squares part's rank decided against it
        (:func:`solver.nullspace.lstsq_min_norm_at_scale`)."""
        r = self.rank
        # Q^T dz = [p; y]: p fixed by the rows, y free (orthonormal nullspace coordinates)
        p = upper_solve(self.qr[:r, :r], self.d * c[self.rows], trans=True) if r else np.zeros(0)
        py = np.zeros(self.qr.shape[0])
        py[:r] = p
        if O.shape[0] and py.size > r:
            Wt = self._q(np.asfortranarray(O.T), trans=True)  # (O Q)^T
            py[r:] = lstsq_min_norm_at_scale(Wt[r:].T, -(o + Wt[:r].T @ p), rank_tol, scale)
        return self._q(py[:, None], trans=False)[:, 0]

    def multipliers(self, grad: np.ndarray) -> np.ndarray:
        """Least-squares ``lam`` of ``C_rows^T lam = grad`` (one per independent row)."""
        r = self.rank
        qtg = self._q(grad[:, None].astype(float), trans=True)[:r, 0]
        return self.d * upper_solve(self.qr[:r, :r], qtg)


#: stationarity allowance for rounding, relative to the size of the terms that make up
#: the residuals the gradient is formed from (a multiple of the machine epsilon)
STAT_ROUNDING = 64 * np.finfo(float).eps


def _rounding(E, r_eq0, A_V, r0_V, z) -> float:
    """Rounding level of the one-sided gradient ``E^T r_eq + A_V^T min(r_V, 0)`` at ``z``.

    Each residual ``r = a z + r0`` carries an error of order ``eps (|a| |z| + |r0|)``, and
    the gradient ``|a|^T`` times that: on an ill-conditioned level far from its start
    (violated rows of norm 1e-2 beside one of norm 1e3, ``|z|`` = 9e3) this is 8e-7,
    while the gradient's own terms are 7e-2 (their 1e-8 share is 7e-10), so the exact
    optimum of the right active set failed the check and the level ran into the cap.
    """
    az = np.abs(z)
    out = 0.0
    for M, m0 in ((E, r_eq0), (A_V, r0_V)):
        if M.shape[0]:
            aM = np.abs(M)
            out = max(out, float(np.max(aM.T @ (aM @ az + np.abs(m0)), initial=0.0)))
    return STAT_ROUNDING * out


#: a candidate whose row terms ``|a| |z|`` exceed the rows' values at the start by this
#: factor has drifted along the level's optimal set (see :func:`_far_from_start`)
FAR_FROM_START = 1e3


def _far_from_start(A, r0, z) -> bool:
    """Whether ``z`` went far along directions the level's objective does not see.

    A level whose optimal set is unbounded (a satisfied one-sided row, nothing else in
    its direction) has its central path, and the interior point, run off along it: the
    row's multiplier tends to 0 and the centring asks for ever larger slacks (level 1 of
    a degenerate property-test problem ended at ``|z|`` = 5.6e10 with its rows' values
    at the start below 3e2; another at 2e8). The point is optimal, but every row of the
    lower levels then cancels ten digits: a hard row ended violated by 1e-5 of its norm,
    and the next level's IPM, started 1e8 away from its optimum, ran into the cap with
    its objective 1e9 times too large.
    """
    if not A.shape[0]:
        return False
    return float(np.max(np.abs(A) @ np.abs(z))) > FAR_FROM_START * (1.0 + float(np.max(np.abs(r0))))


#: active-set rounds of :func:`_toward_start`
TOWARD_START_ROUNDS = 10


def _toward_start(E, r_eq0, A, r0, gamma, row_scale, z, z0, O, V, S, fixed, sat, viol,
                  options) -> PolishedPoint | None:
    """The accepted point ``z`` moved back towards the level's start, within its optimal set.

    The same active set solved from the start (``z = 0``, the minimum-norm solution) has
    the same residuals on the level's rows: every point between the two is optimal for the
    guess. The point moves towards it as far as the rows outside the guess allow (a ratio
    test); a row that blocks is held on its bound and the nearest point is solved again
    (a primal active-set method for the point of the optimal set nearest the start, a few
    rounds). The end point is checked again (one round of :func:`polish_level`) and
    returned when it passed and is nearer the start.
    """
    nf = 0 if fixed is None else fixed.shape[0]
    o0 = np.concatenate((r_eq0, r0[V])) if V.size else r_eq0
    free = ~(sat | viol)
    hold = np.zeros(A.shape[0], dtype=bool)
    a_norm = np.sqrt(np.einsum("ij,ij->i", A, A))
    z_cur = z
    for _ in range(TOWARD_START_ROUNDS):
        H = np.concatenate((S, hold.nonzero()[0]))
        if nf or H.size:
            C, c, norms = A[H], -r0[H], a_norm[H]
            if nf:
                C = np.vstack((fixed, C))
                c = np.concatenate((fixed @ z0, c))
                norms = np.concatenate((np.sqrt(np.einsum("ij,ij->i", fixed, fixed)), norms))
            z_near = _GuessedRows(C, norms, None, options.rank_tol).step(O, o0, c, options.rank_tol)
        elif O.shape[0]:
            z_near = lstsq_min_norm(O, -o0, options.rank_tol)
        else:
            z_near = np.zeros_like(z)
        d = z_near - z_cur
        if not np.isfinite(d).all():
            return None
        r = A @ z_cur + r0
        s = A @ d
        block = (free & ~hold & (s < 0.0)).nonzero()[0]
        t = 1.0
        if block.size:
            tb = np.maximum(r[block], 0.0) / -s[block]
            t = min(1.0, float(np.min(tb)))
        z_cur = z_near if t >= 1.0 else z_cur + t * d  # (no cancellation at the end)
        if t >= 1.0:
            break
        hold[block[tb <= t + 1e-12]] = True
    if z_cur is z:
        return None
    near = polish_level(E, r_eq0, A, r0, gamma, row_scale, z_cur, None, None, options, fixed,
                        rounds=1, guess=(sat.copy(), viol.copy()), ratio_test=False,
                        near_start=False)
    if near is not None and np.abs(near.z).max() < np.abs(z).max():
        return near
    return None


def guessed_active_set(gamma: np.ndarray, w: np.ndarray, lam: np.ndarray):
    """The active set an interior point suggests: ``(saturated, violated)`` masks.

    Hard rows count as saturated only when clearly so (degenerate rows, whose slack
    and multiplier vanish together, stay inequalities); elastic rows are violated
    when their multiplier (the violation) exceeds their slack.
    """
    elastic = gamma > 0.0
    return ~elastic & (w < 1e-2 * lam), elastic & (lam > w)


#: pivoting priority added to saturated rows a step pushed past their bound (the
#: confidences ``log10(lam / w)`` lie within +-600)
FIRST_PRIORITY = 1e4


def polish_level(E, r_eq0, A, r0, gamma, row_scale, z0, w, lam, options,
                 fixed=None, rounds: int = 3, guess=None,
                 ratio_test: bool | None = None, near_start: bool = True,
                 at_scale: bool = False) -> PolishedPoint | None:
    """Try to turn an interior point into the exact optimum of the level.

    Parameters are those of :func:`solver.ipm.solve_level` plus the current
    point ``z0``, slacks ``w`` and multipliers ``lam`` (not needed with a ``guess``);
    ``fixed`` rows must not
    change (explicit active rows of the Schur form). ``rounds`` bounds the primal
    active-set steps taken from the guess: rows the candidate breaks join it,
    violated rows it satisfies leave it, a saturated row with a negative
    multiplier is released. ``guess``, masks ``(saturated, violated)``, replaces the
    guess read off ``w`` and ``lam`` (a warm start); the steps from it then add broken
    rows by a ratio test from the last point that kept them all: the first row to
    block, with the rows that block at the same point. ``ratio_test`` (default: with a
    ``guess``) takes those steps without one too; ``z0`` must then keep every hard row
    (the crossover at the iteration cap). ``at_scale``: the objective's rank in the
    guess's nullspace decided against the objective rows' length (as the crossover's
    steps, :func:`crossover_level`). Returns None when no candidate passed the KKT check.
    """
    elastic = gamma > 0.0
    hard_row = ~elastic
    if ratio_test is None:
        ratio_test = guess is not None
    if guess is None:
        sat, viol = guessed_active_set(gamma, w, lam)
    else:
        sat, viol = guess[0] & hard_row, guess[1] & elastic
    feas_tol = 1e-9 * (row_scale + np.abs(r0))
    neg_tol = -feas_tol
    if ratio_test and guess is None:
        # a primal active-set method from z0: only rows on their bound there start
        # in the working set (an unconverged interior point calls every row saturated)
        sat &= A @ z0 + r0 <= feas_tol
    nf = 0 if fixed is None else fixed.shape[0]
    confidence = (None if guess is not None
                  else np.log10(np.maximum(lam, 1e-300) / np.maximum(w, 1e-300)))
    z_cur, r_cur = z0, A @ z0 + r0  # the last point that keeps every hard row
    a_norm = np.sqrt(np.einsum("ij,ij->i", A, A))
    first = None  # saturated rows a step pushed past their bound: pivoted first from then on
    for _ in range(rounds):
        S = sat.nonzero()[0]
        V = viol.nonzero()[0]
        O = np.vstack((E, A[V])) if V.size else E
        o = O @ z_cur + (np.concatenate((r_eq0, r0[V])) if V.size else r_eq0)
        rows = None
        if nf or S.size:
            # more saturated rows than directions (many bounds): an independent subset
            # is enforced, the most clearly saturated first; the others are checked below
            C, c, norms = A[S], -r_cur[S], a_norm[S]
            prio = None if confidence is None else confidence[S]  # none from a warm guess
            if first is not None:
                prio = first[S] if prio is None else prio + first[S]
            if nf:  # explicit active rows first, and unmoved
                C = np.vstack((fixed, C))
                c = np.concatenate((fixed @ (z0 - z_cur), c))
                norms = np.concatenate((np.sqrt(np.einsum("ij,ij->i", fixed, fixed)), norms))
                prio = np.concatenate((np.full(nf, np.inf), np.zeros(S.size) if prio is None else prio))
            rows = _GuessedRows(C, norms, prio, options.rank_tol)
            z = z_cur + rows.step(O, o, c, options.rank_tol,
                                  widest_column(O) if at_scale else 0.0)
        elif O.shape[0]:
            z = z_cur + lstsq_min_norm(O, -o, options.rank_tol)
        else:
            z = z_cur.copy()
        r = A @ z + r0
        # KKT check of the level's convex problem; on failure, one active-set step
        broken = (r < neg_tol) & ~(sat | viol)
        if rows is not None and rows.rank == A.shape[1] and (broken & hard_row).any():
            # the enforced rows fix every remaining variable and that vertex breaks a
            # hard row: a wrong guess. The steps from here hop between vertices (the
            # pivoted subset trades one row per round), which ended accepted in none of
            # the case set's, nor the push's refinements (on the push of hierarchy B
            # they were 390 of 1775 rounds, the slowest ticks'): the IPM takes over
            return None
        if broken.any():  # rows outside the guess must hold: they join it
            viol |= broken & elastic
            hard = broken & hard_row
            held = hard & (r_cur >= neg_tol)
            if ratio_test and held.any():
                # warm start: a primal active-set step, towards the candidate until
                # the first hard row that held reaches its bound, adding only the rows
                # that block there (adding every broken row overshoots: on hierarchy A,
                # a warm start whose one released row made 23 rows break). From an
                # interior point near the optimum the broken rows are the missing ones:
                # all join.
                blocking = held.nonzero()[0]
                t = np.maximum(r_cur[blocking], 0.0) / (r_cur[blocking] - r[blocking])
                t_min = float(np.min(t))
                z_cur = z_cur + t_min * (z - z_cur)
                r_cur = r_cur + t_min * (r - r_cur)
                # ties join together: rows a higher level left exactly on their bound
                # all block at t = 0 (one per round crawled through 30 such rows)
                sat[blocking[t <= t_min + 1e-12]] = True
                sat |= hard & ~held  # rows broken already before the step
            else:
                sat |= hard
            continue
        z_last, r_last = z_cur, r_cur
        z_cur, r_cur = z, r
        released = viol & (r > feas_tol)
        if released.any():  # "violated" rows the candidate satisfies leave the guess
            viol &= ~released
            continue
        if nf and (np.abs(fixed @ (z - z0)) > 1e-9 * (1.0 + np.abs(fixed @ z0))).any():
            return None  # saturated rows inconsistent with the explicit active rows
        pushed = r[S] < np.minimum(r0[S], 0.0) - feas_tol[S] if S.size else np.zeros(0, bool)
        if pushed.any():
            # dependent saturated rows the others push past their bound; a row that
            # started beyond it (a higher level's violation below the activation
            # threshold) must only not end worse: the explicit active rows of the Schur
            # form may fix its value, as the nullspace fixes (and drops) it in NIPM.
            # The pushed rows are enforced first in the next round (the QR pivots on
            # them), from the point before this step; if they were already, none passed.
            # (Three dependent rows saturated together with multipliers of 1e70, their
            # priorities rounding noise: which two the QR enforced decided whether the
            # level ended at the cap; tests/data/regressions/capped/
            # schur_dependent_saturated with ls.)
            if first is None:
                first = np.zeros(A.shape[0])
            if (first[S[pushed]] > 0.0).all():
                return None
            first[S[pushed]] = FIRST_PRIORITY
            z_cur, r_cur = z_last, r_last
            continue
        r_eq = E @ z + r_eq0
        # the gradient of the one-sided penalties: a "violated" row the candidate left
        # on the right side of its bound (within the tolerance) contributes nothing
        grad = E.T @ r_eq + A[V].T @ np.minimum(r[V], 0.0)
        # multipliers of the enforced rows (a basic solution: dependent rows get zero)
        mult = np.zeros(nf + S.size)
        # complementarity: only rows on their bound may carry one (a row that started
        # beyond it also where it stayed at its start, the bound it must keep)
        on = _on_bound(r[S], r0[S], feas_tol[S])
        if rows is not None and rows.rank:
            mult[rows.rows] = rows.multipliers(grad)
            on[rows.rows[rows.rows >= nf] - nf] = True  # enforced: on the bound to rounding
        lam_F, lam_S = mult[:nf], mult[nf:]
        if (lam_S < -1e-9 * (1.0 + np.max(np.abs(lam_S), initial=0.0))).any():
            # dependent rows: the basic multipliers may be negative where non-negative
            # ones exist (the fixed rows' multipliers have a free sign: they are
            # projected out); independent rows have unique multipliers
            sub = np.zeros(int(np.count_nonzero(on)))
            if (rows.rank == nf + S.size or not sub.size
                    or not _nonnegative_multipliers(A[S[on]], grad, sub, fixed)):
                sat[S[lam_S < 0]] = False  # release every row pushing the wrong way
                continue
            lam_S = np.zeros(S.size)
            lam_S[on] = sub
            if nf:  # the fixed rows' share of what the saturated rows leave
                lam_F = lstsq_min_norm(fixed.T, grad - A[S].T @ lam_S, options.rank_tol)
        lam_S = np.maximum(lam_S, 0.0)
        stat = grad - A[S].T @ lam_S
        if nf:
            stat -= fixed.T @ lam_F
        stat_n = float(np.max(np.abs(stat), initial=0.0))
        # relative to the size of the objective's gradient terms, not of their sum (which
        # vanishes at the optimum) and not of the multipliers' terms: nearly dependent
        # saturated rows give huge basic multipliers that cancel (1e15 on hierarchy B,
        # tick 559), and an allowance scaled by them accepted a stationarity error of
        # 3.6e-2 that left the level 2.4 % above its optimum
        terms = np.abs(E).T @ np.abs(r_eq) + np.abs(A[V]).T @ np.abs(np.minimum(r[V], 0.0))
        allowed = 1e-8 * (1.0 + float(np.max(terms, initial=0.0)))
        if stat_n > allowed + _rounding(E, r_eq0, A[V], r0[V], z):
            inside = viol & (r > 0.0)
            if inside.any():
                # "violated" rows the candidate left inside their bound (within the
                # tolerance): the least-squares step counted them, the one-sided gradient
                # does not. They leave the guess and the step is made again without them
                # (a level whose objective is a row of norm 0.19 beside rows of norm
                # 190..940 on their bounds: the candidate was rejected, and the level
                # stopped on its scaled KKT test 1.3e-6 relative above its optimum)
                viol &= ~inside
                continue
            return None
        lam_new = np.zeros(A.shape[0])
        lam_new[S] = lam_S
        # a "violated" row within the tolerance of its bound is on it, not violated
        # (else the level's active set would fix a rounding-level violation)
        lam_new[V] = np.where(r[V] < -feas_tol[V], -r[V], 0.0)
        w_new = np.maximum(r, 0.0)
        w_new[S[on]] = 0.0
        if near_start and _far_from_start(A, r0, z):
            near = _toward_start(E, r_eq0, A, r0, gamma, row_scale, z, z0, O, V, S, fixed,
                                 sat, viol, options)
            if near is not None:
                return near
        return PolishedPoint(z=z, r_eq=r_eq, r=r, w=w_new, lam=lam_new, kkt_norm=stat_n)
    return None


def _line_minimum(a0: float, a1: float, r: np.ndarray, s: np.ndarray, t_max: float) -> float:
    """Minimiser over ``[0, t_max]`` of ``phi(t) = q(t) + sum min(r_i + t s_i, 0)^2``.

    ``phi'(t) / 2 = a0 + a1 t + sum_i s_i min(r_i + t s_i, 0)`` (``a0 + a1 t`` the
    equality rows' share): piecewise linear and non-decreasing (``phi`` is convex), its
    root is found by walking the sorted breakpoints ``-r_i / s_i``.
    """
    # rows violated at t = 0+ and rows that become violated (or stop being) later
    act = (r < 0.0) | ((r == 0.0) & (s < 0.0))
    c0 = a0 + float(s[act] @ r[act])      # phi'/2 at 0+: constant part
    c1 = a1 + float(s[act] @ s[act])      # slope
    moving = (s != 0.0)
    tb = np.full(r.shape, np.inf)
    tb[moving] = -r[moving] / s[moving]
    cand = (tb > 0.0) & (tb < t_max)
    order = cand.nonzero()[0]
    order = order[np.argsort(tb[order])]
    t_lo = 0.0
    for i in order:
        t_i = float(tb[i])
        if c0 + c1 * t_i >= 0.0:  # the root lies before this breakpoint
            break
        t_lo = t_i
        # row i changes state at t_i: it joins (s < 0) or leaves (s > 0) the violated set
        sign = 1.0 if s[i] < 0.0 else -1.0
        c0 += sign * s[i] * r[i]
        c1 += sign * s[i] * s[i]
    else:
        if c0 + c1 * t_max <= 0.0:
            return t_max
    if c1 <= 0.0:
        return t_max if c0 < 0.0 else t_lo
    return float(min(max(-c0 / c1, t_lo), t_max))


def crossover_level(E, r_eq0, A, r0, gamma, row_scale, z0, options, fixed=None,
                    rounds: int = 60) -> PolishedPoint | None:
    """A primal active-set method on the level's one-sided least-squares problem.

    ``min ||E z + r_eq0||^2 + ||min(A_el z + r0_el, 0)||^2`` subject to the hard rows
    ``A_h z + r0_h >= 0``, from ``z0`` (which must keep every hard row). Each round
    solves the least-squares problem of the elastic rows violated at the current
    point with the working set of hard rows held on their bound, and moves towards
    that point by an exact line search on the (convex, piecewise quadratic) objective,
    cut at the first hard row that blocks (which joins the working set). Once a full
    step leaves the violated set unchanged, the working set's multipliers decide: the
    most negative one is released, or the point goes to :func:`polish_level` with that
    active set for the KKT check. The objective never increases: unlike the steps of
    :func:`polish_level` (which move violated rows in and out without a line search
    and can cycle), this cannot cycle on the elastic rows. Returns None when no
    certified point was found within ``rounds``.
    """
    elastic = gamma > 0.0
    hard_row = ~elastic
    feas_tol = 1e-9 * (row_scale + np.abs(r0))
    nf = 0 if fixed is None else fixed.shape[0]
    a_norm = np.sqrt(np.einsum("ij,ij->i", A, A))
    z = z0.copy()
    r = A @ z + r0
    sat = hard_row & (r <= feas_tol)
    for _ in range(rounds):
        V = (elastic & (r < -feas_tol)).nonzero()[0]
        S = sat.nonzero()[0]
        O = np.vstack((E, A[V])) if V.size else E
        o = O @ z + (np.concatenate((r_eq0, r0[V])) if V.size else r_eq0)
        rows = None
        if nf or S.size:
            C, c, norms = A[S], -r[S], a_norm[S]
            if nf:
                C = np.vstack((fixed, C))
                c = np.concatenate((fixed @ (z0 - z), c))
                norms = np.concatenate((np.sqrt(np.einsum("ij,ij->i", fixed, fixed)), norms))
            rows = _GuessedRows(C, norms, None, options.rank_tol)
            # the objective's rank in the working set's nullspace against the objective
            # rows' own length: a direction it barely sees is no direction
            d = rows.step(O, o, c, options.rank_tol, widest_column(O))
        elif O.shape[0]:
            d = lstsq_min_norm(O, -o, options.rank_tol)
        else:
            return None
        if not np.isfinite(d).all():
            return None
        s = A @ d
        # ratio test on the hard rows outside the working set
        t_max, block = 1.0, None
        hb = (hard_row & ~sat & (s < 0.0)).nonzero()[0]
        if hb.size:
            tb = np.maximum(r[hb], 0.0) / -s[hb]
            j = int(np.argmin(tb))
            if tb[j] < 1.0:
                t_max, block = float(tb[j]), hb[tb <= tb[j] + 1e-12]
        r_eq = E @ z + r_eq0
        Ed = E @ d
        el = elastic.nonzero()[0]
        if t_max >= 1.0:
            r1 = r + s
            re1 = r_eq + Ed
            f0 = float(r_eq @ r_eq) + float(np.minimum(r[el], 0.0) @ np.minimum(r[el], 0.0))
            f1 = float(re1 @ re1) + float(np.minimum(r1[el], 0.0) @ np.minimum(r1[el], 0.0))
            # the full step when it does not raise the objective (it changes the violated
            # set fastest), else the exact line search
            full = f1 <= f0 * (1.0 + 1e-12)
        else:
            full = False
        t = 1.0 if full else _line_minimum(float(r_eq @ Ed), float(Ed @ Ed), r[el], s[el], t_max)
        z = z + t * d
        r = A @ z + r0
        if block is not None and t >= t_max:
            sat[block] = True
            continue
        if t == 0.0:
            # no move and no row joins: the next round would repeat this one exactly,
            # to the end of the rounds (the line search finds no descent along a step
            # that puts dependent working rows exactly on their bound: the velocity
            # level of examples/push_recovery.py at its cap, 15-55 such rounds)
            return None
        if t < 1.0:
            continue
        if not np.array_equal((elastic & (r < -feas_tol)).nonzero()[0], V):
            continue
        # the working set's problem is solved: release a hard row pushing the wrong way
        if rows is not None and rows.rank and S.size:
            r_eq = E @ z + r_eq0
            grad = E.T @ r_eq + A[V].T @ np.minimum(r[V], 0.0)
            mult = np.zeros(nf + S.size)
            mult[rows.rows] = rows.multipliers(grad)
            lam_S = mult[nf:]
            scale = 1.0 + float(np.max(np.abs(lam_S), initial=0.0))
            if (lam_S < -1e-9 * scale).any():
                # dependent working rows: the basic multipliers may be negative where
                # non-negative ones exist (as in polish_level). Releasing a row then
                # cycled: from the last iterate of tests/data/regressions/capped/
                # schur_dependent_saturated (ls), three hard rows in two variables
                # saturated together, the released row broke at once and blocked again
                # at t = 0 until the 60 rounds ran out
                on = _on_bound(r[S], r0[S], feas_tol[S])
                sub = np.zeros(int(np.count_nonzero(on)))
                if (rows.rank == nf + S.size or not sub.size
                        or not _nonnegative_multipliers(A[S[on]], grad, sub, fixed)):
                    sat[S[int(np.argmin(lam_S))]] = False
                    continue
        viol = elastic & (r < -feas_tol)
        return polish_level(E, r_eq0, A, r0, gamma, row_scale, z, None, None, options, fixed,
                            rounds=3, guess=(sat.copy(), viol), ratio_test=True, at_scale=True)
    return None
