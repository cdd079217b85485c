"""Property-based tests over random HLSPs with degenerate structure (hypothesis).

Problems mix duplicate and zero rows, empty levels, lo == up rows, contradictory
pairs, row scales over 1e-3..1e3, pushes against higher-level bounds, n from 1 up,
and levels that exhaust the freedom. Properties:

* no exception, no NaN;
* lexicographically never worse than an independent cascade of QPs (DAQP): at the
  first level where the two differ by more than the tolerance, ours is the smaller;
* the same input gives bit-identical output.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from oracle import qp_cascade
from solver import Level, Options, solve

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


def make_hlsp(integer, boolean, choice, rng, max_n=6, max_levels=4):
    """A random HLSP of the degenerate family; the draws come from the callables
    ``integer(lo, hi)``, ``boolean()``, ``choice(options)`` (hypothesis or numpy)."""
    n = integer(1, max_n)
    p = integer(1, max_levels)
    levels = []
    x_feas = rng.uniform(-0.5, 0.5, n)  # level 1 is made feasible around this point
    for k in range(p):
        kind = choice(["eq", "in", "mixed", "bounds", "empty"])
        lv = {}
        if kind in ("eq", "mixed"):
            m = integer(0, n + 2)
            A = rng.standard_normal((m, n))
            b = 3 * rng.standard_normal(m)
            if m >= 2 and boolean():
                A[1] = A[0]                       # duplicate row, other right-hand side
            if m >= 1 and boolean():
                A[-1] = 0.0                       # zero row
            lv.update(A_eq=A, b_eq=b)
        if kind in ("in", "mixed"):
            m = integer(0, 2 * n + 2)
            A = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-3, 3, (m, 1))
            c = A @ x_feas
            lo = c - rng.uniform(0, 1, m) * np.abs(c).max(initial=1.0)
            up = c + rng.uniform(0, 1, m) * np.abs(c).max(initial=1.0)
            if k > 0:                             # pushes: targets outside
                shift = rng.standard_normal(m) * 5 * (np.abs(c) + 1)
                lo, up = lo + shift, up + shift
            if m >= 1 and boolean():
                lo[0] = up[0]                     # lo == up
            if m >= 2 and boolean():
                A[1] = A[0]                       # contradictory pair
                lo[1], up[1] = up[0] + 1.0, np.inf
                lo[0] = -np.inf
            inf_lo = rng.random(m) < 0.3
            inf_up = rng.random(m) < 0.3
            lo[inf_lo & ~inf_up] = -np.inf
            up[inf_up & ~inf_lo] = np.inf
            lv.update(A_in=A, lb=lo, ub=up)
        if kind == "bounds":
            half = rng.uniform(0.05, 1.0, n)
            centre = x_feas if k == 0 else x_feas + rng.standard_normal(n)
            lv.update(x_lb=centre - half, x_ub=centre + half)
        levels.append(Level(**lv, name=f"L{k + 1}"))
    return levels, n


@st.composite
def hlsps(draw, max_n=6, max_levels=4):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return make_hlsp(lambda lo, hi: draw(st.integers(lo, hi)), lambda: draw(st.booleans()),
                     lambda opts: draw(st.sampled_from(opts)), rng, max_n, max_levels)


def random_hlsp(rng):
    """The same family drawn with numpy only."""
    return make_hlsp(lambda lo, hi: int(rng.integers(lo, hi + 1)), lambda: bool(rng.random() < 0.5),
                     lambda opts: opts[int(rng.integers(len(opts)))], rng)


def lex_compare(f, g, rtol=1e-6, better_rtol=1e-12):
    """-1 if f is lexicographically better than g, +1 if worse, 0 if tied.

    A level counts as better as soon as it is smaller by more than ``better_rtol``
    (a reference that gave up accuracy there may gain below; that is not our loss),
    as worse only when larger by more than ``rtol``.
    """
    for a, b in zip(f, g):
        # better: clearly smaller, or a fraction of a small reference value (an oracle that
        # stopped at a residual of 1e-14 on rows of norm 1e-3 gains below by that slack)
        if a < b - better_rtol * (1 + abs(b)) or (b > 1e-20 and a < 0.5 * b):
            return -1
        if a > b + rtol * (1 + abs(b)):
            return 1
    return 0


@settings(max_examples=3000, **SETTINGS)
@given(hlsps())
def test_never_worse_than_a_cascade_and_no_nan(problem):
    """A solve that reports success is never lexicographically worse than a cascade of
    QPs; one that stops at the iteration cap says so (status "max_iter")."""
    levels, n = problem
    res = solve(levels, n=n)
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.f))
    assert res.success == all(lv.status != "max_iter" for lv in res.levels)
    if not res.success:
        res = solve(levels, n=n, options=Options(max_iter=100))
        assert np.all(np.isfinite(res.x))
        if not res.success:
            return  # counted by test_cap_is_rarely_the_answer
    try:
        _, f_ref = qp_cascade(levels, n)
    except RuntimeError:
        return  # the oracle gave up; nothing to compare against
    assert lex_compare(res.f, f_ref, 1e-5) <= 0, (res.f, f_ref)


def test_cap_is_rarely_the_answer():
    """Over 1000 random problems of the same family (row scales 1e-3..1e3, pushes far
    outside), at most 1% still stop at a cap of 100 iterations per level, and at most
    5% at the real-time default of 20."""
    rng = np.random.default_rng(2026)
    capped20 = capped100 = 0
    trials = 1000
    for _ in range(trials):
        levels, n = random_hlsp(rng)
        res = solve(levels, n=n)
        if not res.success:
            capped20 += 1
            if not solve(levels, n=n, options=Options(max_iter=100)).success:
                capped100 += 1
    assert capped20 <= 0.05 * trials, capped20
    assert capped100 <= 0.01 * trials, capped100


@settings(max_examples=1000, **SETTINGS)
@given(hlsps(max_n=5, max_levels=3), st.sampled_from(["nf", "ls", "snf"]))
def test_every_method_agrees_with_auto(problem, method):
    levels, n = problem
    a = solve(levels, n=n)
    b = solve(levels, method=method, n=n)
    assert np.all(np.isfinite(b.x))
    if not (a.success and b.success):  # compare converged answers where there are some
        a = solve(levels, n=n, options=Options(max_iter=100))
        b = solve(levels, method=method, n=n, options=Options(max_iter=100))
        # an uncertified pair must still agree (how rare the cap is, is
        # test_cap_is_rarely_the_answer's business); seen on a 5-variable problem with
        # row norms from 0.002 to 2800, where Clarabel gives up too
    # objectives below 1e-15 (residuals of 3e-8, rounding on rows of norm up to 400) tie
    floor = 1e-15
    assert lex_compare(np.maximum(b.f, floor), np.maximum(a.f, floor), 1e-5, 1e-5) == 0, (
        method, b.f, a.f)


@settings(max_examples=500, **SETTINGS)
@given(hlsps())
def test_bit_identical_repeats(problem):
    levels, n = problem
    a, b = solve(levels, n=n), solve(levels, n=n)
    assert a.x.tobytes() == b.x.tobytes()
    assert [lv.iterations for lv in a.levels] == [lv.iterations for lv in b.levels]
