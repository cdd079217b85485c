"""Warm start (solver.warm_start): the previous solve's active sets as the first guess.

A warm start may only save work: the answer must stay that of a cold start, checked
against the independent answers (the case files' exact solutions, a DAQP cascade).
"""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certificate import NotCertified, exact_cascade, lex_equal
from hlsp_strategies import SETTINGS, hlsps
from oracle import assert_lex_equal
from solver import Level, Options, WarmStart, solve
from solver.io import read_case, read_solution
from test_properties import check_result

DATA = Path(__file__).parent / "data"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))


def perturbed(levels, rng, scale):
    """The same structure with nearby numbers (a next control tick)."""
    out = []
    for lv in levels:
        kw = {"name": lv.name}
        for key in ("A_eq", "A_in"):
            M = getattr(lv, key)
            if M is not None:
                kw[key] = M * (1.0 + scale * rng.standard_normal(M.shape))
        if lv.b_eq is not None:
            kw["b_eq"] = lv.b_eq + scale * (1 + np.abs(lv.b_eq)) * rng.standard_normal(lv.b_eq.shape)
        if lv.lb is not None:
            shift = scale * (1 + np.abs(np.where(np.isfinite(lv.lb), lv.lb, lv.ub)))
            shift = np.where(np.isfinite(shift), shift, 0.0) * rng.standard_normal(lv.lb.shape)
            kw["lb"], kw["ub"] = lv.lb + shift, lv.ub + shift
        if lv.x_lb is not None:
            shift = scale * rng.standard_normal(lv.x_lb.shape)
            kw["x_lb"], kw["x_ub"] = lv.x_lb + shift, lv.x_ub + shift
        out.append(Level(**kw))
    return out


@pytest.mark.parametrize("case", [c for c in CASES if not c.startswith("a_eq")])
def test_warm_start_from_the_same_problem(case):
    """Warm-started from its own active sets, a case is still solved exactly, in fewer
    Newton iterations."""
    c = read_case(DATA / f"{case}.hlsp.txt")
    exact = read_solution(DATA / f"{case}.exact.txt")
    cold = solve(c.levels, n=c.n)
    warm = solve(c.levels, n=c.n, warm_start=cold.warm_start)
    assert warm.success, warm.message
    assert_lex_equal(warm.f, exact.f, 1e-6, case)
    assert warm.iterations <= cold.iterations


def test_warm_start_saves_iterations_on_the_case_set():
    """On the c cases (inequalities on every level) most levels take no iteration.
    (The a cases have no inequality: their one Newton step is the least-squares solve.)"""
    total_cold = total_warm = 0
    for case in [c for c in CASES if c.startswith("c_")]:
        c = read_case(DATA / f"{case}.hlsp.txt")
        cold = solve(c.levels, n=c.n)
        warm = solve(c.levels, n=c.n, warm_start=cold.warm_start)
        total_cold += cold.iterations
        total_warm += warm.iterations
    assert total_warm < 0.1 * total_cold, (total_warm, total_cold)


@pytest.mark.parametrize("case", ["c_mixnp_n38_p5_s1", "c_mixnp_n74_p6_s1", "c_mixnp_n74_p4_s2"])
def test_warm_start_from_a_nearby_problem(case):
    """A warm start from a perturbed copy gives the cold answer of the problem itself."""
    c = read_case(DATA / f"{case}.hlsp.txt")
    rng = np.random.default_rng(3)
    before = solve(perturbed(c.levels, rng, 1e-3), n=c.n)
    cold = solve(c.levels, n=c.n)
    warm = solve(c.levels, n=c.n, warm_start=before.warm_start)
    exact = read_solution(DATA / f"{case}.exact.txt")
    assert warm.success and cold.success
    assert_lex_equal(warm.f, exact.f, 1e-6, case)


def test_warm_start_of_another_shape_is_harmless():
    """A record from a problem with other levels and sizes names rows that may not
    exist: the guess is then wrong, never an error."""
    a = read_case(DATA / "c_mixnp_n20_p3_s2.hlsp.txt")
    b = read_case(DATA / "c_mixnp_n38_p5_s1.hlsp.txt")
    exact = read_solution(DATA / "c_mixnp_n38_p5_s1.exact.txt")
    other = solve(a.levels, n=a.n).warm_start
    res = solve(b.levels, n=b.n, warm_start=other)
    assert res.success
    assert_lex_equal(res.f, exact.f, 1e-6, "foreign warm start")
    # an empty record is a valid warm start too
    assert_lex_equal(solve(b.levels, n=b.n, warm_start=WarmStart()).f, exact.f, 1e-6, "empty")


