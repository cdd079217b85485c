"""Every case of the project's case set (copied from shared/cases), every method."""

from pathlib import Path

import numpy as np
import pytest

from oracle import assert_lex_equal
from solver import Options, solve
from solver.io import read_case, read_solution

DATA = Path(__file__).parent / "data"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))


def test_case_set_present():
    assert len(CASES) == 47


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
@pytest.mark.parametrize("case", CASES)
def test_case_matches_exact(case, method):
    c = read_case(DATA / f"{case}.hlsp.txt")
    exact = read_solution(DATA / f"{case}.exact.txt")
    res = solve(c.levels, method=method, n=c.n)
    assert res.x.shape == (c.n,)
    assert np.all(np.isfinite(res.x))
    assert_lex_equal(res.f, exact.f, 1e-6, f"{case} {method}")
    assert res.success, res.message


@pytest.mark.parametrize("case", [c for c in CASES if c.startswith("c_")])
def test_paper_method_without_refinement(case):
    """The paper's method alone (no active-set refinement) is also right on the c cases."""
    c = read_case(DATA / f"{case}.hlsp.txt")
    exact = read_solution(DATA / f"{case}.exact.txt")
    res = solve(c.levels, options=Options(polish=False), n=c.n)
    assert_lex_equal(res.f, exact.f, 1e-6, case)


def test_cases_where_reference_fails():
    """The five c cases the C++ reference gets wrong, and the empty problem it crashes on."""
    for case in ["c_mixnp_n20_p3_s2", "c_mixnp_n38_p5_s1", "c_mixnp_n38_p6_s2",
                 "c_mixnp_n74_p5_s2", "c_mixnp_n74_p6_s1", "a_eq_m1_00_m2_000"]:
        c = read_case(DATA / f"{case}.hlsp.txt")
        exact = read_solution(DATA / f"{case}.exact.txt")
        ref = read_solution(DATA / f"{case}.ref.txt")
        res = solve(c.levels, n=c.n)
        assert_lex_equal(res.f, exact.f, 1e-6, case)
        if ref.levels:
            f_ref = np.array([lv["total_norm"] ** 2 for lv in ref.levels])
            err = np.abs(f_ref - exact.f) / (1 + exact.f)
            assert np.any(err > 1e-6), f"{case}: the reference was expected to be wrong here"
