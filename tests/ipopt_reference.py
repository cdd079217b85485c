"""Reference lexicographic optima of nonlinear hierarchies: cascades of IPOPT NLPs.

A hierarchy is given as CasADi SX expressions of the unknown ``x``: hard simple bounds
``lbx <= x <= ubx`` (always satisfiable) and levels, each a list of rows
``(g(x), lo, hi)`` (``lo == hi``: an equality). Level ``k``'s objective is
``f_k(x) = sum_i dist(g_i(x), [lo_i, hi_i])^2``.

Level ``k`` is the smooth NLP (``casadi.nlpsol("ipopt")``)

    min ||t||^2  over (x, t)  s.t.  lo <= g_k(x) - t <= hi,  lbx <= x <= ubx,
                                    the levels j < k kept at their optimum,

and a level is kept in one of two ways:

* ``keep="value"``: ``f_j(x) <= f_j* + slack (1 + f_j*)`` (written with ``f_j`` in
  ``t_j``, which stay variables). This is the definition of the optimal set, but the
  constraint is tangent to it: ``x`` may move by ``O(sqrt(slack + e))`` along it, ``e``
  the error of IPOPT's ``f_j*``, and the levels below gain ``O(1e-6)`` (relative) from
  that on the planar arm. Compare with a tolerance of ``1e-5``.
* ``keep="residual"`` (default): the residual (violation) vector ``d_j(x) = d_j*`` is
  kept within ``1e-9``. Exact (no tangency) wherever the residual vector is unique over
  the level's (local) optimal set, as for a linear level and for "get as close as
  possible" tasks with a unique closest point; elsewhere it can only exclude optimal
  points, i.e. make the reference worse, never better than the true optimum.

A level met exactly (``f_j* = 0``) keeps its rows as hard constraints in both modes.
IPOPT's default relaxation of constraint bounds (``bound_relax_factor`` 1e-8) is off.

The problem is nonconvex: one cascade finds a local lexicographic optimum. The reference
solves every level from several starts -- the previous level's answer, the caller's
start, deterministic perturbations of it (fixed-seed generator) and the zero / neutral
configuration, see :func:`starts_around` -- and keeps the lexicographically best point
(objectives evaluated at the points, compared level by level with a tolerance), so the
cascade returned is lexicographically no worse than the plain cascade from any of the
starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["Reference", "ipopt_cascade", "lex_compare", "starts_around"]

_IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
          "ipopt.tol": 1e-12, "ipopt.constr_viol_tol": 1e-12,
          "ipopt.bound_relax_factor": 0.0, "ipopt.max_iter": 3000}


@dataclass
class Reference:
    x: np.ndarray                 # the best point of the last level
    f: np.ndarray                 # every level's objective at x
    statuses: list = field(default_factory=list)  # IPOPT's return status, per level and start


def lex_compare(fa, fb, rtol: float = 1e-6) -> int:
    """-1 if ``fa`` is lexicographically better than ``fb``, 1 if worse, 0 if equal: decided
    at the first level where they differ by more than ``rtol (1 + min |f|)``."""
    for a, b in zip(np.asarray(fa, float), np.asarray(fb, float)):
        if abs(a - b) > rtol * (1 + min(abs(a), abs(b))):
            return -1 if a < b else 1
    return 0


def starts_around(q0, lbx, ubx, n_perturbed: int = 3, scale: float = 0.5, seed: int = 0,
                  neutral=None) -> list[np.ndarray]:
    """``q0``, ``n_perturbed`` perturbations of it (normal with std ``scale`` from
    ``default_rng(seed)``, clipped to the bounds) and the neutral configuration (zero
    unless given)."""
    q0 = np.asarray(q0, float)
    rng = np.random.default_rng(seed)
    out = [q0]
    out += [np.clip(q0 + scale * rng.standard_normal(q0.size), lbx, ubx) for _ in range(n_perturbed)]
    out.append(np.zeros(q0.size) if neutral is None else np.asarray(neutral, float))
    return out


def ipopt_cascade(x: ca.SX, levels, lbx, ubx, starts, keep: str = "residual",
                  slack: float = 1e-14, zero: float = 1e-14, rtol: float = 1e-9) -> Reference:
    """The lexicographically best cascade from ``starts`` (see the module docstring)."""
    if keep not in ("residual", "value"):
        raise ValueError(f"keep must be 'residual' or 'value', got {keep!r}")
    n = x.numel()
    lbx = np.broadcast_to(np.asarray(lbx, float), (n,)).copy()
    ubx = np.broadcast_to(np.asarray(ubx, float), (n,)).copy()
    gs = [ca.vertcat(*[r[0] for r in rows]) for rows in levels]
    los = [np.array([r[1] for r in rows], float) for rows in levels]
    his = [np.array([r[2] for r in rows], float) for rows in levels]
    g_fun = ca.Function("g", [x], gs)

    def residuals(xv):
        return [np.where(v > hi, v - hi, np.where(v < lo, v - lo, 0.0))
                for v, lo, hi in zip((np.array(o).ravel() for o in g_fun(xv)), los, his)]

    def objectives(xv):
        return np.array([float(d @ d) for d in residuals(xv)])

    starts = [np.clip(np.asarray(s, float), lbx, ubx) for s in starts]
    kept_t, t_levels = [], []     # value keep: the kept levels' t stay variables
    kept_g, kept_lbg, kept_ubg = [], [], []
    best_x, statuses = None, []
    for k, (g, lo, hi) in enumerate(zip(gs, los, his)):
        m = g.numel()
        t = ca.SX.sym(f"t{k}", m)
        ts = ca.vertcat(*kept_t, t)
        nlp = {"x": ca.vertcat(x, ts), "f": ca.sumsqr(t),
               "g": ca.vertcat(*kept_g, g - t)}
        solver = ca.nlpsol(f"level{k}", "ipopt", nlp, _IPOPT)
        nt = ts.numel()
        lbg = np.concatenate([*kept_lbg, lo])
        ubg = np.concatenate([*kept_ubg, hi])
        level_status, best = [], None
        for s in ([best_x] if best_x is not None else []) + starts:
            d = residuals(s)
            sol = solver(x0=np.concatenate([s, *[d[j] for j in t_levels], d[k]]),
                         lbx=np.concatenate([lbx, np.full(nt, -np.inf)]),
                         ubx=np.concatenate([ubx, np.full(nt, np.inf)]), lbg=lbg, ubg=ubg)
            level_status.append(solver.stats()["return_status"])
            xs = np.clip(np.array(sol["x"]).ravel()[:n], lbx, ubx)
            fs = objectives(xs)[: k + 1]
            if best is None or lex_compare(fs, best[1], rtol) < 0:
                best = (xs, fs)
        statuses.append(level_status)
        best_x, fk = best[0], best[1][k]
        # keep level k
        if fk <= zero:           # met: its rows become hard
            kept_g.append(g); kept_lbg.append(lo); kept_ubg.append(hi)
        elif keep == "residual":  # its residual vector, within 1e-9
            d = residuals(best_x)[k]
            band = 1e-9 * (1 + np.abs(d))
            on = np.where(d > 0, hi + d, lo + d)   # violated rows: fixed at their value
            kept_g.append(g)
            kept_lbg.append(np.where(d != 0, on, lo) - band)
            kept_ubg.append(np.where(d != 0, on, hi) + band)
        else:                    # its value, with t_k kept as variables
            kept_t.append(t)
            t_levels.append(k)
            kept_g += [g - t, ca.sumsqr(t)]
            kept_lbg += [lo, np.array([-np.inf])]
            kept_ubg += [hi, np.array([fk + slack * (1 + fk)])]
    return Reference(x=best_x, f=objectives(best_x), statuses=statuses)
