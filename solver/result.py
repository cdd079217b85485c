"""Result objects of :func:`solver.solve`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .warm_start import WarmStart

__all__ = ["LevelResult", "LevelMultipliers", "Result"]

# shared read-only empty defaults (a fresh array per field made results slow to build)
_EMPTY_F = np.zeros(0)
_EMPTY_F.flags.writeable = False
_EMPTY_I = np.zeros(0, dtype=int)
_EMPTY_I.flags.writeable = False


@dataclass
class LevelResult:
    """What one priority level got.

    Attributes
    ----------
    name : str
        The level's name.
    f : float
        Objective ``||A_eq x - b_eq||^2 + ||dist(A_in x, [lb, ub])||^2 +
        ||dist(x, [x_lb, x_ub])||^2`` at the solution.
    eq_residual : numpy.ndarray
        ``A_eq x - b_eq``.
    in_violation : numpy.ndarray
        Signed violation of each ``A_in`` row: ``A_in x - ub`` above, ``A_in x - lb``
        below (negative), 0 inside.
    bound_violation : numpy.ndarray
        The same for the variable bounds (empty when the level has none).
    iterations : int
        Newton iterations spent on this level.
    kkt_norm : float
        Infinity norm of the projected KKT residual when the level stopped.
    n_remaining : int
        Remaining variables (columns of the accumulated nullspace basis) when the
        level was solved.
    active_eq, active_in, active_bounds : numpy.ndarray
        Indices of the level's rows that entered its active set (all equality
        rows; the violated inequality rows and bounds).
    n_virtual : int
        Higher-level inequalities activated in the virtual level before this
        level's own active set.
    method : str
        ``"nf"``, ``"ls"``, ``"snf"`` or ``"skipped"`` (no variable left or an
        empty level).
    status : str
        ``"converged"``, ``"max_iter"`` or ``"skipped"``.
    time : float
        Wall time in seconds spent on this level (IPM and active-set update).
    """

    name: str
    f: float = 0.0
    eq_residual: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    in_violation: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    bound_violation: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    iterations: int = 0
    kkt_norm: float = 0.0
    n_remaining: int = 0
    active_eq: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    active_in: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    active_bounds: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    n_virtual: int = 0
    method: str = "skipped"
    status: str = "skipped"
    time: float = 0.0


@dataclass
class LevelMultipliers:
    """Lagrange multipliers of level ``k``'s problem (paper eq. (21), appendix A).

    For the level's objective gradient
    ``g_k = A_eq_k^T r_eq_k + A_in_k^T viol_k + viol_bounds_k`` the stationarity

        ``g_k = sum_{j < k} (A_eq_j^T eq[j] + A_in_j^T inequality[j] + bounds[j])``

    holds, where ``eq[j]``, ``inequality[j]``, ``bounds[j]`` are the multipliers
    of level ``j``'s rows (signed: positive when a lower side pushes, negative for
    an upper side; zero for rows that do not act). Lists are indexed by level
    ``j = 0 .. k-1`` (0-based).
    """

    eq: list[np.ndarray]
    inequality: list[np.ndarray]
    bounds: list[np.ndarray]


@dataclass
class Result:
    """Solution of a hierarchical least-squares program.

    Attributes
    ----------
    x : numpy.ndarray
        The solution, shape ``(n,)``.
    success : bool
        True when every solved level converged.
    status : str
        ``"solved"``, or ``"max_iter"`` when some level hit the iteration cap.
    message : str
        Human-readable summary.
    levels : list of LevelResult
        One entry per level, highest priority first.
    iterations : int
        Total Newton iterations (the scipy name ``nit`` is an alias).
    time : float
        Wall time of the solve in seconds.
    multipliers : list of LevelMultipliers or None
        Only with ``Options(multipliers=True)``: one entry per level.
    warm_start : WarmStart or None
        The active sets this solve ended with, to pass as ``solve(...,
        warm_start=...)`` to the next, similar problem.
    """

    x: np.ndarray
    success: bool
    status: str
    message: str
    levels: list[LevelResult]
    iterations: int
    time: float
    multipliers: list[LevelMultipliers] | None = None
    warm_start: "WarmStart | None" = None

    @property
    def nit(self) -> int:
        """Total Newton iterations (scipy.optimize naming)."""
        return self.iterations

    @property
    def f(self) -> np.ndarray:
        """Objectives of all levels as an array."""
        return np.array([lv.f for lv in self.levels])
