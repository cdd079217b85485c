"""Hypothesis strategies for random degenerate HLSPs.

Every number is drawn through hypothesis (so a failing example shrinks to a small one),
and the distribution leans towards the hard cases: several levels and several variables
in most examples, rank-deficient blocks, duplicate and zero rows, ``lo == up`` rows,
contradictory pairs, row scales over 1e-3..1e3, lower levels pushing against higher-level
bounds, and levels that use up the freedom. Level 1 is feasible around a drawn point.
"""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from solver import Level

#: derandomised for a reproducible CI; ``HLSP_PROPERTY_RANDOM=1`` explores new examples
SETTINGS = dict(deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                derandomize=os.environ.get("HLSP_PROPERTY_RANDOM", "") != "1")

#: entries are multiples of 1/16 in [-1, 1] (scaled by 3 in matrices): exact zeros and exact
#: dependencies occur, rows of norm 1e-10 that only rounding tells from zero do not
_UNIT = st.integers(-16, 16).map(lambda i: i / 16.0)
_EXP = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False, width=64)
_FRAC = st.integers(0, 16).map(lambda i: i / 16.0)
_KINDS = ["mixed", "in", "eq", "lowrank", "bounds", "mixed", "in", "empty"]


def _matrix(draw, m: int, n: int) -> np.ndarray:
    return 3.0 * draw(hnp.arrays(np.float64, (m, n), elements=_UNIT))


@st.composite
def hlsps(draw, max_n: int = 8, max_levels: int = 5):
    """``(levels, n)`` of a random degenerate HLSP."""
    # one variable / one level only when a 0..15 draw hits 11 (a value hypothesis does
    # not favour), otherwise uniform over the rest
    n = 1 if draw(st.integers(0, 15)) == 11 else draw(st.integers(2, max_n))
    p = 1 if draw(st.integers(0, 15)) == 11 else draw(st.integers(2, max_levels))
    x_feas = 0.5 * draw(hnp.arrays(np.float64, n, elements=_UNIT))
    levels = []
    for k in range(p):
        kind = draw(st.sampled_from(_KINDS))
        lv = {}
        if kind in ("eq", "mixed", "lowrank"):
            m = draw(st.integers(0 if kind == "mixed" else 1, n + 2))
            if kind == "lowrank" and m:
                r = draw(st.integers(1, max(1, min(m, n) - 1)))
                A = _matrix(draw, m, r) @ _matrix(draw, r, n) / 3.0
            else:
                A = _matrix(draw, m, n)
            b = _matrix(draw, m, 1)[:, 0]
            if m >= 2 and draw(st.booleans()):
                A[1] = A[0]                       # duplicate row, other right-hand side
            if m >= 1 and draw(st.booleans()):
                A[-1] = 0.0                       # zero row
            lv.update(A_eq=A, b_eq=b)
        if kind in ("in", "mixed"):
            m = draw(st.integers(1, 2 * n + 2))
            scale = 10.0 ** draw(hnp.arrays(np.float64, (m, 1), elements=_EXP))
            A = _matrix(draw, m, n) * scale
            c = A @ x_feas
            width = np.abs(c).max(initial=1.0)
            lo = c - draw(hnp.arrays(np.float64, m, elements=_FRAC)) * width
            up = c + draw(hnp.arrays(np.float64, m, elements=_FRAC)) * width
            if k > 0 and draw(st.booleans()):     # pushes: targets outside
                shift = 5.0 * draw(hnp.arrays(np.float64, m, elements=_UNIT)) * (np.abs(c) + 1)
                lo, up = lo + shift, up + shift
            if draw(st.booleans()):
                lo[0] = up[0]                     # lo == up
            if m >= 2 and draw(st.booleans()):
                A[1] = A[0]                       # contradictory pair
                lo[1], up[1] = up[0] + 1.0, np.inf
                lo[0] = -np.inf
            side = draw(hnp.arrays(np.int8, m, elements=st.integers(0, 3)))
            lo[side == 1] = -np.inf               # one-sided rows
            up[side == 2] = np.inf
            lv.update(A_in=A, lb=lo, ub=up)
        if kind == "bounds":
            half = 0.05 + draw(hnp.arrays(np.float64, n, elements=_FRAC))
            centre = x_feas if k == 0 else x_feas + 2.0 * draw(hnp.arrays(np.float64, n, elements=_UNIT))
            lv.update(x_lb=centre - half, x_ub=centre + half)
        levels.append(Level(**lv, name=f"L{k + 1}"))
    return levels, n
