"""Named regression tests: problems the property-based tests found while the solver was built.

Every problem has its reference answer stored beside it (``<problem>.reference.json``,
written once by ``tests/make_references.py``: an exact SVD-nullspace cascade on active
sets guessed by a peer QP cascade, KKT-certified, with its provenance). The tests compare
every level with it (no level is skipped because a higher one looked better) and check
our answer's own KKT certificate; no peer solver runs here.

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
* ``inaccurate_dominated_level`` (once ``known/``, issue 12 item 3): a level whose
  objective is a row of norm 0.19 while rows of norm 190..940 sit exactly on their
  bounds; the refined candidate left two "violated" rows inside their bound and was
  rejected, and the level stopped on its scaled KKT test at x off by 7e-9 on the wrong
  side (f 1.3e-6 relative too large). Such rows now leave the guess and the step is made
  again.

Levels that stopped at the iteration cap of 20 at default options (``regressions/capped``,
issue 12 item 2, from the degenerate property family ``hlsp_strategies.hlsps``); each now
ends certified within the cap for every method:

* ``crossover_cycle``: the level needs 21 iterations; at the cap the refinement guessed
  one degenerate row wrong and its active-set steps cycled (auto, nf, ls, snf capped).
* ``slow_pushed_level``: a level pushing on higher bounds needs 32 iterations; at the
  cap the ratio-test steps failed and the monotone crossover was not tried with hard rows
  (auto, ls capped, level 3 three times its optimum).
* ``stationarity_rounding``: rows of norm 1e-2 beside one of 936, ``|z|`` = 9e3: the
  exact optimum's stationarity is 7e-8 against an allowance of 1e-8 of 7e-2, while its
  rounding level is 8e-7 (every method capped at KKT 4e-10).
* ``far_optimal_set``: level 1's optimal set is unbounded along a one-sided row; the
  central path ran off to ``|z|`` = 5.6e10, level 2 cancelled ten digits and broke a
  level-1 row by 1e-5 of its norm (auto, ls capped, level 1 wrong by 7e-6 relative).
* ``far_optimal_set_blocked``: as ``far_optimal_set`` (level 1 at ``|z|`` = 2e8), but the
  point nearest the start breaks rows: the refined point moves back along the optimal set
  by a ratio test, holding the rows that block. Before, level 2 started 1e8 away from its
  optimum and stopped at the cap with f 1e9 times too large (auto, ls).
* ``far_pushed_level``: level 1 with a contradictory pair runs to ``|z|`` = 1.9e5; level 2
  then stopped at the cap for every method, nf 6.4 and snf 2.4 times (relative) above its
  optimum.
* ``push_velocity_level``: the velocity level of ``examples/push_recovery.py`` at tick
  403 (258 projected higher-level rows in 46 variables, 38 equalities; 69 rows on their
  bounds at the optimum): at the cap the crossover's working set left 4 directions in
  which the objective is flat to 1e-13, its relative rank test kept them, and the step
  of norm 5e13 found no descent; every method stopped at the cap (auto, nf, snf up to
  5e-6 relative above the optimum; tick 400's level, not stored, 2.6 %). The objective's
  rank in the working set's nullspace is now decided against the objective rows' length.
* ``schur_dependent_saturated``: snf, dependent saturated rows with explicit active
  rows: their basic multipliers were negative, a released row broke, came back, cycled.
  With ls, level 3's hard rows contradict each other by 2e-9 (one started that far
  beyond its bound): the IPM's multipliers ran to 1e70, and which two of the three
  dependent rows the refinement's QR pivoted on, rounding noise there, decided whether
  the level ended at the cap (the compiled core capped, the numpy solver did not, and
  did on 1-ulp perturbations of the data half the time). Rows pushed past their bound
  are now pivoted first and the step made again, and a row that kept its start value
  beyond its bound counts as on it for the multipliers.
* ``schur_regularised_equalities``: snf, one level of two equalities of norms 4e-3 and
  6e2: the Schur form's regularisation (1e-10) makes its Newton steps converge by a
  factor 0.6 per iteration, KKT 3.5e-10 after 20 (the refinement now finishes a level of
  equalities at the cap).
* ``schur_equalities_stall``: snf, a level of equalities on nearly dependent explicit
  active rows stalled at a stationarity of 4e-7 (2e-9 relative) for every iteration.
"""

from pathlib import Path

import numpy as np
import pytest

from certificate import certify, lex_equal
from make_references import load_npz_levels, load_problem, load_reference, problems
from solver import Level, solve

DATA = Path(__file__).parent / "data" / "regressions"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))
WARM = sorted(p.stem for p in (DATA / "warm").glob("*.npz"))
CAPPED = sorted(p.stem for p in (DATA / "capped").glob("*.npz"))
METHODS = ["auto", "nf", "ls", "snf"]


