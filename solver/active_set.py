"""The inactive set and the active-set assembly after each level (paper 3.3).

After level ``l`` converged:

1. *virtual level* ``l*``: inactive rows of higher levels that are saturated
   and carry a significant multiplier (``w < xi`` and ``lam > xi``, eq. (23))
   become active; they are removed from the inactive set;
2. *level active set* ``A_l``: the level's equalities and its violated
   inequalities (``w < xi`` and ``v < -xi``, eq. (24));
3. the level's other inequalities join the inactive set; a bound on a variable
   that is already bounded on the same side only tightens that bound.

The inactive set stores rows normalised to unit norm (they are constraints,
not objectives, so their scaling is free) together with their origin.
"""

from __future__ import annotations

import numpy as np

from .standard_form import SRC_BOUND

__all__ = ["InactiveSet"]


class InactiveSet:
    """Rows ``a x >= b`` of higher levels kept feasible by the barrier.

    Rows live in a preallocated buffer (``capacity`` rows) so that adding and
    removing rows does not allocate large arrays at every level. Bounds are found
    by variable and side in a small table, for merging.
    """

    def __init__(self, n: int, capacity: int):
        self._A = np.empty((max(capacity, 1), n))
        self._spare = np.empty_like(self._A)
        self.m = 0
        self.b = np.zeros(0)
        # origin: level, source block, row / variable index, side (+1 lower, -1 upper)
        self.level = np.zeros(0, dtype=int)
        self.src = np.zeros(0, dtype=int)
        self.idx = np.zeros(0, dtype=int)
        self.side = np.zeros(0, dtype=int)
        self.scale = np.zeros(0)  # norm the original row was divided by
        self._slot = np.full((n, 2), -1)  # row holding the bound of (variable, side), or -1

    @property
    def A(self) -> np.ndarray:
        """The stored (normalised) rows, shape ``(m, n)``."""
        return self._A[: self.m]

    @staticmethod
    def _side_index(side: np.ndarray) -> np.ndarray:
        return (1 - side) // 2  # +1 (lower) -> 0, -1 (upper) -> 1

    def _index_bounds(self) -> None:
        self._slot[:] = -1
        rows = (self.src == SRC_BOUND).nonzero()[0]
        self._slot[self.idx[rows], self._side_index(self.side[rows])] = rows

    def remove(self, mask: np.ndarray) -> None:
        """Drop the rows where ``mask`` is true."""
        keep = (~mask).nonzero()[0]
        np.take(self._A[: self.m], keep, axis=0, out=self._spare[: keep.size])
        self._A, self._spare = self._spare, self._A
        self.m = keep.size
        self.b = self.b[keep]
        self.level, self.src, self.idx = self.level[keep], self.src[keep], self.idx[keep]
        self.side, self.scale = self.side[keep], self.scale[keep]
        self._index_bounds()

    def add(self, level: int, G: np.ndarray, g: np.ndarray, src: np.ndarray,
            idx: np.ndarray, side: np.ndarray, norms: np.ndarray) -> None:
        """Add satisfied rows of ``level``; bounds on the same variable and side merge.

        ``norms`` are the rows' norms (zero rows are dropped: a satisfied zero row
        stays satisfied).
        """
        if g.size == 0:
            return
        new = norms > 0.0
        bnd = (src == SRC_BOUND).nonzero()[0]
        if bnd.size:
            slot = self._slot[idx[bnd], self._side_index(side[bnd])]
            have = slot >= 0
            if have.any():
                rows, k = slot[have], bnd[have]
                new[k] = False
                tighter = g[k] > self.b[rows]  # the tighter bound wins
                self.b[rows[tighter]] = g[k[tighter]]
                self.level[rows[tighter]] = level
        sel = new.nonzero()[0]
        if sel.size == 0:
            return
        start = self.m
        np.divide(G[sel], norms[sel, None], out=self._A[start:start + sel.size])
        self.m += sel.size
        self.b = np.concatenate((self.b, g[sel] / norms[sel]))
        self.level = np.concatenate((self.level, np.full(sel.size, level)))
        self.src = np.concatenate((self.src, src[sel]))
        self.idx = np.concatenate((self.idx, idx[sel]))
        self.side = np.concatenate((self.side, side[sel]))
        self.scale = np.concatenate((self.scale, norms[sel]))
        b_new = sel[src[sel] == SRC_BOUND]
        if b_new.size:
            self._slot[idx[b_new], self._side_index(side[b_new])] = start + np.searchsorted(sel, b_new)
