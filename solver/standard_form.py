"""The standard form the interior-point method works on.

Every level becomes

* equality rows ``E x = e`` (its ``A_eq`` rows, plus inequality rows and bounds
  with ``lo == up``: their one-sided squared violation equals the squared
  equality residual), and
* one-sided rows ``G x >= g`` (a two-sided row gives one row per finite side,
  the upper side negated; rows with two infinite sides are dropped).

Each row remembers where it came from (block, row or variable index, side) so
that violations and multipliers can be reported in the user's terms and bounds
on the same variable can be merged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .level import Level

__all__ = ["StandardLevel", "standardize", "SRC_EQ", "SRC_IN", "SRC_BOUND"]

#: row origin codes
SRC_EQ, SRC_IN, SRC_BOUND = 0, 1, 2


@dataclass
class StandardLevel:
    """A level in standard form (see module docstring)."""

    E: np.ndarray        # (me, n)
    e: np.ndarray        # (me,)
    e_src: np.ndarray    # (me,) origin block code
    e_idx: np.ndarray    # (me,) row (or variable) index in that block
    G: np.ndarray        # (mi, n) rows of G x >= g
    g: np.ndarray        # (mi,)
    g_src: np.ndarray    # (mi,) SRC_IN or SRC_BOUND
    g_idx: np.ndarray    # (mi,) row or variable index
    g_side: np.ndarray   # (mi,) +1: lower side (a x >= lo), -1: upper side (-a x >= -up)
    e_norm: np.ndarray = None  # row norms of E
    g_norm: np.ndarray = None  # row norms of G

    def __post_init__(self) -> None:
        self.e_norm = np.sqrt(np.einsum("ij,ij->i", self.E, self.E))
        self.g_norm = np.sqrt(np.einsum("ij,ij->i", self.G, self.G))

    @property
    def me(self) -> int:
        return self.E.shape[0]

    @property
    def mi(self) -> int:
        return self.G.shape[0]


def standardize(level: Level, n: int) -> StandardLevel:
    """Convert a validated :class:`~solver.level.Level` to standard form."""
    E_parts, e_parts, e_src, e_idx = [], [], [], []
    G_parts, g_parts, g_src, g_idx, g_side = [], [], [], [], []
    if level.A_eq is not None and level.A_eq.shape[0]:
        m = level.A_eq.shape[0]
        E_parts.append(level.A_eq)
        e_parts.append(level.b_eq)
        e_src.append(np.full(m, SRC_EQ))
        e_idx.append(np.arange(m))

    def add_two_sided(A, lo, up, src):
        """Rows of ``A`` (None: the identity, for bounds) between ``lo`` and ``up``."""
        def rows_of(idx):
            if A is not None:
                return A[idx]
            out = np.zeros((idx.size, n))
            out[np.arange(idx.size), idx] = 1.0
            return out

        twin = lo == up
        if twin.any():
            rows = twin.nonzero()[0]
            E_parts.append(rows_of(rows))
            e_parts.append(lo[rows])
            e_src.append(np.full(rows.size, src))
            e_idx.append(rows)
        low = (np.isfinite(lo) & ~twin).nonzero()[0]
        upp = (np.isfinite(up) & ~twin).nonzero()[0]
        if low.size:
            G_parts.append(rows_of(low))
            g_parts.append(lo[low])
            g_src.append(np.full(low.size, src))
            g_idx.append(low)
            g_side.append(np.ones(low.size, dtype=int))
        if upp.size:
            G_parts.append(-rows_of(upp))
            g_parts.append(-up[upp])
            g_src.append(np.full(upp.size, src))
            g_idx.append(upp)
            g_side.append(-np.ones(upp.size, dtype=int))

    if level.A_in is not None and level.A_in.shape[0]:
        add_two_sided(level.A_in, level.lb, level.ub, SRC_IN)
    if level.x_lb is not None:
        add_two_sided(None, level.x_lb, level.x_ub, SRC_BOUND)

    def cat(parts, shape):
        return np.concatenate(parts) if parts else np.zeros(shape)

    def cati(parts):
        return np.concatenate(parts).astype(int) if parts else np.zeros(0, dtype=int)

    return StandardLevel(
        E=np.vstack(E_parts) if E_parts else np.zeros((0, n)),
        e=cat(e_parts, 0),
        e_src=cati(e_src),
        e_idx=cati(e_idx),
        G=np.vstack(G_parts) if G_parts else np.zeros((0, n)),
        g=cat(g_parts, 0),
        g_src=cati(g_src),
        g_idx=cati(g_idx),
        g_side=cati(g_side),
    )
