"""Warm start: the active sets of one solve as the first guess of the next.

In real-time control consecutive HLSPs differ little, and so do their active
sets. After every level the solver records which rows acted: the inactive rows
of higher levels that ended saturated, and the level's own inequality rows that
ended violated. A row is named by a key built from its origin (level, block,
row or variable index, side), so the record survives changes of the numbers.

Given such a record, each level first tries the previous tick's active set with
the active-set refinement of :mod:`solver.polish`, before any Newton iteration.
The refined point is accepted only when it passes the level's full KKT check,
so a wrong guess costs its active-set rounds (at most 20) and changes nothing
else: the interior point method then runs as in a cold start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["WarmStart", "row_keys"]

_IDX_BITS = 1 << 24  # room for row / variable indices below 16.7 million


def row_keys(level: np.ndarray | int, src: np.ndarray, idx: np.ndarray,
             side: np.ndarray) -> np.ndarray:
    """One integer per row naming its origin: (level, block, index, side)."""
    lvl = np.asarray(level, dtype=np.int64)
    return ((lvl * 4 + np.asarray(src, dtype=np.int64)) * _IDX_BITS
            + np.asarray(idx, dtype=np.int64)) * 2 + (np.asarray(side) > 0)


@dataclass
class WarmStart:
    """Active sets a solve ended with, per level (keys from :func:`row_keys`).

    Attributes
    ----------
    saturated : list of numpy.ndarray
        Per level: inactive rows of higher levels on their bound at the level's
        optimum.
    violated : list of numpy.ndarray
        Per level: the level's own inequality rows left violated.
    """

    saturated: list = field(default_factory=list)
    violated: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(self.saturated) != len(self.violated):
            raise ValueError("WarmStart: saturated and violated need one entry per level")
        # the lookups need sorted keys (a record built by hand need not be)
        self.saturated = [np.sort(np.asarray(k, dtype=np.int64)) for k in self.saturated]
        self.violated = [np.sort(np.asarray(k, dtype=np.int64)) for k in self.violated]

    def record(self, k: int, saturated: np.ndarray, violated: np.ndarray) -> None:
        """Store level ``k``'s active rows (keys)."""
        while len(self.saturated) <= k:
            self.saturated.append(np.zeros(0, dtype=np.int64))
            self.violated.append(np.zeros(0, dtype=np.int64))
        self.saturated[k] = np.sort(saturated)
        self.violated[k] = np.sort(violated)

    def guess(self, k: int, own_keys: np.ndarray, hard_keys: np.ndarray):
        """Masks ``(saturated, violated)`` over the level's rows ``[own; hard]``, or None.

        None when level ``k`` has no record.
        """
        if k >= len(self.saturated):
            return None
        sat = np.zeros(own_keys.size + hard_keys.size, dtype=bool)
        viol = np.zeros_like(sat)
        sat[own_keys.size:] = _member(hard_keys, self.saturated[k])
        viol[:own_keys.size] = _member(own_keys, self.violated[k])
        return sat, viol


def _member(keys: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``keys`` found in the sorted array ``ref`` (faster than np.isin at these sizes)."""
    if ref.size == 0 or keys.size == 0:
        return np.zeros(keys.size, dtype=bool)
    pos = np.minimum(np.searchsorted(ref, keys), ref.size - 1)
    return ref[pos] == keys
