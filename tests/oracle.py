"""Independent reference solutions for tests.

* :func:`qp_cascade`: one convex QP per level (DAQP through qpsolvers, or Clarabel), the
  optimal residuals of the levels above kept as constraints. Level ``j``'s optimal
  set is exactly ``{A_eq_j x = b_eq_j + r_j*, lo_j - s_j* <= A_in_j x <= up_j + s_j*}``
  because the residual and violation vectors are unique over it.
* :func:`svd_cascade`: equality-only hierarchies by SVD nullspaces.
* :func:`level_objectives`: ``f_k`` of any point.
"""

from __future__ import annotations

import numpy as np

from solver import Level


def _blocks(lvl: Level, n: int):
    E = lvl.A_eq if lvl.A_eq is not None else np.zeros((0, n))
    e = lvl.b_eq if lvl.b_eq is not None else np.zeros(0)
    rows, lo, up = [], [], []
    if lvl.A_in is not None:
        rows.append(np.asarray(lvl.A_in, float))
        lo.append(np.asarray(lvl.lb, float) if lvl.lb is not None else np.full(len(lvl.A_in), -np.inf))
        up.append(np.asarray(lvl.ub, float) if lvl.ub is not None else np.full(len(lvl.A_in), np.inf))
    if lvl.x_lb is not None or lvl.x_ub is not None:
        rows.append(np.eye(n))
        lo.append(np.asarray(lvl.x_lb, float) if lvl.x_lb is not None else np.full(n, -np.inf))
        up.append(np.asarray(lvl.x_ub, float) if lvl.x_ub is not None else np.full(n, np.inf))
    A = np.vstack(rows) if rows else np.zeros((0, n))
    return (np.asarray(E, float).reshape(-1, n), np.asarray(e, float),
            A, np.concatenate(lo) if lo else np.zeros(0), np.concatenate(up) if up else np.zeros(0))


def level_objectives(levels: list[Level], x: np.ndarray) -> np.ndarray:
    """``f_k(x)`` for every level."""
    n = x.size
    out = []
    for lvl in levels:
        E, e, A, lo, up = _blocks(lvl, n)
        r = E @ x - e
        v = A @ x
        viol = np.where(v > up, v - up, np.where(v < lo, v - lo, 0.0))
        out.append(float(r @ r + viol @ viol))
    return np.array(out)


def _clarabel_qp(P, q, G, h):
    """min 1/2 x'Px + q'x s.t. G x <= h, by Clarabel (accepting 'almost solved')."""
    import clarabel
    import scipy.sparse as sp

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = 1e-11
    settings.tol_feas = 1e-11
    settings.max_iter = 400
    cones = [clarabel.NonnegativeConeT(G.shape[0])] if G.shape[0] else []
    solver = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P)).tocsc(), q,
                                    sp.csc_matrix(G), h, cones, settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        raise RuntimeError(f"oracle QP failed: {sol.status}")
    return np.array(sol.x)


def _daqp_qp(P, q, G, h):
    """min 1/2 x'Px + q'x s.t. G x <= h, by DAQP (dual active set)."""
    import qpsolvers

    x = qpsolvers.solve_qp(P, q, G, h, solver="daqp")
    if x is None:
        raise RuntimeError("oracle QP (daqp) failed")
    return x


