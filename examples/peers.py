"""Peers a user would pick instead of NIPM-HLSP, for the benchmarks (optional imports).

* :func:`daqp_hierarchical`: DAQP's hierarchical mode (one call for the whole
  stack). It minimises violations of row-normalised constraints, so give it
  row-normalised problems (:func:`row_normalised`).
* :func:`daqp_cascade`: one QP per level through ``qpsolvers`` with DAQP, each
  level's optimal residuals kept as constraints of the next.

Both return ``None`` when their packages are missing.
"""

from __future__ import annotations

import numpy as np

from solver import Level


def available(name: str) -> bool:
    try:
        __import__(name)
        return True
    except ImportError:
        return False


def _rows(lvl: Level, n: int):
    """All rows of a level as ``lo <= A x <= up`` (equalities with lo == up)."""
    A, lo, up = [], [], []
    if lvl.A_eq is not None and len(lvl.A_eq):
        A.append(np.asarray(lvl.A_eq, float)); lo.append(lvl.b_eq); up.append(lvl.b_eq)
    if lvl.A_in is not None and len(lvl.A_in):
        A.append(np.asarray(lvl.A_in, float)); lo.append(lvl.lb); up.append(lvl.ub)
    if lvl.x_lb is not None:
        A.append(np.eye(n)); lo.append(lvl.x_lb); up.append(lvl.x_ub)
    if not A:
        return np.zeros((0, n)), np.zeros(0), np.zeros(0)
    return np.vstack(A), np.concatenate(lo).astype(float), np.concatenate(up).astype(float)


def row_normalised(levels: list[Level], n: int) -> list[Level]:
    """The same hierarchy with every row scaled to unit norm (zero rows dropped)."""
    out = []
    for lvl in levels:
        A, lo, up = _rows(lvl, n)
        s = np.linalg.norm(A, axis=1)
        keep = s > 0
        A, lo, up, s = A[keep], lo[keep], up[keep], s[keep]
        out.append(Level(A_in=A / s[:, None], lb=lo / s, ub=up / s, name=lvl.name))
    return out


def daqp_hierarchical(levels: list[Level], n: int, return_info: bool = False):
    """Solve with DAQP's hierarchical mode; returns ``x`` or None if DAQP is missing.

    With ``return_info``: ``(x, info)``, DAQP's info dict (``iterations``: active-set
    iterations, ``solve_time``, ...) and its exit flag (``info["exitflag"]``); ``x`` is
    None when the solve failed.
    """
    if not available("daqp"):
        return (None, None) if return_info else None
    import daqp

    blocks = [_rows(lvl, n) for lvl in levels]
    A = np.vstack([b[0] for b in blocks]) if blocks else np.zeros((0, n))
    lo = np.concatenate([b[1] for b in blocks]) if blocks else np.zeros(0)
    up = np.concatenate([b[2] for b in blocks]) if blocks else np.zeros(0)
    breaks = np.cumsum([b[0].shape[0] for b in blocks]).astype(np.int32)
    big = 1e30
    x, _, flag, info = daqp.solve(np.eye(n), np.zeros(n), np.ascontiguousarray(A),
                                  np.where(np.isinf(up), big, up), np.where(np.isinf(lo), -big, lo),
                                  np.zeros(A.shape[0], dtype=np.int32), breaks)
    x = np.asarray(x) if flag > 0 else None
    if return_info:
        info = dict(info)
        info["exitflag"] = flag
        return x, info
    return x


def daqp_cascade(levels: list[Level], n: int):
    """A cascade of QPs (DAQP via qpsolvers); returns ``x`` or None when a QP fails."""
    if not (available("qpsolvers") and available("daqp")):
        return None
    import qpsolvers

    kept_A, kept_lo, kept_up = np.zeros((0, n)), np.zeros(0), np.zeros(0)
    x = np.zeros(n)
    for lvl in levels:
        A, lo, up = _rows(lvl, n)
        eq = lo == up
        E, e = A[eq], lo[eq]
        C, cl, cu = A[~eq], lo[~eq], up[~eq]
        m = C.shape[0]
        # variables (x, s): min |E x - e|^2 + |s|^2, cl - s <= C x <= cu + s, s >= 0
        P = np.zeros((n + m, n + m))
        # DAQP needs a positive definite Hessian: a small Tikhonov term on x
        P[:n, :n] = E.T @ E + 1e-8 * np.eye(n)
        P[n:, n:] = np.eye(m)
        q = np.concatenate((-E.T @ e, np.zeros(m)))
        G = [np.hstack((C, -np.eye(m))), np.hstack((-C, -np.eye(m))),
             np.hstack((np.zeros((m, n)), -np.eye(m))),
             np.hstack((kept_A, np.zeros((kept_A.shape[0], m)))),
             np.hstack((-kept_A, np.zeros((kept_A.shape[0], m))))]
        h = [cu, -cl, np.zeros(m), kept_up, -kept_lo]
        G = np.vstack(G)
        h = np.concatenate(h)
        fin = np.isfinite(h)
        sol = qpsolvers.solve_qp(P, q, G[fin], h[fin], solver="daqp")
        if sol is None:
            return None
        x = sol[:n]
        v = A @ x
        s = np.maximum(np.maximum(lo - v, v - up), 0.0)
        kept_A = np.vstack((kept_A, A))
        kept_lo = np.concatenate((kept_lo, np.where(eq, v, lo - s)))
        kept_up = np.concatenate((kept_up, np.where(eq, v, up + s)))
    return x