def test_all_regressions_present():
    assert CASES == ["centring_cycle", "far_scaled_rows", "schur_singular_c", "slow_feasibility"]
    assert sorted(p.stem for p in (DATA / "known").glob("*.npz")) == []
    assert WARM == ["degenerate_activation", "inaccurate_dominated_level", "one_sided_gradient",
                    "rounding_violation_activated", "violated_row_inside",
                    "warm_one_sided_gradient", "zero_column_nnls"]
    assert CAPPED == ["crossover_cycle", "far_optimal_set", "far_optimal_set_blocked",
                      "far_pushed_level", "push_velocity_level", "schur_dependent_saturated",
                      "schur_equalities_stall", "schur_regularised_equalities",
                      "slow_pushed_level", "stationarity_rounding"]


@pytest.mark.parametrize("path", problems(), ids=lambda p: p.name)
def test_stored_reference_is_certified(path):
    """The stored answer still passes the KKT certificate and matches its objectives."""
    levels, n = load_problem(path)
    ref = load_reference(path)
    assert ref["x"].shape == (n,) and ref["f"].shape == (len(levels),)
    assert "KKT-certified" in ref["method"]
    failed = [k for k, c in enumerate(certify(levels, ref["x"])) if not c.ok]
    assert not failed, f"stored reference fails the certificate at level(s) {failed}"
    from oracle import level_objectives
    assert lex_equal(level_objectives(levels, ref["x"]), ref["f"], 1e-12) is None


def check_against_reference(levels, res, ref, what: str, rtol: float = 1e-6) -> None:
    """Finite, every level tied with the stored reference, and KKT-certified."""
    assert np.all(np.isfinite(res.x)), what
    bad = lex_equal(res.f, ref["f"], rtol)
    assert bad is None, (f"{what}: level {bad + 1} f = {res.f[bad]!r}, reference "
                         f"{ref['f'][bad]!r} ({ref['method']}); all f {res.f.tolist()}")
    failed = [(k, c.residual) for k, c in enumerate(certify(levels, res.x)) if not c.ok]
    assert not failed, f"{what}: KKT certificate fails at (level, residual) {failed}"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", WARM)
def test_refinement_regression(case, method):
    """Cold and (with a ``before`` problem) warm-started: the stored answer on every level."""
    path = DATA / "warm" / f"{case}.npz"
    data = np.load(path)
    levels, n = load_npz_levels(data), int(data["n"])
    ref = load_reference(path)
    cold = solve(levels, method=method, n=n)
    check_against_reference(levels, cold, ref, f"{case} {method} cold")
    if "before_p" in data:
        before = solve(load_npz_levels(data, "before"), method=method, n=n)
        warm = solve(levels, method=method, n=n, warm_start=before.warm_start)
        check_against_reference(levels, warm, ref, f"{case} {method} warm")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", CASES)
def test_regression(case, method):
    path = DATA / f"{case}.hlsp.txt"
    levels, n = load_problem(path)
    res = solve(levels, method=method, n=n)
    assert res.success, res.message
    check_against_reference(levels, res, load_reference(path), f"{case} {method}")


def test_degenerate_activation_survives_rounding():
    """warm/degenerate_activation (issue 12, item 4): after a warm start a level leaves a
    row on its bound to rounding; the next level saturates it with a non-unique positive
    multiplier. Once a known limitation (snf 1.2 % worse at level 4 in 10 of 20 draws of a
    1e-15 perturbation, nf in 20 of 20); now every method is right in every draw."""
    path = DATA / "warm" / "degenerate_activation.npz"
    data = np.load(path)
    levels, n = load_npz_levels(data), int(data["n"])
    ref = load_reference(path)
    rng = np.random.default_rng(0)
    for method in METHODS:
        for draw in range(5):
            before = solve(_perturbed(load_npz_levels(data, "before"), rng, 1e-15), method=method, n=n)
            warm = solve(levels, method=method, n=n, warm_start=before.warm_start)
            check_against_reference(levels, warm, ref, f"degenerate activation {method}, draw {draw}")


def _perturbed(levels, rng, eps):
    """The levels with every finite entry multiplied by ``1 + eps N(0, 1)``."""
    out = []
    for lvl in levels:
        fields = {}
        for name in ("A_eq", "b_eq", "A_in", "lb", "ub", "x_lb", "x_ub"):
            val = getattr(lvl, name)
            if val is not None:
                val = np.array(val, dtype=float)
                fin = np.isfinite(val)
                val[fin] *= 1.0 + eps * rng.standard_normal(int(fin.sum()))
            fields[name] = val
        out.append(Level(**fields, name=lvl.name))
    return out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", CAPPED)
def test_capped_level_regression(case, method):
    """Default options (cap 20): no level at the cap, and the stored answer on every level."""
    path = DATA / "capped" / f"{case}.npz"
    levels, n = load_problem(path)
    res = solve(levels, method=method, n=n)
    assert res.success, f"{case} {method}: {res.message}"
    check_against_reference(levels, res, load_reference(path), f"{case} {method}")