def test_warm_start_is_ignored_without_refinement():
    c = read_case(DATA / "c_mixnp_n20_p3_s2.hlsp.txt")
    opts = Options(polish=False)
    cold = solve(c.levels, n=c.n, options=opts)
    warm = solve(c.levels, n=c.n, options=opts, warm_start=cold.warm_start)
    assert np.array_equal(cold.x, warm.x)


def test_bad_warm_start_raises():
    with pytest.raises(ValueError, match="warm_start must be a solver.WarmStart"):
        solve([Level(A_eq=np.eye(2), b_eq=np.ones(2))], warm_start={"saturated": []})
    with pytest.raises(ValueError, match="one entry per level"):
        WarmStart(saturated=[[1]], violated=[])


def test_hand_built_record_is_sorted():
    """A record built by hand, keys in any order, guides the solve like the solver's own."""
    levels = [Level(x_lb=-np.ones(3), x_ub=np.ones(3), name="box"),
              Level(A_eq=np.eye(3), b_eq=np.array([3.0, -4.0, 0.5]), name="target")]
    own = solve(levels).warm_start
    shuffled = WarmStart(saturated=[k[::-1] for k in own.saturated],
                         violated=[k[::-1] for k in own.violated])
    res = solve(levels, warm_start=shuffled)
    assert res.iterations == 0 and np.allclose(res.x, [1.0, -1.0, 0.5])


def test_record_names_the_rows_that_acted():
    """A bound pushed by a lower level is recorded as saturated for that level."""
    levels = [Level(x_lb=-np.ones(2), x_ub=np.ones(2), name="box"),
              Level(A_eq=np.eye(2), b_eq=np.array([3.0, 0.5]), name="target")]
    res = solve(levels)
    assert np.allclose(res.x, [1.0, 0.5])
    ws = res.warm_start
    assert ws.saturated[1].size == 1 and ws.violated[1].size == 0
    again = solve(levels, warm_start=ws)
    assert again.iterations == 0 and np.allclose(again.x, [1.0, 0.5])


def test_warm_start_never_changes_the_answer():
    """Warm-started from a nearby problem's record, every solve is finite and KKT-certified
    where it reports success, and ties with the cold solve and with an exact cascade on
    every level. What cannot be compared is counted and must be rare."""
    from collections import Counter
    stats = Counter()

    @settings(max_examples=200, **SETTINGS)
    @given(hlsps(), st.integers(0, 2**32 - 1), st.sampled_from([1e-6, 1e-3, 1e-1]),
           st.sampled_from(["auto", "nf", "ls", "snf"]))
    def prop(problem, seed, scale, method):
        levels, n = problem
        stats["total"] += 1
        vtol = 1e-7 if method == "snf" else 1e-8
        before = solve(perturbed(levels, np.random.default_rng(seed), scale), method=method, n=n)
        warm = solve(levels, method=method, n=n, warm_start=before.warm_start)
        cold = solve(levels, method=method, n=n)
        check_result(levels, warm, f"{method} warm", vtol, stats)
        check_result(levels, cold, f"{method} cold", vtol, stats)
        if not (warm.success and cold.success):
            stats["capped"] += 1
            return
        # objectives below 1e-10 tie: rows of norm up to 1e3 leave residuals of 1e-6 after
        # a cold solve where the warm start's vertex gives an exact 0
        bad = lex_equal(warm.f, cold.f, 1e-5, floor=1e-10)
        assert bad is None, (f"{method}: warm and cold differ at level {bad + 1}", warm.f, cold.f)
        try:
            _, f_ref, _ = exact_cascade(levels, n, guesses=((f"NIPM-{method} cold", cold.x),))
        except NotCertified:
            stats["no certified reference"] += 1
            return
        bad = lex_equal(warm.f, f_ref, 1e-5)
        assert bad is None, (f"{method}: level {bad + 1} vs the exact cascade", warm.f, f_ref)

    prop()
    assert stats["total"] >= 150, stats
    # which examples hypothesis draws depends on what ran before in the session (6 of 400
    # solves uncertified but tied in a full-suite run, none alone): margins, not fits
    assert stats["capped"] <= 0.05 * stats["total"], stats
    assert stats["no certified reference"] <= 0.02 * stats["total"], stats
    assert stats["uncertified"] <= 0.05 * stats["total"], stats  # two solves per example
