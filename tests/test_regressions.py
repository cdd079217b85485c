"""Named regression tests: problems the property-based tests found while the solver was built.

* ``centring_cycle``: one level, rows of norm 0.07..270; a duality measure taken in
  row-normalised units made Mehrotra's centring cycle (40+ iterations, wrong answer).
* ``far_scaled_rows``: row scales 1e-3..1e3 and far targets: the last level's IPM
  needs about 30 iterations; the active-set steps taken at the cap finish it.
* ``slow_feasibility``: a feasibility level that converged slowly from a unit
  slack on hard rows; fixed by the active-set steps taken at the iteration cap.
* ``schur_singular_c``: equality-only, the Schur form's first matrix is singular
  (two rows, four variables): its regularised inverse made the active rows drift.
"""

from pathlib import Path

import numpy as np
import pytest

from oracle import assert_lex_equal, qp_cascade
from solver import solve
from solver.io import read_case

DATA = Path(__file__).parent / "data" / "regressions"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))


def test_all_regressions_present():
    assert CASES == ["centring_cycle", "far_scaled_rows", "schur_singular_c", "slow_feasibility"]


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
@pytest.mark.parametrize("case", CASES)
def test_regression(case, method):
    c = read_case(DATA / f"{case}.hlsp.txt")
    _, f_ref = qp_cascade(c.levels, c.n)
    res = solve(c.levels, method=method, n=c.n)
    assert np.all(np.isfinite(res.x))
    assert res.success, res.message
    assert_lex_equal(res.f, f_ref, 1e-6, f"{case} {method}")
