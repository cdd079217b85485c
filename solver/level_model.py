"""What a linearised hierarchy predicts: every level's objective at a tangent step.

The S-HLSP's ratio test compares these predictions with the nonlinear objectives
(:mod:`solver.sequential`), and the second-order mode reads the rows each level holds
(:mod:`solver.hierarchical_newton`). A level's objective is
``||A_eq dx - b_eq||^2 + ||dist(A_in dx, [lb, ub])||^2 + ||dist(dx, [x_lb, x_ub])||^2``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .level import Level

__all__ = ["level_objectives_at_zero", "level_objectives_at", "predicted_objectives"]


def level_objectives_at_zero(levels: Sequence[Level]) -> np.ndarray:
    """Objectives ``f_k`` of linearised levels at ``dx = 0`` (the nonlinear residuals)."""
    packed = getattr(levels, "objectives_at_zero", None)   # solver.packed.PackedLevels
    if packed is not None:
        return packed()
    out = np.zeros(len(levels))
    for k, lvl in enumerate(levels):
        f = 0.0
        if lvl.b_eq is not None:
            b = np.asarray(lvl.b_eq, dtype=float)
            f += float(b @ b)
        if lvl.A_in is not None:
            d = _violation_at_zero(lvl)
            f += float(d @ d)
        if lvl.x_lb is not None or lvl.x_ub is not None:
            lo = -np.inf if lvl.x_lb is None else np.asarray(lvl.x_lb, dtype=float)
            up = np.inf if lvl.x_ub is None else np.asarray(lvl.x_ub, dtype=float)
            d = np.atleast_1d(np.maximum(lo, 0.0) + np.minimum(up, 0.0))
            f += float(d @ d)
        out[k] = f
    return out


def _violation_at_zero(lvl: Level) -> np.ndarray:
    """``dist(0, [lb, ub])`` of the inequality rows, signed like ``A x - bound``."""
    m = np.asarray(lvl.A_in).shape[0] if np.ndim(lvl.A_in) == 2 else 1
    lo = np.full(m, -np.inf) if lvl.lb is None else np.broadcast_to(
        np.asarray(lvl.lb, dtype=float), (m,))
    up = np.full(m, np.inf) if lvl.ub is None else np.broadcast_to(
        np.asarray(lvl.ub, dtype=float), (m,))
    # below lb (lb > 0): the row value minus lb is -lb; above ub (ub < 0): -ub
    return -(np.maximum(lo, 0.0) + np.minimum(up, 0.0))


def level_objectives_at(levels: Sequence[Level], dx: np.ndarray) -> np.ndarray:
    """Objectives of linearised levels at the step ``dx`` (their first-order model)."""
    dx = np.asarray(dx, dtype=float)
    packed = getattr(levels, "objectives_at", None)        # solver.packed.PackedLevels
    if packed is not None:
        return packed(dx)
    out = np.zeros(len(levels))
    for k, lvl in enumerate(levels):
        f = 0.0
        if lvl.A_eq is not None:
            e = np.asarray(lvl.A_eq, float) @ dx - np.asarray(lvl.b_eq, float)
            f += float(e @ e)
        if lvl.A_in is not None:
            a = np.asarray(lvl.A_in, float) @ dx
            m = a.size
            lo = np.full(m, -np.inf) if lvl.lb is None else np.broadcast_to(
                np.asarray(lvl.lb, float), (m,))
            up = np.full(m, np.inf) if lvl.ub is None else np.broadcast_to(
                np.asarray(lvl.ub, float), (m,))
            d = np.maximum(lo - a, 0.0) + np.maximum(a - up, 0.0)
            f += float(d @ d)
        if lvl.x_lb is not None or lvl.x_ub is not None:
            lo = -np.inf if lvl.x_lb is None else np.asarray(lvl.x_lb, float)
            up = np.inf if lvl.x_ub is None else np.asarray(lvl.x_ub, float)
            d = np.maximum(lo - dx, 0.0) + np.maximum(dx - up, 0.0)
            f += float(d @ d)
        out[k] = f
    return out


def predicted_objectives(levels: Sequence[Level], dx: np.ndarray,
                         own_curvature: dict | None = None) -> np.ndarray:
    """Every level's objective after the step by its Taylor model.

    The first-order model (:func:`level_objectives_at`), plus ``dx^T C_k dx`` for
    the levels given a second-order model (``own_curvature[k] = C_k``, the
    residual-weighted row Hessians).
    """
    out = level_objectives_at(levels, dx)
    for k, C in (own_curvature or {}).items():
        out[k] += float(dx @ C @ dx)
    return out


def _active_rows(lvl: Level, nx: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a level that act at ``dx = 0`` (equalities, violated inequalities), with
    their residuals."""
    n = None
    rows, res = [], []
    if lvl.A_eq is not None:
        A = np.asarray(lvl.A_eq, float)
        rows.append(A)
        res.append(-np.asarray(lvl.b_eq, float))
        n = A.shape[1]
    if lvl.A_in is not None:
        A = np.asarray(lvl.A_in, float)
        v = _violation_at_zero(lvl)
        act = v != 0
        rows.append(A[act])
        res.append(v[act])
        n = A.shape[1]
    if n is None:
        return np.zeros((0, nx)), np.zeros(0)
    return np.vstack(rows), np.concatenate(res)


# ----------------------------------------------------------------------------- one step
