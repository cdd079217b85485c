"""Lexicographic KKT certificates and an exact reference cascade, independent of the solver.

A point ``x`` is a lexicographic optimum of an HLSP when, for every level ``k``, it
minimises ``f_k`` over the optimal set ``S_{k-1}`` of the levels above. That set is
polyhedral and can be read off ``x`` itself once the levels above are certified: the
residual vector of equality rows and the violation vector of inequality rows are unique
over each optimal set, so

* equality rows of a higher level keep their value (``E_j x' = E_j x``),
* an inequality row violated at ``x`` keeps its value (``a x' = a x``),
* an inequality row that holds at ``x`` stays inside its interval.

Level ``k``'s problem over that set is a convex QP, so its KKT conditions are
sufficient: ``grad f_k(x)`` must be a combination of the normals of the equality-held
rows (any sign) and of the higher-level rows on their bounds (the sign that pushes
inward). :func:`certify` checks exactly that, by a bounded least-squares fit of the
multipliers (BVLS); nothing of the solver is used.

:func:`exact_cascade` computes reference answers: a cascade of QPs (DAQP, Clarabel)
only *guesses* each level's active set; the answer itself is the exact least-squares
solution of the equality hierarchy that guess defines (SVD nullspaces), accepted only
when it passes :func:`certify`. Its objectives are exact to rounding and do not depend
on the peer's rounding, only on its active-set guess, which the certificate checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from oracle import _blocks, level_objectives, qp_cascade, svd_nullspace_cascade
from solver import Level

__all__ = ["LevelCertificate", "certify", "certified", "exact_cascade", "lex_equal",
           "NotCertified"]


class NotCertified(RuntimeError):
    """No certified reference could be computed."""


@dataclass
class LevelCertificate:
    """Outcome of :func:`certify` for one level.

    Attributes
    ----------
    ok : bool
        Stationarity holds within the tolerance.
    residual : float
        ``||grad f_k - sum of allowed multiples of the higher normals||`` over the allowed
        residual (see :func:`certify`): at most 1 when ``ok``.
    n_active : int
        Higher-level rows treated as active (equality-held or on a bound).
    """

    ok: bool
    residual: float
    n_active: int


def _signed_violation(v, lo, up):
    return np.where(v > up, v - up, np.where(v < lo, v - lo, 0.0))


def certify(levels: list[Level], x: np.ndarray, tol: float = 1e-7, vtol: float = 1e-8,
            active_tol: float = 1e-7) -> list[LevelCertificate]:
    """KKT certificate of every level of ``x``.

    Parameters
    ----------
    levels : list of Level
    x : ndarray
        The point to certify.
    tol, vtol : float
        Stationarity holds when the residual of the multiplier fit is below
        ``tol (1 + sum |terms of grad f_k|) + 2 vtol sum_i ||a_i|| (1 + |a_i| |x| + |t_i|)``
        (the sum over the level's equality rows and violated rows, ``t_i`` their targets):
        the second term is the gradient that errors of ``vtol`` relative to each row's
        magnitude leave, which is what relative stopping tests allow on badly scaled rows.
    active_tol : float
        A row is on its bound (or violated) when it is off by more than
        ``active_tol * (1 + |bound| + ||a|| ||x||)``.
    """
    x = np.asarray(x, float)
    n = x.size
    out = []
    held = []    # normals held at their value: any multiplier sign
    signed = []  # (normal, +1 for "a x >= lo" active, -1 for "a x <= up" active)
    for lvl in levels:
        E, e, A, lo, up = _blocks(lvl, n)
        r = E @ x - e
        v = A @ x
        viol = _signed_violation(v, lo, up)
        g = 2 * E.T @ r + 2 * A.T @ viol
        scale = 1.0 + float(np.sum(2 * np.abs(E).T @ np.abs(r) + 2 * np.abs(A).T @ np.abs(viol)))
        # per row: the gradient 2 a_i dv_i of a value error dv_i = vtol (1 + |a_i| |x| + |target|)
        tgt_in = np.where(viol > 0, np.abs(up), np.where(viol < 0, np.abs(lo), 0.0))
        ax = np.abs(x)
        row_err = np.concatenate([np.abs(E) @ ax + np.abs(e), (np.abs(A) @ ax + tgt_in)[viol != 0]])
        row_norm = np.concatenate([np.linalg.norm(E, axis=1), np.linalg.norm(A[viol != 0], axis=1)])
        allowed = tol * scale + 2 * vtol * float(row_norm @ (1 + row_err))
        cols = [a for a in held] + [s * a for a, s in signed]
        if cols:
            C = np.array(cols).T
            lb = np.concatenate([np.full(len(held), -np.inf), np.zeros(len(signed))])
            ub = np.full(len(cols), np.inf)
            norms = np.linalg.norm(C, axis=0)
            norms[norms == 0] = 1.0
            fit = lsq_linear(C / norms, g, bounds=(lb, ub), method="bvls", tol=1e-14,
                             lsmr_tol=None, max_iter=10000)
            res = float(np.linalg.norm(C / norms @ fit.x - g))
        else:
            res = float(np.linalg.norm(g))
        rel = res / allowed
        out.append(LevelCertificate(ok=bool(rel <= 1.0), residual=rel, n_active=len(cols)))
        # this level's optimal set, as seen from x, for the levels below
        held.extend(E)
        xn = float(np.linalg.norm(x))
        for i in range(A.shape[0]):
            a = A[i]
            t_lo = active_tol * (1 + abs(lo[i]) + np.linalg.norm(a) * xn) if np.isfinite(lo[i]) else 0
            t_up = active_tol * (1 + abs(up[i]) + np.linalg.norm(a) * xn) if np.isfinite(up[i]) else 0
            if v[i] > up[i] + t_up or v[i] < lo[i] - t_lo:
                held.append(a)
            else:
                at_lo = np.isfinite(lo[i]) and v[i] <= lo[i] + t_lo
                at_up = np.isfinite(up[i]) and v[i] >= up[i] - t_up
                if at_lo and at_up:
                    held.append(a)
                elif at_lo:
                    signed.append((a, 1.0))
                elif at_up:
                    signed.append((a, -1.0))
    return out


def certified(levels: list[Level], x: np.ndarray, **kw) -> bool:
    """Whether every level of ``x`` passes :func:`certify`."""
    return all(c.ok for c in certify(levels, x, **kw))


def _equality_hierarchy(levels, x, n, tol):
    """The equality hierarchy of the active set ``x`` suggests: per level its equality
    rows, its violated rows (target: the bound they miss) and its rows on a bound."""
    out = []
    for lvl in levels:
        E, e, A, lo, up = _blocks(lvl, n)
        rows, rhs = [E], [e]
        v = A @ x
        for i in range(A.shape[0]):
            t = tol * (1 + np.linalg.norm(A[i]) * (1 + np.linalg.norm(x)))
            if np.isfinite(up[i]) and v[i] >= up[i] - t:
                rows.append(A[i:i + 1]); rhs.append(up[i:i + 1])
            elif np.isfinite(lo[i]) and v[i] <= lo[i] + t:
                rows.append(A[i:i + 1]); rhs.append(lo[i:i + 1])
        out.append((np.vstack(rows), np.concatenate(rhs)))
    return out


def exact_cascade(levels: list[Level], n: int,
                  guesses: tuple[tuple[str, np.ndarray], ...] = ()) -> tuple[np.ndarray, np.ndarray, str]:
    """Certified lexicographic optimum; returns ``(x, f, provenance)``.

    Active sets are guessed from QP cascades (DAQP, Clarabel, with growing slack), then
    from ``guesses`` (named points, e.g. another solver's answer); the first guess whose
    exact equality cascade passes :func:`certify` wins. Each guess is also refined a few
    times by re-reading the active set off the exact point it led to.

    Raises
    ------
    NotCertified
        When no active-set guess leads to a point that passes :func:`certify`.
    """
    tried = []
    for qp, slack in (("daqp", 1e-12), ("daqp", 1e-9), ("clarabel", 1e-12), ("clarabel", 1e-9),
                      ("daqp", 1e-7), ("clarabel", 1e-7), ("daqp", 1e-5), ("clarabel", 1e-5)):
        try:
            tried.append((f"a {qp} cascade (feas_slack {slack:g})", qp_cascade(levels, n, slack, qp)[0]))
        except RuntimeError:
            continue
    for what, x0 in [*tried, *guesses]:
        # every variant this guess leads to; the lexicographically best certified one wins
        # (a certificate at a tolerance cannot tell a point that took a weak direction for
        # a strong one from the optimum on rows of norm 1e-4; the objectives can)
        found = []
        for tol in (1e-9, 1e-7, 1e-5, 1e-11):
            for rcond in (1e-10, 1e-8, 1e-12):
                x = x0
                for rounds in range(1, 4):
                    x = svd_nullspace_cascade(_equality_hierarchy(levels, x, n, tol), n, rcond)
                    if not np.all(np.isfinite(x)) or np.linalg.norm(x) > 1e6 * (1 + np.linalg.norm(x0)):
                        break  # a null direction taken for a direction: not an answer
                    if certified(levels, x):
                        found.append((x, f"active sets guessed by {what} (rows within {tol:g} of "
                                      f"a bound, {rounds} round(s)), exact SVD-nullspace cascade "
                                      f"of that equality hierarchy (rcond {rcond:g}), "
                                      "KKT-certified (tests/certificate.py)"))
                        break
        if not found and np.all(np.isfinite(x0)) and certified(levels, x0):
            found.append((x0, f"{what}, KKT-certified (tests/certificate.py)"))
        if found:
            best_x, best_how = found[0]
            best_f = level_objectives(levels, best_x)
            for x, how in found:
                f = level_objectives(levels, x)
                if _lex_less(f, best_f, 1e-9):
                    best_x, best_how, best_f = x, how, f
            return best_x, best_f, best_how
    raise NotCertified("no certified reference: every active-set guess failed the KKT check")


def _lex_less(f, g, rtol: float) -> bool:
    """``f`` lexicographically smaller than ``g``: the first level that differs by more
    than ``rtol (1 + |g_k|)`` decides."""
    for a, b in zip(f, g):
        if abs(a - b) > rtol * (1 + abs(b)):
            return a < b
    return False


def lex_equal(f, g, rtol: float = 1e-6, floor: float = 0.0) -> int | None:
    """``None`` when ``f`` and ``g`` tie on every level (within ``rtol (1 + |g_k|)``,
    values below ``floor`` counted as ``floor``), else the index of the first level that
    differs. Symmetric: no level is skipped because a higher one looked better."""
    f = np.maximum(np.asarray(f, float), floor)
    g = np.maximum(np.asarray(g, float), floor)
    assert f.shape == g.shape
    bad = np.flatnonzero(np.abs(f - g) > rtol * (1 + np.abs(g)))
    return int(bad[0]) if bad.size else None
