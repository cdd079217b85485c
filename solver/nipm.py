"""NIPM-HLSP: the nullspace interior-point method (paper section 3, algorithm 1)."""

from __future__ import annotations

import logging
import time

import numpy as np

from .active_set import InactiveSet
from .ipm import hard_multiplier_start, solve_level
from .level import Level, validate_levels
from .subspace import NullspaceSubspace, SchurSubspace
from .options import METHODS, Options
from .result import LevelMultipliers, LevelResult, Result
from .standard_form import SRC_BOUND, SRC_EQ, SRC_IN, StandardLevel, standardize
from .threads import limit_blas_threads
from .warm_start import WarmStart, row_keys

__all__ = ["solve"]

log = logging.getLogger(__name__)

#: relative violation below which a row counts as holding (rounding, e.g. a joint
#: exactly at its limit gives bounds of 1e-22)
HOLD_TOL = 1e-12

#: a level stopped at the cap whose KKT residual ended below this has stalled near its
#: optimum rather than run out of iterations far from it (see _retry_level)
STALL_KKT = 1e-6

_NO_ROWS = np.zeros(0, dtype=int)
_NO_ROWS.flags.writeable = False
_NO_KEYS = np.zeros(0, dtype=np.int64)


@limit_blas_threads
def solve(levels: list[Level], method: str = "auto", options: Options | None = None,
          n: int | None = None, warm_start: WarmStart | None = None) -> Result:
    """Solve a hierarchical least-squares program.

    Parameters
    ----------
    levels : list of Level
        Highest priority first. Empty levels and an empty list are allowed.
    method : {"auto", "nf", "ls", "snf"}
        ``"nf"``: projected normal equations (NIPM-nf); ``"ls"``: least-squares
        form (NIPM-ls); ``"auto"``: per level by the paper's rule (28);
        ``"snf"``: the Schur normal form IPM-snf (no nullspace; the baseline).
    options : Options, optional
    n : int, optional
        Number of variables, needed only when no level has any row.
    warm_start : WarmStart, optional
        The active sets of a previous, similar problem (``Result.warm_start``):
        each level first tries its previous active set, accepted only when it
        passes the level's KKT check (see :mod:`solver.warm_start`). Needs
        ``options.polish``.

    Returns
    -------
    Result

    Raises
    ------
    ValueError
        For invalid input (naming the level and field) or an unknown method.

    Notes
    -----
    BLAS runs with one thread during the call, and the previous thread counts
    are restored after it (see :mod:`solver.threads` for the way out,
    ``HLSP_BLAS_THREADS=keep`` or ``solver.set_blas_threads(None)``).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    options = Options() if options is None else options
    if not isinstance(options, Options):
        raise ValueError(f"options must be solver.Options, got {type(options).__name__}")
    if warm_start is not None and not isinstance(warm_start, WarmStart):
        raise ValueError("warm_start must be a solver.WarmStart (Result.warm_start), "
                         f"got {type(warm_start).__name__}")
    t_start = time.perf_counter()
    levels, n = validate_levels(levels, n)
    std = [standardize(lvl, n) for lvl in levels]
    sizes = [(lvl.n_eq, lvl.n_in, n if lvl.x_lb is not None else 0) for lvl in levels]
    record = WarmStart()
    x, infos, mults = _solve_levels(std, n, method, options, sizes, warm_start, record)
    res = _make_result(levels, std, x, infos, mults, options, time.perf_counter() - t_start)
    res.warm_start = record
    return res


def _solve_levels(std: list[StandardLevel], n: int, method: str, options: Options, sizes,
                  warm_start: WarmStart | None = None, record: WarmStart | None = None):
    """Algorithm 1: levels in order, IPM, then active-set assembly (section 3.3)."""
    x = np.zeros(n)
    want_mult = options.multipliers
    if method == "snf":
        space = SchurSubspace(n, options)
    else:
        space = NullspaceSubspace(n, options, method, keep_stages=want_mult)
    capacity = sum(sl.mi for sl in std)
    inactive = InactiveSet(n, capacity)
    work = np.empty(capacity * n)  # projected inequality rows of the current level
    xi = options.activation_threshold
    infos, mults = [], []
    with_rows = [k for k, sl in enumerate(std) if sl.me or sl.mi]
    last_with_rows = with_rows[-1] if with_rows else -1
    for k, sl in enumerate(std):
        t0 = time.perf_counter()
        nr = space.n_free
        info = {"iterations": 0, "kkt": 0.0, "n_remaining": nr, "method": "skipped",
                "status": "skipped", "active_e": _NO_ROWS, "active_g": _NO_ROWS, "n_virtual": 0}
        if nr == 0 or (sl.me == 0 and sl.mi == 0):
            info["time"] = time.perf_counter() - t0
            infos.append(info)
            if want_mult:
                mults.append(None)
            continue
        if sl.me == 0 and not want_mult and (
                sl.G @ x - sl.g >= -HOLD_TOL * (sl.g_norm + np.abs(sl.g))).all():
            # every row already holds (a trust region, limits not reached; rounding
            # aside): x is optimal, nothing becomes active and the rows join the
            # inactive set as they are
            # the form rule (28) as the IPM path would apply it: rows the active set
            # already fixes (zero after projection) are not counted
            live = (int(np.count_nonzero(space.project(inactive.A, 1.0).any(axis=1)))
                    if inactive.m else 0)
            info.update(method=space.linear_solver(live, 0, sl.mi).name, status="converged")
            if record is not None:
                record.record(k, _NO_KEYS, _NO_KEYS)
            if k < last_with_rows:
                inactive.add(k, sl.G, sl.g, sl.g_src, sl.g_idx, sl.g_side, sl.g_norm)
            info["time"] = time.perf_counter() - t0
            infos.append(info)
            continue
        # project this level and the inactive set on the remaining variables,
        # straight into the work array: [level rows; inactive rows]
        mi, nc = sl.mi, space.n_cols
        mh = inactive.m
        A = work[: (mi + mh) * nc].reshape(mi + mh, nc)
        if mh:
            space.project(inactive.A, 1.0, out=A[mi:])
            # rows the active set already fixes cannot move: they stay satisfied
            frozen = ~A[mi:].any(axis=1)
            if frozen.any():
                kept = A[mi:][~frozen]
                inactive.remove(frozen)
                mh = inactive.m
                A = work[: (mi + mh) * nc].reshape(mi + mh, nc)
                A[mi:] = kept
        space.project(sl.G, sl.g_norm, out=A[:mi])
        r0 = np.concatenate((sl.G @ x - sl.g, inactive.A @ x - inactive.b))
        row_scale = np.concatenate((np.where(sl.g_norm > 0, sl.g_norm, 1.0), np.ones(mh)))
        linear = space.linear_solver(mh, sl.me, mi)
        own_keys = row_keys(k, sl.g_src, sl.g_idx, sl.g_side)
        hard_keys = row_keys(inactive.level, inactive.src, inactive.idx, inactive.side)
        guess = None if warm_start is None else warm_start.guess(k, own_keys, hard_keys)
        E_level, e_level = space.project(sl.E, sl.e_norm), sl.E @ x - sl.e
        res = solve_level(E_level, e_level, A, r0, mi, row_scale,
                          linear, options, fixed=space.fixed_rows(), guess=guess)
        if not res.converged and options.polish:
            res = _retry_level(res, E_level, e_level, A, r0, mi, row_scale, linear, space,
                               options)
        x = x + space.lift(res.z)
        info.update(iterations=res.iterations, kkt=res.kkt_norm, method=res.form or linear.name,
                    status="converged" if res.converged else "max_iter")
        if not res.converged:
            log.debug("level %d stopped at the iteration cap (kkt %.3g)", k + 1, res.kkt_norm)
        w_g, lam_g = res.w[:mi], res.lam[:mi]
        w_h, lam_h = res.w[mi:], res.lam[mi:]
        if want_mult:
            # level objective gradient (v = -lam_g is the violation) minus the inactive rows' share
            y = sl.E.T @ res.r_eq - sl.G.T @ lam_g - inactive.A.T @ lam_h
            mults.append(level_multipliers(k, y, inactive, lam_h, space, sizes))

        # 1. virtual level: saturated inactive rows with significant multipliers (23)
        act_h = (w_h < xi) & (lam_h > xi)
        viol = (w_g < xi * row_scale[:mi]) & (lam_g > xi * row_scale[:mi])
        info["active_e"] = np.arange(sl.me)
        info["active_g"] = viol.nonzero()[0]
        info["n_virtual"] = int(np.count_nonzero(act_h))
        if record is not None:  # rows on their bound with a multiplier, and violated rows
            on_bound = w_h < 1e-2 * lam_h
            record.record(k, hard_keys[on_bound], own_keys[lam_g > w_g])
        if k >= last_with_rows:
            # no level below has rows: the active-set update would serve nobody
            info["time"] = time.perf_counter() - t0
            infos.append(info)
            continue
        # 2. the level's own active set: equalities and violated inequalities (24)
        rows = np.vstack((sl.E, sl.G[viol])) if viol.any() else sl.E
        norms = np.concatenate((sl.e_norm, sl.g_norm[viol]))
        owner = None  # origins of the active rows, for the multipliers only
        if want_mult:
            owner = np.column_stack((np.full(rows.shape[0], k),
                                     np.concatenate((sl.e_src, sl.g_src[viol])),
                                     np.concatenate((sl.e_idx, sl.g_idx[viol])),
                                     np.concatenate((np.ones(sl.me), sl.g_side[viol]))))
        dependency = None
        if res.converged:
            # the level's stationarity: a dependency among the rows it activates
            dependency = np.concatenate((-lam_h[act_h], res.r_eq, -lam_g[viol]))
        if act_h.any():
            # 1. before them, the virtual level; a stored row is side * a / scale: its
            # multiplier acts on a with side / scale. One nullspace update takes both
            # (the nullspace of the union; one factorisation instead of two)
            rows = np.vstack((inactive.A[act_h], rows))
            norms = np.concatenate((np.ones(int(act_h.sum())), norms))
            if want_mult:
                virtual = np.column_stack((inactive.level[act_h], inactive.src[act_h],
                                           inactive.idx[act_h],
                                           inactive.side[act_h] / inactive.scale[act_h]))
                owner = np.vstack((virtual, owner))
            inactive.remove(act_h)
        space.add_active(rows, norms, owner, dependency, own=sl.me + int(viol.sum()))
        # 3. satisfied inequalities join the inactive set (bounds merge)
        sat = ~viol
        inactive.add(k, sl.G[sat], sl.g[sat], sl.g_src[sat], sl.g_idx[sat], sl.g_side[sat],
                     sl.g_norm[sat])
        info["time"] = time.perf_counter() - t0
        infos.append(info)
    return x, infos, (mults if want_mult else None)


def _retry_level(res, E, e, A, r0, mi, row_scale, linear, space, options):
    """A level stopped at the cap, solved once more (so up to 2 ``max_iter`` iterations).

    * Stalled near its optimum (KKT residual below :data:`STALL_KKT`) with NIPM-nf: the
      normal equations square the condition number, and on ill-conditioned levels their
      KKT residual stalls at its rounding level (2.4e-10 against 1e-10 on
      ``cartpole_oc_n204``) where the least-squares form converges: solved in that form.
    * Otherwise, far from it: started again with the hard rows' multipliers at the scale
      of the level's gradient (badly scaled QPs, see :func:`solver.ipm.solve_level`).

    The retry's result is kept when it converged or ended with a smaller KKT residual.
    There is no retry when the scaled start raises no hard row's multiplier above its
    unit start (a level of modest gradient): it would repeat the first run exactly (the
    velocity level of the push in ``examples/push_recovery.py``: half of its slowest
    tick). The warm start's guess is not tried again either: it failed the first time,
    on the same rows.
    """
    fallback = space.fallback_solver(linear) if res.kkt_norm < STALL_KKT else None
    if fallback is not None:
        again = solve_level(E, e, A, r0, mi, row_scale, fallback, options,
                            fixed=space.fixed_rows())
    else:
        unit = np.min(np.maximum(row_scale[mi:], 1e-8), initial=np.inf)  # the unit start
        if hard_multiplier_start(E, e, A, r0, mi) <= unit:
            return res
        again = solve_level(E, e, A, r0, mi, row_scale, linear, options,
                            fixed=space.fixed_rows(), scaled_start=True)
    again.iterations += res.iterations
    return again if again.converged or again.kkt_norm < res.kkt_norm else res


def level_multipliers(k, y, inactive, lam_h, space, sizes) -> LevelMultipliers:
    """Multipliers of level ``k``: inactive rows from the IPM, active rows from ``space``.

    ``y`` is the level's objective gradient minus the inactive rows' share.
    """
    out = LevelMultipliers(eq=[np.zeros(s[0]) for s in sizes[:k]],
                           inequality=[np.zeros(s[1]) for s in sizes[:k]],
                           bounds=[np.zeros(s[2]) for s in sizes[:k]])
    blocks = {SRC_EQ: out.eq, SRC_IN: out.inequality, SRC_BOUND: out.bounds}
    # inactive rows: stored row side * a / scale with multiplier lam
    for i in lam_h.nonzero()[0]:
        blocks[int(inactive.src[i])][int(inactive.level[i])][int(inactive.idx[i])] += (
            inactive.side[i] * lam_h[i] / inactive.scale[i])
    for (level, src, idx, sign), val in space.active_multipliers(y):
        blocks[int(src)][int(level)][int(idx)] += sign * val
    return out


def _dist(v: np.ndarray, lo: np.ndarray, up: np.ndarray) -> np.ndarray:
    return np.where(v > up, v - up, np.where(v < lo, v - lo, 0.0))


def _indices(*parts: np.ndarray) -> np.ndarray:
    """Sorted distinct row indices from index arrays (most of them empty)."""
    parts = [p for p in parts if p.size]
    if not parts:
        return np.zeros(0, dtype=int)
    idx = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return idx if idx.size == 1 else np.unique(idx)


def _make_result(levels, std, x, infos, mults, options, elapsed) -> Result:
    out = []
    for k, (lvl, sl, info) in enumerate(zip(levels, std, infos)):
        lr = LevelResult(name=lvl.name)
        f = 0.0
        if lvl.A_eq is not None:
            lr.eq_residual = lvl.A_eq @ x - lvl.b_eq
            f += float(lr.eq_residual @ lr.eq_residual)
        if lvl.A_in is not None:
            lr.in_violation = _dist(lvl.A_in @ x, lvl.lb, lvl.ub)
            f += float(lr.in_violation @ lr.in_violation)
        if lvl.x_lb is not None:
            lr.bound_violation = _dist(x, lvl.x_lb, lvl.x_ub)
            f += float(lr.bound_violation @ lr.bound_violation)
        lr.f = f
        lr.iterations = info["iterations"]
        lr.kkt_norm = info["kkt"]
        lr.n_remaining = info["n_remaining"]
        lr.method = info["method"]
        lr.status = info["status"]
        lr.time = info["time"]
        lr.n_virtual = info["n_virtual"]
        ae, ag = info["active_e"], info["active_g"]
        e_src, e_idx = sl.e_src[ae], sl.e_idx[ae]
        g_src, g_idx = sl.g_src[ag], sl.g_idx[ag]
        lr.active_eq = e_idx[e_src == SRC_EQ]  # A_eq rows come first, in order
        lr.active_in = _indices(e_idx[e_src == SRC_IN], g_idx[g_src == SRC_IN])
        lr.active_bounds = _indices(e_idx[e_src == SRC_BOUND], g_idx[g_src == SRC_BOUND])
        out.append(lr)
    capped = [k + 1 for k, lr in enumerate(out) if lr.status == "max_iter"]
    iterations = sum(lr.iterations for lr in out)
    if capped:
        status = "max_iter"
        message = (f"levels {capped} stopped at the iteration cap ({options.max_iter}); "
                   "their optimality is not certified")
    else:
        status = "solved"
        message = f"solved {len(out)} levels in {iterations} Newton iterations"
    return Result(x=x, success=not capped, status=status, message=message, levels=out,
                  iterations=iterations, time=elapsed, multipliers=mults)
