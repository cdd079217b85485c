"""Degenerate structure and hard cases, checked against independent oracles."""

import numpy as np
import pytest

from certificate import exact_cascade
from oracle import assert_lex_equal, level_objectives, svd_cascade
from solver import Level, Options, solve
from test_properties import check_result, value_tolerance

METHODS = ["auto", "nf", "ls", "snf"]


def check(levels, n, methods=METHODS, rtol=1e-6, oracle="qp"):
    _, f_ref = (exact_cascade(levels, n)[:2] if oracle == "qp" else svd_cascade(levels, n))
    for m in methods:
        res = solve(levels, method=m, n=n)
        assert np.all(np.isfinite(res.x))
        assert_lex_equal(res.f, f_ref, rtol, m)
        # reported objectives are those of the returned point
        np.testing.assert_allclose(res.f, level_objectives(levels, res.x), rtol=1e-12, atol=1e-14)
    return res


def test_empty_problem():
    res = solve([])
    assert res.x.shape == (0,) and res.success and res.levels == []
    res = solve([], n=3)
    np.testing.assert_array_equal(res.x, np.zeros(3))
    res = solve([Level(), Level(name="nothing")], n=2)
    assert [lv.method for lv in res.levels] == ["skipped", "skipped"]


def test_empty_levels_between_others():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((2, 4))
    levels = [Level(A_eq=A, b_eq=[1.0, 2.0]), Level(A_eq=np.zeros((0, 4)), b_eq=np.zeros(0)),
              Level(), Level(A_in=np.zeros((0, 4))), Level(A_eq=np.eye(4), b_eq=np.ones(4))]
    res = check(levels, 4)
    assert res.levels[1].method == "skipped"


def test_zero_rows():
    levels = [
        Level(A_eq=np.zeros((1, 3)), b_eq=[2.0]),                      # constant residual 2
        Level(A_in=np.zeros((2, 3)), lb=[1.0, -1.0], ub=[np.inf, 0.5]),  # one violated, one satisfied
        Level(A_eq=np.eye(3), b_eq=[1.0, 2.0, 3.0]),
    ]
    res = check(levels, 3)
    assert res.levels[0].f == pytest.approx(4.0)
    assert res.levels[1].f == pytest.approx(1.0)
    np.testing.assert_allclose(res.levels[1].in_violation, [-1.0, 0.0])


def test_duplicate_rows_with_different_rhs():
    a = np.array([[1.0, 2.0, -1.0]])
    levels = [Level(A_eq=np.vstack([a, a, 2 * a]), b_eq=[1.0, 3.0, 2.0]),
              Level(A_in=np.vstack([a, a]), lb=[4.0, -np.inf], ub=[np.inf, 0.0]),
              Level(A_eq=np.eye(3), b_eq=[1.0, 1.0, 1.0])]
    check(levels, 3)


def test_lo_equals_up_rows_are_equalities():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((3, 5))
    as_in = [Level(A_in=A, lb=[1.0, 2.0, -1.0], ub=[1.0, 2.0, -1.0], x_lb=np.full(5, 0.2),
                   x_ub=np.full(5, 0.2)), Level(A_eq=np.eye(5), b_eq=np.arange(5.0))]
    res = check(as_in, 5)
    assert len(res.levels[0].active_in) == 3


def test_contradictory_pair_and_narrow_interval():
    rng = np.random.default_rng(2)
    a = rng.standard_normal(4)
    levels = [Level(x_lb=-np.ones(4), x_ub=np.ones(4)),
              Level(A_in=np.vstack([a, a, a]), lb=[1.0, -np.inf, 0.3], ub=[np.inf, -1.0, 0.3 + 1e-9]),
              Level(A_eq=np.eye(4), b_eq=np.full(4, 3.0))]
    res = check(levels, 4)
    # the pair a.x >= 1 / a.x <= -1 is best met at a.x = 0.3 (the narrow interval wins)
    assert res.levels[1].f > 1.0