def qp_cascade(levels: list[Level], n: int, feas_slack: float = 1e-12, qp: str = "daqp"):
    """Lexicographic optimum by a cascade of QPs; returns ``(x, f)``.

    Variables ``(x, s)``, ``s`` one violation per inequality row of the current
    level. The optimal residuals of higher levels are kept with a small slack
    ``feas_slack * (1 + |value|)`` so that solver round-off does not make the
    next QP infeasible.
    """
    fixed_eq, fixed_lo, fixed_up = [], [], []  # rows of A x in [lo, up] (hard)
    x = np.zeros(n)
    f = []
    for lvl in levels:
        E, e, A, lo, up = _blocks(lvl, n)
        mi = A.shape[0]
        nv = n + mi
        P = np.zeros((nv, nv))
        P[:n, :n] = 2 * E.T @ E
        P[n:, n:] = 2 * np.eye(mi)
        P += 1e-12 * max(1.0, float(np.max(np.diag(P)))) * np.eye(nv)
        q = np.zeros(nv)
        q[:n] = -2 * E.T @ e
        G_rows, h = [], []
        # lo - s <= A x <= up + s,  s >= 0
        for i in range(mi):
            if np.isfinite(up[i]):
                row = np.zeros(nv); row[:n] = A[i]; row[n + i] = -1
                G_rows.append(row); h.append(up[i])
            if np.isfinite(lo[i]):
                row = np.zeros(nv); row[:n] = -A[i]; row[n + i] = -1
                G_rows.append(row); h.append(-lo[i])
        for i in range(mi):
            row = np.zeros(nv); row[n + i] = -1
            G_rows.append(row); h.append(0.0)
        for a, l_, u_ in zip(fixed_eq, fixed_lo, fixed_up):
            na = np.linalg.norm(a)
            if na == 0:
                continue
            a, l_, u_ = a / na, l_ / na, u_ / na  # hard rows: scaling is free
            if np.isfinite(u_):
                row = np.zeros(nv); row[:n] = a
                G_rows.append(row); h.append(u_)
            if np.isfinite(l_):
                row = np.zeros(nv); row[:n] = -a
                G_rows.append(row); h.append(-l_)
        G, hv = np.array(G_rows).reshape(-1, nv), np.array(h)
        if qp == "daqp":
            try:
                sol = _daqp_qp(P, q, G, hv)
            except RuntimeError:  # DAQP gives up on some badly scaled QPs
                sol = _clarabel_qp(P, q, G, hv)
        else:
            sol = _clarabel_qp(P, q, G, hv)
        x = sol[:n]
        # keep this level's optimal residuals
        r = E @ x - e
        for i in range(E.shape[0]):
            t = feas_slack * (1 + abs(e[i]) + abs(r[i]))
            fixed_eq.append(E[i]); fixed_lo.append(e[i] + r[i] - t); fixed_up.append(e[i] + r[i] + t)
        v = A @ x
        s = np.maximum(np.maximum(lo - v, v - up), 0.0)
        for i in range(mi):
            t = feas_slack * (1 + abs(s[i]) + abs(v[i]))
            fixed_eq.append(A[i]); fixed_lo.append(lo[i] - s[i] - t); fixed_up.append(up[i] + s[i] + t)
        f.append(float(r @ r + s @ s))
    return x, np.array(f)


def svd_nullspace_cascade(eq_levels, n: int, rcond: float = 1e-10) -> np.ndarray:
    """Minimum-norm lexicographic solution of equality levels ``[(E, e), ...]`` by SVD
    nullspaces. The rank of ``E N`` is taken relative to ``E`` itself: rows in the span of
    the levels above leave only rounding in ``E N``, which must not count as a direction."""
    x = np.zeros(n)
    N = np.eye(n)
    for E, e in eq_levels:
        if N.shape[1] == 0 or E.shape[0] == 0:
            continue
        EN = E @ N
        U, S, Vt = np.linalg.svd(EN, full_matrices=True)
        rank = int(np.sum(S > rcond * max(float(np.abs(E).max(initial=0.0)), 1e-300)))
        if rank:
            z = Vt[:rank].T @ ((U[:, :rank].T @ (e - E @ x)) / S[:rank])
            x = x + N @ z
        N = N @ Vt[rank:].T
    return x


def svd_cascade(levels: list[Level], n: int, rcond: float = 1e-10):
    """Equality-only hierarchy by SVD nullspaces; returns ``(x, f)``."""
    eq_levels = []
    for lvl in levels:
        E, e, A, lo, up = _blocks(lvl, n)
        assert A.shape[0] == 0, "svd_cascade handles equality rows only"
        eq_levels.append((E, e))
    x = svd_nullspace_cascade(eq_levels, n, rcond)
    return x, level_objectives(levels, x)


def assert_lex_equal(f, f_ref, rtol: float = 1e-6, what: str = "") -> None:
    """Every level's objective within ``rtol (1 + f_ref)`` of the reference."""
    f = np.asarray(f)
    f_ref = np.asarray(f_ref)
    assert f.shape == f_ref.shape
    err = np.abs(f - f_ref) / (1 + np.abs(f_ref))
    bad = np.flatnonzero(err > rtol)
    assert bad.size == 0, (f"{what}: level {bad[0] + 1} f = {f[bad[0]]!r} vs reference "
                           f"{f_ref[bad[0]]!r} (all f {f.tolist()} vs {f_ref.tolist()})")
