"""Work the solver must not repeat on a level that stops at the iteration cap.

``regressions/capped/push_velocity_level.npz``: the velocity-regularisation level of
``examples/push_recovery.py`` (Talos, hierarchy B, tick 403, three ticks into the push) as
it reached the IPM: level 1 holds its 258 projected higher-level rows (``A z >= -r0``),
level 2 its 38 projected equalities in 46 variables. With the default options its IPM
stops at the cap of 20 Newton iterations (nf, its iterates stalled 2e-5 from the optimum)
and the refinement certifies the optimum there, or an attempt of the refinement does at
iteration 18 (ls) (``tests/test_regressions.py`` checks the answer for every method). Here
the refinement and the crossover are made to fail, to check two pieces of wasted work that
made that tick of the push the slowest of the run:

* the retry of a capped level with scaled hard-row multipliers (``solver.nipm
  ._retry_level``) when the scaling raised no multiplier above its unit start: the same
  20 iterations, refinement and crossover once more, to the bit;
* the crossover (``solver.polish.crossover_level``) repeating a round that moved nowhere
  (its line search found no descent, no row joined) until its 60 rounds ran out.
"""

from pathlib import Path

import numpy as np
import pytest

import solver.ipm as ipm
import solver.nipm as nipm
import solver.polish as polish
from make_references import load_npz_levels, load_reference
from solver import Options, core, solve

DATA = Path(__file__).parent / "data" / "regressions" / "capped" / "push_velocity_level.npz"


def levels(scale: float = 1.0):
    data = np.load(DATA)
    lv = load_npz_levels(data)
    lv[1].A_eq, lv[1].b_eq = scale * lv[1].A_eq, scale * lv[1].b_eq
    return lv, int(data["n"])


def count_level_solves(monkeypatch) -> list:
    calls = []
    original = nipm.solve_level

    def counted(*args, **kwargs):
        res = original(*args, **kwargs)
        calls.append((kwargs.get("scaled_start", False), res.converged))
        return res
    monkeypatch.setattr(nipm, "solve_level", counted)
    return calls


def refinement_fails(monkeypatch) -> None:
    """The crossover and the interior point's refinement attempts fail: the level ends at
    the cap (the warm start's refinement, without ``w``, is left alone)."""
    monkeypatch.setattr(ipm, "crossover_level", lambda *args, **kwargs: None)
    original = ipm.polish_level

    def polish(*args, **kwargs):
        return None if args[7] is not None else original(*args, **kwargs)
    monkeypatch.setattr(ipm, "polish_level", polish)


@pytest.mark.parametrize("method", ["auto", "nf", "ls"])
def test_no_retry_that_repeats_the_first_run(monkeypatch, method):
    lv, n = levels()
    refinement_fails(monkeypatch)
    calls = count_level_solves(monkeypatch)
    res = nipm.solve(lv, method, n=n, options=Options())
    assert res.levels[1].status == "max_iter"   # the level this file is about
    assert ipm.hard_multiplier_start(lv[1].A_eq, -lv[1].b_eq, np.zeros((0, n)), np.zeros(0), 0) < 1.0
    assert calls == [(False, False)], calls     # one run of level 2, no repeat


def test_the_scaled_retry_still_runs_where_it_changes_the_start(monkeypatch):
    lv, n = levels(scale=100.0)   # gradient 1e4 times larger: hard multipliers start at ~2e2
    refinement_fails(monkeypatch)
    calls = count_level_solves(monkeypatch)
    res = nipm.solve(lv, "nf", n=n, options=Options())
    assert res.levels[1].status == "max_iter"
    assert calls == [(False, False), (True, False)], calls


