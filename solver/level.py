"""One priority level of a hierarchical least-squares program (HLSP).

A level holds up to three blocks, each optional:

* equality rows ``A_eq x = b_eq`` (least squares),
* two-sided inequality rows ``lb <= A_in x <= ub`` (``+-inf`` allowed),
* bounds on single variables ``x_lb <= x <= x_ub`` (cheap and mergeable: joint
  limits, trust regions).

Level ``k`` minimises ``||A_eq x - b_eq||^2 + ||dist(A_in x, [lb, ub])||^2 +
||dist(x, [x_lb, x_ub])||^2`` over the minimisers of the levels above it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Level", "validate_levels"]


def _as_float_array(value, what: str, ndim: int) -> np.ndarray:
    try:
        # no copy when the input already is a float array: the solver never writes to it
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not numeric data ({exc})") from None
    if ndim == 1 and arr.ndim == 0:
        arr = arr.reshape(1)
    if ndim == 2 and arr.ndim == 1:
        # a single row given as a vector
        arr = arr.reshape(1, -1)
    if arr.ndim != ndim:
        raise ValueError(f"{what}: expected a {ndim}-d array, got shape {arr.shape}")
    return arr


@dataclass
class Level:
    """One priority level.

    Parameters
    ----------
    A_eq, b_eq : array_like, optional
        Equality rows ``A_eq x = b_eq`` minimised in the least-squares sense.
    A_in, lb, ub : array_like, optional
        Inequality rows ``lb <= A_in x <= ub``. A missing ``lb`` (``ub``) means
        ``-inf`` (``+inf``); infinite entries are allowed. Rows with
        ``lb == ub`` behave as equalities.
    x_lb, x_ub : array_like, optional
        Bounds on the variables themselves; ``+-inf`` entries mean "no bound".
    name : str, optional
        Used in error messages and results.

    Notes
    -----
    The arrays are converted to ``float`` (copied only when needed); the solver
    never modifies them.
    Shapes are checked by :func:`validate_levels` once ``n`` is known.
    """

    A_eq: np.ndarray | None = None
    b_eq: np.ndarray | None = None
    A_in: np.ndarray | None = None
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None
    x_lb: np.ndarray | None = None
    x_ub: np.ndarray | None = None
    name: str = ""
    _checked_n: int | None = field(default=None, repr=False, compare=False)

    @property
    def n_eq(self) -> int:
        """Number of equality rows (after validation)."""
        return 0 if self.A_eq is None else self.A_eq.shape[0]

    @property
    def n_in(self) -> int:
        """Number of two-sided inequality rows (after validation)."""
        return 0 if self.A_in is None else self.A_in.shape[0]

    def infer_n(self) -> int | None:
        """Number of variables implied by this level's arrays, or None."""
        for arr in (self.A_eq, self.A_in):
            if arr is not None:
                a = np.asarray(arr)
                if a.ndim == 2:
                    return a.shape[1]
                if a.ndim == 1:
                    return a.shape[0]
        for arr in (self.x_lb, self.x_ub):
            if arr is not None:
                return np.atleast_1d(np.asarray(arr)).shape[0]
        return None


def _label(level: Level, k: int) -> str:
    return f"level {k}" + (f" ({level.name!r})" if level.name else "")


