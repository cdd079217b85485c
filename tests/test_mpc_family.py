"""Issue 12.1: the LIPM walking MPC hierarchy (``tests/mpc_family.py``) keeps level 1.

Level 1 is the initial state and the dynamics (51 consistent equality rows), level 2
the ZMP support intervals, level 3 tracking, level 4 an input regularisation. Before
the fix NIPM-nf (and ``auto``, which picks nf on level 2 by rule (28): n_r = 16 against
32 one-sided rows) moved ``x`` off level 1 to ``f_1 = 3e-7..3e-2`` on every instance:
the column of the last input ``u_15`` in the projected level-2 rows is rounding noise
(no ZMP row before the end of the horizon sees it), the Jacobi equilibration scaled it
up to a unit column and the step along it to ``~1e16``, and ``x += N dz`` carried
``eps |dz|`` of ``A_1 N`` into level 1. IPM-snf broke level 1 on one instance
(``f_1 = 4e-15``, Schur solves of weights up to ``1e9`` no longer kept the active rows),
and nf / snf left level 1 at ``f_1 = 1e-22`` / ``1e-18`` from the regularisation bias of
its single normal-equations step.

A higher level made worse by a lower one is the one failure a prioritised controller
must never have: every method, with and without the refinement, must leave level 1 at
rounding, and every level that converged must tie with the exact certified cascade.
"""

from functools import lru_cache

import numpy as np
import pytest

from certificate import exact_cascade
from mpc_family import N_VARS, SEEDS, instance
from solver import Options, solve

METHODS = ["auto", "nf", "ls", "snf"]
OPTIONS = {"default": Options(), "no-polish": Options(polish=False),
           "cap100": Options(max_iter=100)}


@lru_cache(maxsize=None)
def reference(seed):
    return exact_cascade(instance(seed), N_VARS)


def level1_ok(levels, x):
    """``f_1 <= 1e-20``, or its residual within ``1e-12`` of the rows' scale."""
    E, e = levels[0].A_eq, levels[0].b_eq
    r = E @ x - e
    f1 = float(r @ r)
    scale = np.linalg.norm(E) * np.linalg.norm(x) + np.linalg.norm(e)
    return f1 <= 1e-20 or np.sqrt(f1) <= 1e-12 * scale, f1


def test_family_shape():
    for seed in SEEDS:
        levels = instance(seed)
        assert len(levels) == 4
        assert levels[0].A_eq.shape == (51, 67)
        assert levels[1].A_in.shape == (16, 67)
        # level 1 is consistent: the exact cascade meets it to rounding
        assert reference(seed)[1][0] <= 1e-24
    # the instances differ
    assert len({instance(s)[0].b_eq.tobytes() for s in SEEDS}) == len(SEEDS)
    assert len({instance(s)[1].lb.tobytes() for s in SEEDS}) == len(SEEDS)


@pytest.mark.parametrize("opt", list(OPTIONS), ids=str)
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_level_one_kept_and_levels_tie(seed, method, opt):
    levels = instance(seed)
    res = solve(levels, method=method, options=OPTIONS[opt])
    assert np.all(np.isfinite(res.x))
    ok, f1 = level1_ok(levels, res.x)
    assert ok, f"{method}/{opt} seed {seed}: level 1 broken, f_1 = {f1:.3g}"
    _, f_ref, _ = reference(seed)
    for k, lv in enumerate(res.levels):
        if lv.status == "max_iter":
            break  # not certified; the levels below start from an unconverged point
        assert abs(lv.f - f_ref[k]) <= 1e-6 * (1 + abs(f_ref[k])), (
            f"{method}/{opt} seed {seed}: level {k + 1} f = {lv.f:.10g}, exact {f_ref[k]:.10g}")


@pytest.mark.parametrize("seed", SEEDS)
def test_default_solves_converge(seed):
    """At the default cap every method certifies every level of the family."""
    for method in METHODS:
        res = solve(instance(seed), method=method)
        assert res.status == "solved", (method, res.message)


def test_direction_no_row_sees_projects_to_exact_zero():
    """The cause: on level 1's nullspace, the direction of the last input ``u_15`` is seen
    by no ZMP row (they stop at ``x_15``). ``G N`` holds rounding noise there (~1e-17),
    which the Jacobi equilibration of NIPM-nf turned into a unit column and a ``1e16``
    step; the projection must return an exact zero column instead."""
    from solver.subspace import NullspaceSubspace, times_basis
    levels = instance(0)
    E, G = levels[0].A_eq, levels[1].A_in
    space = NullspaceSubspace(N_VARS, Options(), "nf", keep_stages=False)
    space.add_active(E, np.linalg.norm(E, axis=1), None)
    assert space.n_free == 16
    raw = G @ space.N
    unseen = np.flatnonzero(np.abs(raw).max(axis=0) < 1e-14 * np.abs(raw).max())
    assert unseen.size == 1 and np.abs(raw[:, unseen]).max() > 0  # noise, not zero
    P = space.project(G, np.linalg.norm(G, axis=1))
    assert not P[:, unseen].any()
    # every other entry is left as the product gave it (times_basis: the ZMP rows have
    # few entries and are summed entry by entry, which rounds unlike the matrix product)
    product = times_basis(G, space.N)
    np.testing.assert_allclose(product, raw, rtol=0, atol=1e-15 * np.abs(raw).max())
    keep = np.setdiff1d(np.arange(16), unseen)
    assert np.array_equal(P[:, keep][1:], product[:, keep][1:])  # row 0 (x_0 only) is zeroed
    assert not P[0].any()
