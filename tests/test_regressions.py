"""Named regression tests: problems the property-based tests found while the solver was built.

* ``centring_cycle``: one level, rows of norm 0.07..270; a duality measure taken in
  row-normalised units made Mehrotra's centring cycle (40+ iterations, wrong answer).
* ``far_scaled_rows``: row scales 1e-3..1e3 and far targets: the last level's IPM
  needs about 30 iterations; the active-set steps taken at the cap finish it.
* ``slow_feasibility``: a feasibility level that converged slowly from a unit
  slack on hard rows; fixed by the active-set steps taken at the iteration cap.
* ``schur_singular_c``: equality-only, the Schur form's first matrix is singular
  (two rows, four variables): its regularised inverse made the active rows drift.

Refinement and warm start (``regressions/warm/*.npz``, levels stored field by field; a
``before`` problem, when present, provides the warm start), found by a review with random
problems of up to 12 variables and 5 levels:

* ``zero_column_nnls``: an enforced row missed the on-bound tolerance by rounding; NNLS
  got a matrix without columns and scipy aborted the process.
* ``violated_row_inside``, ``one_sided_gradient``, ``warm_one_sided_gradient``: a
  "violated" row the candidate left inside its bound still entered the gradient with
  the wrong sign and hid a real stationarity error; the refined point was accepted and
  a level ended up to 20 % worse than the cascade.
* ``rounding_violation_activated``: a row violated by 4e-10 (norm 0.04) counted as
  violated, so the level's active set fixed it and the next level lost a direction (6 %
  worse).
"""

from pathlib import Path

import numpy as np
import pytest

from oracle import assert_lex_equal, qp_cascade
from solver import Level, solve
from solver.io import read_case
from test_properties import lex_compare

DATA = Path(__file__).parent / "data" / "regressions"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))


WARM = sorted(p.stem for p in (DATA / "warm").glob("*.npz"))
FIELDS = ("A_eq", "b_eq", "A_in", "lb", "ub", "x_lb", "x_ub")


def test_all_regressions_present():
    assert CASES == ["centring_cycle", "far_scaled_rows", "schur_singular_c", "slow_feasibility"]
    assert WARM == ["one_sided_gradient", "rounding_violation_activated", "violated_row_inside",
                    "warm_one_sided_gradient", "zero_column_nnls"]


def _load_levels(data, group: str) -> list[Level]:
    return [Level(**{f: data[f"{group}_{k}_{f}"] for f in FIELDS if f"{group}_{k}_{f}" in data},
                  name=f"L{k + 1}") for k in range(int(data[f"{group}_p"]))]


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
@pytest.mark.parametrize("case", WARM)
def test_refinement_regression(case, method):
    """Cold and (with a ``before`` problem) warm-started: no crash, never lexicographically
    worse than a DAQP cascade, and warm agrees with cold."""
    data = np.load(DATA / "warm" / f"{case}.npz")
    levels, n = _load_levels(data, "problem"), int(data["n"])
    try:
        _, f_ref = qp_cascade(levels, n)
    except RuntimeError:  # one of them is feasible only up to rounding
        _, f_ref = qp_cascade(levels, n, feas_slack=1e-9)
    cold = solve(levels, method=method, n=n)
    assert np.all(np.isfinite(cold.x))
    assert lex_compare(cold.f, f_ref, 1e-5) <= 0, (cold.f, f_ref)
    if "before_p" in data:
        before = solve(_load_levels(data, "before"), method=method, n=n)
        warm = solve(levels, method=method, n=n, warm_start=before.warm_start)
        assert np.all(np.isfinite(warm.x))
        assert lex_compare(warm.f, f_ref, 1e-5) <= 0, (warm.f, f_ref)
        floor = 1e-15
        assert lex_compare(np.maximum(warm.f, floor), np.maximum(cold.f, floor), 1e-5, 1e-5) == 0


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
@pytest.mark.parametrize("case", CASES)
def test_regression(case, method):
    c = read_case(DATA / f"{case}.hlsp.txt")
    _, f_ref = qp_cascade(c.levels, c.n)
    res = solve(c.levels, method=method, n=c.n)
    assert np.all(np.isfinite(res.x))
    assert res.success, res.message
    assert_lex_equal(res.f, f_ref, 1e-6, f"{case} {method}")


@pytest.mark.xfail(strict=True, reason="known limitation: after a warm start a level leaves a "
                   "row on its bound to rounding; the next level saturates it with a "
                   "non-unique positive multiplier and the virtual level (23) activates it, "
                   "so level 4 ends 1.2 % worse than the cascade (snf only; cold is right)")
def test_known_degenerate_activation_after_warm_start():
    data = np.load(DATA / "known" / "degenerate_activation_snf.npz")
    levels, n = _load_levels(data, "problem"), int(data["n"])
    _, f_ref = qp_cascade(levels, n)
    before = solve(_load_levels(data, "before"), method="snf", n=n)
    warm = solve(levels, method="snf", n=n, warm_start=before.warm_start)
    assert lex_compare(warm.f, f_ref, 1e-5) <= 0, (warm.f, f_ref)