def _check_finite(arr: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{what}: non-finite entry at index {tuple(int(i) for i in bad)}")


def _validated(level: Level, k: int, n: int) -> Level:
    lab = _label(level, k)
    out = Level(name=level.name)
    if (level.A_eq is None) != (level.b_eq is None):
        raise ValueError(f"{lab}: A_eq and b_eq must be given together")
    if level.A_eq is not None:
        A = _as_float_array(level.A_eq, f"{lab}, field A_eq", 2)
        b = _as_float_array(level.b_eq, f"{lab}, field b_eq", 1)
        if A.shape[0] == 0 and A.size == 0:
            A = A.reshape(0, n)
        if A.shape[1] != n:
            raise ValueError(f"{lab}, field A_eq: has {A.shape[1]} columns, expected n = {n}")
        if b.shape != (A.shape[0],):
            raise ValueError(f"{lab}, field b_eq: shape {b.shape}, expected ({A.shape[0]},)")
        _check_finite(A, f"{lab}, field A_eq")
        _check_finite(b, f"{lab}, field b_eq")
        out.A_eq, out.b_eq = A, b
    if level.A_in is not None:
        A = _as_float_array(level.A_in, f"{lab}, field A_in", 2)
        if A.shape[0] == 0 and A.size == 0:
            A = A.reshape(0, n)
        if A.shape[1] != n:
            raise ValueError(f"{lab}, field A_in: has {A.shape[1]} columns, expected n = {n}")
        m = A.shape[0]
        _check_finite(A, f"{lab}, field A_in")
        lo = np.full(m, -np.inf) if level.lb is None else _as_float_array(level.lb, f"{lab}, field lb", 1)
        up = np.full(m, np.inf) if level.ub is None else _as_float_array(level.ub, f"{lab}, field ub", 1)
        for arr, nm in ((lo, "lb"), (up, "ub")):
            if arr.shape != (m,):
                raise ValueError(f"{lab}, field {nm}: shape {arr.shape}, expected ({m},)")
            if np.any(np.isnan(arr)):
                raise ValueError(f"{lab}, field {nm}: NaN entry at index {int(np.argmax(np.isnan(arr)))}")
        if np.any(lo == np.inf) or np.any(up == -np.inf):
            raise ValueError(f"{lab}, fields lb/ub: lb = +inf or ub = -inf cannot be satisfied")
        bad = lo > up
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{lab}, fields lb/ub: lb > ub at row {i} ({lo[i]} > {up[i]})")
        out.A_in, out.lb, out.ub = A, lo, up
    elif level.lb is not None or level.ub is not None:
        raise ValueError(f"{lab}: lb/ub given without A_in")
    if level.x_lb is not None or level.x_ub is not None:
        lo = np.full(n, -np.inf) if level.x_lb is None else _as_float_array(level.x_lb, f"{lab}, field x_lb", 1)
        up = np.full(n, np.inf) if level.x_ub is None else _as_float_array(level.x_ub, f"{lab}, field x_ub", 1)
        for arr, nm in ((lo, "x_lb"), (up, "x_ub")):
            if arr.shape != (n,):
                raise ValueError(f"{lab}, field {nm}: shape {arr.shape}, expected ({n},)")
            if np.any(np.isnan(arr)):
                raise ValueError(f"{lab}, field {nm}: NaN entry at index {int(np.argmax(np.isnan(arr)))}")
        if np.any(lo == np.inf) or np.any(up == -np.inf):
            raise ValueError(f"{lab}, fields x_lb/x_ub: x_lb = +inf or x_ub = -inf cannot be satisfied")
        bad = lo > up
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{lab}, fields x_lb/x_ub: x_lb > x_ub for variable {i} ({lo[i]} > {up[i]})")
        out.x_lb, out.x_ub = lo, up
    out._checked_n = n
    return out


def validate_levels(levels, n: int | None = None) -> tuple[list[Level], int]:
    """Check and copy a list of levels; infer ``n`` when not given.

    Parameters
    ----------
    levels : sequence of Level
        The hierarchy, highest priority first.
    n : int, optional
        Number of variables; inferred from the first level that has arrays.

    Returns
    -------
    levels : list of Level
        Validated float copies (the inputs are untouched).
    n : int
        Number of variables.

    Raises
    ------
    ValueError
        Naming the level and the field for shape mismatches, NaN/inf in
        matrices, ``lb > ub`` or levels that disagree on ``n``.
    """
    levels = list(levels)
    for k, lvl in enumerate(levels, start=1):
        if not isinstance(lvl, Level):
            raise ValueError(f"level {k}: expected solver.Level, got {type(lvl).__name__}")
    if n is None:
        for lvl in levels:
            n = lvl.infer_n()
            if n is not None:
                break
        if n is None:
            n = 0
    if not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    n = int(n)
    return [_validated(lvl, k, n) for k, lvl in enumerate(levels, start=1)], n