def test_rank_deficient_levels():
    rng = np.random.default_rng(3)
    B = rng.standard_normal((3, 8))
    A1 = rng.standard_normal((6, 3)) @ B          # rank 3, 6 rows, inconsistent rhs
    A2 = rng.standard_normal((5, 2)) @ rng.standard_normal((2, 8))
    levels = [Level(A_eq=A1, b_eq=rng.standard_normal(6)),
              Level(A_eq=A2, b_eq=rng.standard_normal(5)),
              Level(A_eq=np.eye(8), b_eq=rng.standard_normal(8))]
    check(levels, 8, oracle="svd")
    check(levels, 8, oracle="qp")


def test_early_exit_when_no_variable_remains():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((6, 6))
    levels = [Level(A_eq=A, b_eq=rng.standard_normal(6)),
              Level(A_eq=np.eye(6), b_eq=np.ones(6)),
              Level(A_in=np.eye(6), lb=np.full(6, 5.0))]
    res = check(levels, 6, oracle="qp")
    assert res.levels[1].n_remaining == 0 and res.levels[1].method == "skipped"
    assert res.levels[2].method == "skipped"
    assert res.levels[1].f > 0 and res.levels[2].f > 0  # still reported honestly


@pytest.mark.parametrize("seed", range(4))
def test_row_scales_spread(seed):
    rng = np.random.default_rng(10 + seed)
    n = 8
    def scaled(m):
        return 10.0 ** rng.uniform(-4, 4, size=(m, 1))
    s1, s2, s3 = scaled(10), scaled(5), scaled(8)
    A1 = rng.standard_normal((10, n))
    levels = [Level(A_in=s1 * A1, lb=-s1[:, 0], ub=s1[:, 0]),
              Level(A_eq=s2 * rng.standard_normal((5, n)), b_eq=s2[:, 0] * 3 * rng.standard_normal(5)),
              Level(A_eq=s3 * np.eye(n), b_eq=s3[:, 0] * 2)]
    check(levels, n)


def push_problem(n: int, p: int, seed: int):
    """Lower levels push variables against bounds and rows of the levels above.

    Level 1 boxes every variable; levels 2..p-1 add feasible inequality rows and
    equality tasks whose targets lie outside the feasible region; level p asks
    for a far-away point. Several depths: the bound pushed on may be 1..p-1
    levels above the pushing task.
    """
    rng = np.random.default_rng(seed)
    levels = [Level(x_lb=-rng.uniform(0.2, 1.0, n), x_ub=rng.uniform(0.2, 1.0, n), name="box")]
    for k in range(1, p - 1):
        m = n // 4
        levels.append(Level(A_in=rng.standard_normal((m, n)), lb=-rng.uniform(0.5, 2.0, m),
                            ub=rng.uniform(0.5, 2.0, m), A_eq=rng.standard_normal((1, n)),
                            b_eq=3 * rng.standard_normal(1), name=f"push {k}"))
    levels.append(Level(A_eq=np.eye(n), b_eq=10 * rng.standard_normal(n), name="far target"))
    return levels


@pytest.mark.parametrize("p", [3, 4, 6])
@pytest.mark.parametrize("seed", range(5))
def test_lower_levels_push_against_higher_bounds(p, seed):
    n = 16
    levels = push_problem(n, p, seed)
    res = check(levels, n)
    # the pushes do saturate rows of higher levels (virtual levels are formed)
    assert sum(lv.n_virtual for lv in res.levels) > 0
    # bounds of level 1 are met exactly although every level below pushes on them
    assert res.levels[0].f <= 1e-16
    assert res.success, res.message


def test_paper_method_on_push_problems_reports_honestly():
    """Without refinement the paper's IPM is still right; if it hits the cap it says so."""
    n = 12
    for seed in range(3):
        levels = push_problem(n, 4, seed)
        _, f_ref = exact_cascade(levels, n)[:2]
        res = solve(levels, options=Options(polish=False), n=n)
        assert_lex_equal(res.f, f_ref, 1e-6)
        # every level it reports converged passes the independent KKT certificate
        check_result(levels, res, f"paper method, seed {seed}", vtol=value_tolerance("auto", "paper"))


def test_iteration_cap_gives_honest_status():
    levels = push_problem(10, 4, 0)
    res = solve(levels, options=Options(max_iter=2, polish=False))
    assert not res.success and res.status == "max_iter"
    assert "iteration cap" in res.message
    assert all(lv.iterations <= 2 for lv in res.levels)
