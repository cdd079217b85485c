"""Property-based tests over random degenerate HLSPs (hypothesis, ``hlsp_strategies``).

For every method and with and without the active-set refinement:

* no exception, and no non-finite number in any result;
* every level reported solved passes the independent KKT certificate
  (``certificate.certify``: the level's gradient is a sign-correct combination of the
  normals of the higher levels' active rows);
* every level ties with an exact, certified cascade (``certificate.exact_cascade``);
  no level is skipped because a higher one looked better;
* the same input gives bit-identical output.

What cannot be compared (a level at the iteration cap, a problem for which no certified
reference exists) is counted, and the counts are asserted to be rare.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from hypothesis import given, seed, settings
from hypothesis import strategies as st

from certificate import NotCertified, certify, exact_cascade, lex_equal
from hlsp_strategies import SETTINGS, hlsps
from solver import Options, solve

CONFIGS = {"refined": Options(), "paper": Options(polish=False)}


def value_tolerance(method: str, config: str) -> float:
    """The certificate's tolerance on row values (relative to each row's magnitude).

    1e-8 with the refinement's exact finish (largest ratio seen over this family: 3e-5 of
    the allowance); 1e-7 for the Schur normal form (normal equations square the condition
    number); 1e-4 for the paper's IPM alone, which stops on its relative KKT test: on a
    feasible level with rows of norm 1e-2..5e2 it left violations of ~6e-5 on one machine
    and 3e-11 on another (BLAS threads), so for it the certificate only catches gross
    errors. Objectives are compared at 1e-5 for every configuration.
    """
    if config == "paper":
        return 1e-4
    return 1e-7 if method == "snf" else 1e-8


def check_result(levels, res, what: str, vtol: float = 1e-8, stats: Counter | None = None) -> None:
    """Finite everywhere; the levels reported solved, down to the first one at the cap,
    pass the KKT certificate.

    With ``stats``, a level that fails the certificate is counted (``"uncertified"``)
    instead of failing at once: the caller still compares every level's objective with an
    exact reference, which fails on any error above 1e-5, and asserts that the count is
    rare. Without, it fails."""
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.f)), f"{what}: non-finite result"
    certs = certify(levels, res.x, vtol=vtol)
    for k, (lv, c) in enumerate(zip(res.levels, certs)):
        if lv.status == "max_iter":
            assert not res.success, f"{what}: level {k + 1} at the cap but success=True"
            break
        if not c.ok and stats is not None:
            stats["uncertified"] += 1
            return
        assert c.ok, f"{what}: level {k + 1} reported {lv.status!r} fails the KKT certificate ({c.residual:.3g})"


def test_solutions_are_certified_and_tie_with_an_exact_cascade():
    stats = Counter()

    @settings(max_examples=700, **SETTINGS)
    @given(hlsps(), st.sampled_from(["auto", "nf", "ls", "snf"]), st.sampled_from(list(CONFIGS)))
    def prop(problem, method, config):
        levels, n = problem
        stats["total"] += 1
        stats[config] += 1
        what = f"{method} {config}"
        vtol = value_tolerance(method, config)
        res = solve(levels, method=method, n=n, options=CONFIGS[config])
        check_result(levels, res, what, vtol, stats)
        if not res.success:
            stats[f"{config} capped at 20"] += 1
            opts = Options(max_iter=100, polish=CONFIGS[config].polish)
            res = solve(levels, method=method, n=n, options=opts)
            check_result(levels, res, what + " max_iter=100", vtol, stats)
            if not res.success:
                stats[f"{config} capped at 100"] += 1
                return
        try:  # our least-squares form only guesses active sets if the peers' cascades fail
            _, f_ref, _ = exact_cascade(levels, n, guesses=(
                ("NIPM-ls", solve(levels, method="ls", n=n).x),))
        except NotCertified:
            stats["no certified reference"] += 1
            return
        bad = lex_equal(res.f, f_ref, 1e-5)
        if bad is not None and res.f[bad] < f_ref[bad]:
            # ours is better where they first differ: the reference's active-set guess was
            # wrong there; counted, must stay rare
            stats["reference beaten"] += 1
            return
        assert bad is None, (f"{what}: level {bad + 1} f = {res.f[bad]!r} vs exact {f_ref[bad]!r}; "
                             f"all {res.f.tolist()} vs {f_ref.tolist()}")

    prop()
    total, refined, paper = stats["total"], stats["refined"], stats["paper"]
    assert total >= 600, stats
    assert stats["no certified reference"] + stats["reference beaten"] <= 0.01 * total, stats
    # levels right to 1e-5 in f but not certified (e.g. tests/test_regressions.py's
    # known inaccurate_dominated_level): rare, and each one a known limitation
    assert stats["uncertified"] <= 0.02 * total, stats
    assert stats["refined capped at 20"] <= 0.03 * refined, stats
    assert stats["refined capped at 100"] <= 0.005 * refined, stats
    # the paper's method alone stalls where lower levels push on higher bounds (9-15 % of
    # this family at 100 iterations: issue 12); its capped results are still checked above
    assert stats["paper capped at 100"] <= 0.25 * paper, stats


def test_capped_levels_are_rare_at_default_options():
    """Issue 12, item 2: at the default options (cap 20) fewer than 1 in 1000 solves of
    the degenerate family has a level at the cap, over every method. A fixed draw (seed 2,
    500 problems x 4 methods): before the crossover with hard rows, the rounding allowance
    of the refinement's stationarity test, the refined point nearest the level's start and
    the Schur form's multipliers it had 4 of 2000 capped, now 0. Over seven draws (11000
    problems, 44000 solves) the rate went from 0.84 to 0.11 per 1000, all of the rest snf;
    ``capcount.py`` (the notes' script) from 10 of 4000 and 24 of 8000 to none.
    """
    stats = Counter()

    @seed(2)
    @settings(max_examples=500, **{**SETTINGS, "derandomize": False})
    @given(hlsps())
    def prop(problem):
        levels, n = problem
        for method in ("auto", "nf", "ls", "snf"):
            res = solve(levels, method=method, n=n)
            stats["total"] += 1
            if res.status == "max_iter":
                stats["capped"] += 1
                stats[f"capped {method}"] += 1

    prop()
    assert stats["total"] >= 2000, stats
    assert stats["capped"] < 0.001 * stats["total"], stats


@settings(max_examples=150, **SETTINGS)
@given(hlsps())
def test_bit_identical_repeats(problem):
    levels, n = problem
    a, b = solve(levels, n=n), solve(levels, n=n)
    assert a.x.tobytes() == b.x.tobytes()
    assert [lv.iterations for lv in a.levels] == [lv.iterations for lv in b.levels]


def test_the_strategy_reaches_the_hard_cases():
    """The drawn family is what the docstring says: mostly several levels and variables,
    and the refinement has work to do (Newton iterations) in most examples."""
    seen = Counter()

    @settings(max_examples=200, **SETTINGS)
    @given(hlsps())
    def prop(problem):
        levels, n = problem
        seen["total"] += 1
        seen["n=1"] += n == 1
        seen["one level"] += len(levels) == 1
        seen["no Newton step"] += solve(levels, n=n).iterations == 0
        seen["pushed bounds"] += any(
            lv.n_virtual > 0 for lv in solve(levels, n=n).levels)

    prop()
    t = seen["total"]
    assert seen["n=1"] <= 0.15 * t and seen["one level"] <= 0.15 * t, seen
    assert seen["no Newton step"] <= 0.3 * t, seen
    # 11-15.5 % in derandomised runs (the examples drawn shift with the tests run before
    # and with edits to solver/), 25 % in a random one
    assert seen["pushed bounds"] >= 0.08 * t, seen
