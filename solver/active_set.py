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
    removing rows does not allocate large arrays at every level.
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
        self._bound_slot: dict[tuple[int, int], int] = {}

    @property
    def A(self) -> np.ndarray:
        """The stored (normalised) rows, shape ``(m, n)``."""
        return self._A[: self.m]

    def remove(self, mask: np.ndarray) -> None:
        """Drop the rows where ``mask`` is true."""
        keep = np.flatnonzero(~mask)
        np.take(self._A[: self.m], keep, axis=0, out=self._spare[: keep.size])
        self._A, self._spare = self._spare, self._A
        self.m = keep.size
        self.b = self.b[keep]
        self.level, self.src, self.idx = self.level[keep], self.src[keep], self.idx[keep]
        self.side, self.scale = self.side[keep], self.scale[keep]
        self._bound_slot = {
            (int(i), int(s)): k
            for k, (i, s) in enumerate(zip(self.idx, self.side))
            if self.src[k] == SRC_BOUND
        }

    def add(self, level: int, G: np.ndarray, g: np.ndarray, src: np.ndarray,
            idx: np.ndarray, side: np.ndarray) -> None:
        """Add satisfied rows of ``level``; bounds on the same variable and side merge."""
        if g.size == 0:
            return
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        new = norms > 0.0  # a zero row that is satisfied stays satisfied: nothing to keep
        for k in np.flatnonzero(src == SRC_BOUND):
            slot = self._bound_slot.get((int(idx[k]), int(side[k])))
            if slot is not None:
                new[k] = False
                if g[k] > self.b[slot]:  # tighter bound wins
                    self.b[slot] = g[k]
                    self.level[slot] = level
        sel = np.flatnonzero(new)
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
        for j, k in enumerate(sel):
            if src[k] == SRC_BOUND:
                self._bound_slot[(int(idx[k]), int(side[k]))] = start + j