def test_crossover_stops_at_a_round_that_would_repeat(monkeypatch):
    """A line search that finds no descent (forced here) and no row that joins: the
    crossover gives up at once instead of repeating that round 60 times."""
    data = np.load(DATA)
    E, e = data["problem_1_A_eq"], -data["problem_1_b_eq"]
    A, r0 = data["problem_0_A_in"], -data["problem_0_lb"]
    steps = [0]
    original = polish.lstsq_min_norm

    def counted(*args, **kwargs):
        steps[0] += 1
        return original(*args, **kwargs)
    monkeypatch.setattr(polish, "lstsq_min_norm", counted)   # the step with no working row
    monkeypatch.setattr(polish, "_line_minimum", lambda *args: 0.0)
    m = A.shape[0]
    out = polish.crossover_level(E, e, A, r0, np.zeros(m), np.ones(m), np.zeros(A.shape[1]),
                                 Options(), rounds=60)
    assert out is None and steps[0] == 1, steps


def count_crossovers(monkeypatch, relative_rank: bool = False) -> list:
    """Record every crossover (True: it certified); ``relative_rank``: the refinement's
    attempts decide the objective's rank by the relative rule (as before 2026-12-25)."""
    runs = []
    original = ipm.crossover_level

    def crossover(*args, **kwargs):
        out = original(*args, **kwargs)
        runs.append(out is not None)
        return out
    monkeypatch.setattr(ipm, "crossover_level", crossover)
    if relative_rank:
        polish_original = ipm.polish_level
        monkeypatch.setattr(ipm, "polish_level",
                            lambda *args, **kwargs: polish_original(
                                *args, **{**kwargs, "at_scale": False}))
    return runs


@pytest.mark.parametrize("method", ["auto", "nf", "ls", "snf"])
def test_the_refinement_certifies_the_level_without_the_crossover(monkeypatch, method):
    """The refinement's attempts decide the objective's rank in their guess's nullspace
    against the objective rows' length: with ls an attempt certifies the level before the
    cap; with nf (auto takes it here), whose iterates stall 2e-5 from the optimum, the
    refinement at the cap does. No crossover either way."""
    lv, n = levels()
    runs = count_crossovers(monkeypatch)
    res = nipm.solve(lv, method, n=n, options=Options())
    ref = load_reference(DATA)
    assert res.levels[1].status == "converged"
    assert abs(res.f[1] - ref["f"][1]) <= 1e-8 * ref["f"][1], (res.f, ref["f"])
    if method == "ls":
        assert res.levels[1].iterations < 20 and runs == [], (res.levels[1].iterations, runs)
    elif method != "snf":   # snf: the Schur form's refinement, its own path at the cap
        assert res.levels[1].iterations == 20 and runs == [], runs


@pytest.mark.parametrize("method", ["nf", "ls"])
def test_with_the_relative_rank_rule_only_the_crossover_certifies(monkeypatch, method):
    """What the rule above fixed: decided relative to the projected objective itself, the
    rank counts directions in which the objective is flat to 1e-13; the steps along them
    break rows, every attempt ends at a vertex that breaks a hard row, and only the
    crossover at the cap certifies the level."""
    lv, n = levels()
    runs = count_crossovers(monkeypatch, relative_rank=True)
    res = nipm.solve(lv, method, n=n, options=Options())
    ref = load_reference(DATA)
    assert res.levels[1].status == "converged" and res.levels[1].iterations == 20
    assert runs == [True], runs
    assert abs(res.f[1] - ref["f"][1]) <= 1e-8 * ref["f"][1], (res.f, ref["f"])


@pytest.mark.skipif(not core.compiled_path_enabled(),
                    reason="numba is not installed (or HLSP_COMPILED=0)")
@pytest.mark.parametrize("scale", [1.0, 100.0])
def test_compiled_core_agrees(scale):
    """The compiled twins skip the same work and end where the numpy solver ends."""
    lv, n = levels(scale)
    a = solve(lv, "nf", n=n)
    b = nipm.solve(lv, "nf", n=n)
    assert a.status == b.status and [x.status for x in a.levels] == [x.status for x in b.levels]
    assert [x.iterations for x in a.levels] == [x.iterations for x in b.levels]
    assert np.allclose(a.f, b.f, rtol=1e-8, atol=1e-14), (a.f, b.f)
