"""Lagrange multipliers (paper appendix A) checked by the full KKT stationarity (21)."""

from pathlib import Path

import numpy as np
import pytest

from solver import Level, Options, solve
from solver.io import read_case
from test_structure import push_problem

DATA = Path(__file__).parent / "data"


def objective_gradient(lvl: Level, x: np.ndarray) -> np.ndarray:
    g = np.zeros(x.size)
    if lvl.A_eq is not None:
        g += lvl.A_eq.T @ (lvl.A_eq @ x - lvl.b_eq)
    if lvl.A_in is not None:
        v = lvl.A_in @ x
        g += lvl.A_in.T @ np.where(v > lvl.ub, v - lvl.ub, np.where(v < lvl.lb, v - lvl.lb, 0.0))
    if lvl.x_lb is not None:
        g += np.where(x > lvl.x_ub, x - lvl.x_ub, np.where(x < lvl.x_lb, x - lvl.x_lb, 0.0))
    return g


def check_stationarity(levels, res, n, atol=1e-7):
    assert res.multipliers is not None and len(res.multipliers) == len(levels)
    checked = 0
    for k, (lvl, mult, lr) in enumerate(zip(levels, res.multipliers, res.levels)):
        if mult is None:
            assert lr.method == "skipped"
            continue
        g = objective_gradient(lvl, res.x)
        rhs = np.zeros(n)
        for j in range(k):
            hj = levels[j]
            if hj.A_eq is not None:
                rhs += hj.A_eq.T @ mult.eq[j]
            if hj.A_in is not None:
                rhs += hj.A_in.T @ mult.inequality[j]
                # sign: a lower side pushes (>= 0), an upper side pulls (<= 0), only at the boundary
                v = hj.A_in @ res.x
                inside = (v > hj.lb + 1e-6) & (v < hj.ub - 1e-6)
                assert np.all(np.abs(mult.inequality[j][inside]) <= 1e-6 * (1 + np.abs(g).max()))
                free = v >= hj.lb - 1e-9  # not violated below
                assert np.all(mult.inequality[j][free & (v < hj.ub - 1e-6)] >= -1e-6)
            if hj.x_lb is not None:
                rhs += mult.bounds[j]
        scale = 1 + np.abs(g).max()
        np.testing.assert_allclose(g, rhs, atol=atol * scale, err_msg=f"level {k + 1}")
        checked += 1
    return checked


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
@pytest.mark.parametrize("case", ["c_mixnp_n20_p4_s1", "c_mixnp_n38_p5_s2", "t_infeasible_pair",
                                  "a_eq_m1_30_m2_120"])
def test_full_kkt_stationarity_on_cases(case, method):
    c = read_case(DATA / f"{case}.hlsp.txt")
    res = solve(c.levels, method=method, options=Options(multipliers=True), n=c.n)
    assert check_stationarity(c.levels, res, c.n) >= 2


@pytest.mark.parametrize("method", ["auto", "snf"])
@pytest.mark.parametrize("seed", range(3))
def test_full_kkt_stationarity_with_pushed_bounds(seed, method):
    n = 16
    levels = push_problem(n, 5, seed)
    res = solve(levels, method=method, options=Options(multipliers=True))
    check_stationarity(levels, res, n)
    # pushed level-1 bounds carry multipliers
    assert any(np.any(m.bounds[0] != 0) for m in res.multipliers[1:] if m is not None)


def test_multipliers_off_by_default():
    res = solve([Level(A_eq=np.eye(2), b_eq=[1.0, 2.0])])
    assert res.multipliers is None
