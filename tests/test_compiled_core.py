"""The compiled core (``solver.core``, ``solver/jit_*.py``) against the numpy solver.

``solver.solve`` runs a solve (cold or warm-started, nf / ls / auto) as one compiled call
and hands what that path cannot finish (NNLS for dependent saturated rows, snf,
multipliers) to the numpy solver (``solver.nipm.solve``, the reference). Here both solve
the same problems and must agree on everything a caller sees: ``x``, every level's
objective, status, form, remaining variables, virtual rows, Newton iterations, active
sets, and the warm-start record. A count checks that the compiled path did finish most of
them (a path that always fell back would pass the comparison).

Tolerance: ``x`` to ``1e-9 (1 + |x|)``, ``f`` to ``1e-9`` relative. The Newton iterations
factorise by the same LAPACK calls as the numpy forms, but the products around them go
through numba's BLAS calls (``gemm`` where numpy takes ``syrk``, other kernels for
``A.T @ v``), numba's summation order, and loops where LAPACK's calls cost more than their
arithmetic (``Q`` or ``R^{-1}`` times one vector: ``solver.jit_nullspace.apply_q``,
``upper_solve_inplace``): rounding-level differences that the iterations carry to about
``1e-13`` (worst on the case set). Where ``x`` is not unique (a level leaves
directions that no lower level fixes, and the regularised normal equations pick one by
rounding: ``a_eq_*`` with nf, ``1e-4``), the reference's own forms disagree as much; there
only the objectives and the active sets are compared.
"""

import os
import subprocess
from collections import Counter
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings

from certificate import lex_equal
from hlsp_strategies import SETTINGS, hlsps
from solver import core, nipm
from solver.io import read_case

DATA = Path(__file__).parent / "data"
CASES = sorted(p.name[: -len(".hlsp.txt")] for p in DATA.glob("*.hlsp.txt"))
ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not core.compiled_path_enabled(),
                                reason="numba is not installed (or HLSP_COMPILED=0)")


def x_unique(levels, n, x_ref, method) -> bool:
    """Whether the reference's other forms find the same ``x`` (else it is not unique)."""
    for other in ("nf", "ls"):
        if other != method:
            x = nipm.solve(levels, other, n=n).x
            if np.abs(x - x_ref).max(initial=0.0) > 1e-7 * (1.0 + np.abs(x_ref).max(initial=0.0)):
                return False
    return True


def assert_same(a, b, what: str, levels=None, n=None, method="auto", tol=1e-9) -> None:
    """Two Results a caller cannot tell apart (x and f to ``tol``, see the module)."""
    assert a.status == b.status and a.success == b.success, what
    assert a.iterations == b.iterations, f"{what}: iterations {a.iterations} vs {b.iterations}"
    scale = 1.0 + np.abs(b.x).max(initial=0.0)
    dx = np.abs(a.x - b.x).max(initial=0.0)
    assert dx <= tol * scale or (levels is not None and not x_unique(levels, n, b.x, method)), \
        f"{what}: x differs by {dx:.3g}"
    assert np.allclose(a.f, b.f, rtol=tol, atol=1e-14), f"{what}: f {a.f} vs {b.f}"
    for k, (la, lb) in enumerate(zip(a.levels, b.levels)):
        w = f"{what}, level {k + 1}"
        assert (la.status, la.method, la.n_remaining, la.n_virtual, la.iterations) == \
            (lb.status, lb.method, lb.n_remaining, lb.n_virtual, lb.iterations), w
        for name in ("active_eq", "active_in", "active_bounds"):
            assert np.array_equal(getattr(la, name), getattr(lb, name)), f"{w}: {name}"
        for name in ("eq_residual", "in_violation", "bound_violation"):
            va, vb = getattr(la, name), getattr(lb, name)
            assert (va is None) == (vb is None), f"{w}: {name}"
            if va is not None and dx <= tol * scale:  # rows of size |A| at x equal to 1e-9 |x|
                assert np.allclose(va, vb, rtol=100 * tol, atol=10 * tol * scale), f"{w}: {name}"
    assert len(a.warm_start.saturated) == len(b.warm_start.saturated), what


def assert_records_lead_to_the_same(levels, n, method, a, b, what: str) -> None:
    """The warm-start records may differ in a row whose multiplier is at rounding level
    (recorded when its slack is below 1e-2 of it); the next solve from either has the
    same objectives (its x may differ where the optimum is not unique)."""
    ra = nipm.solve(levels, method, n=n, warm_start=a.warm_start)
    rb = nipm.solve(levels, method, n=n, warm_start=b.warm_start)
    if ra.success and rb.success:
        assert lex_equal(ra.f, rb.f, 1e-8) is None, f"{what}: next solve {ra.f} vs {rb.f}"


def test_case_set_cold_and_warm_started_both_ways():
    before = dict(core.FALLBACKS)
    solves = 0
    for case in CASES:
        c = read_case(DATA / f"{case}.hlsp.txt")
        for method in ("auto", "nf", "ls"):
            compiled = core.solve(c.levels, method, n=c.n)
            cold = nipm.solve(c.levels, method, n=c.n)
            assert_same(compiled, cold, f"{case} {method} cold", c.levels, c.n, method)
            compiled = core.solve(c.levels, method, n=c.n, warm_start=cold.warm_start)
            reference = nipm.solve(c.levels, method, n=c.n, warm_start=cold.warm_start)
            assert_same(compiled, reference, f"{case} {method}", c.levels, c.n, method)
            assert_records_lead_to_the_same(c.levels, c.n, method, compiled, reference,
                                            f"{case} {method}")
            solves += 2
    fell_back = sum(core.FALLBACKS[k] - before[k] for k in core.FALLBACKS)
    # 270 of 282 finish compiled; the other 12 are the cold solves of 4 cases whose
    # refinement needs NNLS (dependent saturated rows, not ported)
    assert fell_back <= 0.1 * solves, core.FALLBACKS
    assert core.FALLBACKS["nnls"] - before["nnls"] == fell_back, core.FALLBACKS


def compare(compiled, reference, what, levels, n, method, stats) -> bool:
    """:func:`assert_same`, counted: on the property-test family (exact dependencies,
    rows of norm 1e-3 beside 1e3, inconsistent duplicates) rounding decides some steps
    (an iteration more or less, which of two dependent rows the nullspace drops, a
    refinement accepted at its threshold). Those results tie in ``f`` or differ where
    one of the two solvers found the better point; they are counted, not failed."""
    stats["total"] += 1
    try:
        assert_same(compiled, reference, what, levels, n, method)
        stats["same"] += 1
        return True
    except AssertionError:
        pass
    if compiled.success != reference.success:
        stats["status differs"] += 1
    else:
        bad = lex_equal(compiled.f, reference.f, 1e-6)
        if bad is None:
            stats["tie in f"] += 1
        elif compiled.f[bad] < reference.f[bad]:
            stats["compiled better"] += 1
        else:
            stats["compiled worse"] += 1
    return False


def test_random_cold_and_warm_starts_both_ways():
    stats = Counter()

    @settings(max_examples=60, **SETTINGS)
    @given(hlsps(), hlsps())
    def prop(problem, other):
        levels, n = problem
        before = dict(core.FALLBACKS)
        for method in ("auto", "nf", "ls"):
            compiled = core.solve(levels, method, n=n)
            reference = nipm.solve(levels, method, n=n)
            compare(compiled, reference, f"{method} cold", levels, n, method, stats)
            for prev in (reference,                                  # its own record
                         nipm.solve(other[0], method, n=other[1])):  # another problem's
                compiled = core.solve(levels, method, n=n, warm_start=prev.warm_start)
                reference = nipm.solve(levels, method, n=n, warm_start=prev.warm_start)
                if compare(compiled, reference, method, levels, n, method, stats):
                    assert_records_lead_to_the_same(levels, n, method, compiled, reference,
                                                    method)
        # every solve ran compiled, except where NNLS reached its cap (scipy raises there)
        assert all(core.FALLBACKS[k] == before[k] for k in core.FALLBACKS
                   if k != "nnls"), core.FALLBACKS

    prop()
    print(dict(stats))
    total = stats["total"]
    assert total >= 500, stats
    assert stats["same"] >= 0.9 * total, stats
    assert stats["status differs"] + stats["compiled worse"] <= 0.02 * total, stats


def test_options_reach_the_compiled_path():
    """Non-default options (max_iter, polish off) run compiled and agree with numpy.

    Without the refinement a level ends where the KKT test passes (``tol`` relative on the
    gradient): rounding moves that point within the tolerance, ``f`` by up to ``1e-7``
    relative here; x and f are compared to ``1e-6`` then."""
    from solver import Options
    c = read_case(DATA / "c_mixnp_n20_p4_s1.hlsp.txt")
    before = dict(core.FALLBACKS)
    for opts in (Options(max_iter=3), Options(polish=False), Options(tol=1e-8),
                 Options(max_iter=2, polish=False)):
        for method in ("auto", "nf", "ls"):
            a = core.solve(c.levels, method, opts, n=c.n)
            b = nipm.solve(c.levels, method, opts, n=c.n)
            assert_same(a, b, f"{opts} {method}", c.levels, c.n, method,
                        tol=1e-9 if opts.polish else 1e-6)
            assert a.message == b.message
    # all of them compiled, the capped ones too (max_iter=3)
    assert all(core.FALLBACKS[k] == before[k] for k in core.FALLBACKS), core.FALLBACKS


def test_the_twins_run_as_plain_python():
    """NUMBA_DISABLE_JIT=1 with HLSP_COMPILED=1: the compiled modules run as Python."""
    code = "\n".join([
        "import numpy as np",
        "from solver import core, nipm",
        "from solver.io import read_case",
        "assert not core.JIT_ENABLED and core.compiled_path_enabled()",
        "c = read_case('tests/data/c_mixnp_n20_p4_s1.hlsp.txt')",
        "cold = nipm.solve(c.levels, n=c.n)",
        "a = core.solve(c.levels, n=c.n, warm_start=cold.warm_start)",
        "b = nipm.solve(c.levels, n=c.n, warm_start=cold.warm_start)",
        "a2 = core.solve(c.levels, n=c.n)",
        "assert sum(core.FALLBACKS.values()) == 0, core.FALLBACKS",
        "assert np.abs(a.x - b.x).max() < 1e-12 and np.allclose(a.f, b.f, rtol=1e-10, atol=1e-14)",
        "assert np.abs(a2.x - cold.x).max() < 1e-9 and np.allclose(a2.f, cold.f, rtol=1e-9, atol=1e-14)",
        "assert a2.iterations == cold.iterations and a2.iterations > 0",
        "print('plain python ok')"])
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "HLSP_COMPILED": "1", "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=env, cwd=str(ROOT))
    assert proc.returncode == 0 and "plain python ok" in proc.stdout, proc.stderr[-3000:]


def test_switched_off_is_the_numpy_solver():
    code = "\n".join([
        "from solver import core, solve",
        "from solver.io import read_case",
        "assert not core.compiled_path_enabled()",
        "c = read_case('tests/data/c_mixnp_n20_p4_s1.hlsp.txt')",
        "r = solve(c.levels, n=c.n)",
        "solve(c.levels, n=c.n, warm_start=r.warm_start)",
        "assert core.FALLBACKS['disabled'] == 2, core.FALLBACKS",
        "print('off ok')"])
    env = {**os.environ, "HLSP_COMPILED": "0"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=env, cwd=str(ROOT))
    assert proc.returncode == 0 and "off ok" in proc.stdout, proc.stderr[-3000:]


@pytest.mark.parametrize("shape", [(1, 1), (7, 3), (12, 5), (5, 12), (38, 20), (120, 74)])
def test_q_and_triangular_loops_match_lapack(shape):
    """solver.jit_nullspace's loops for one vector against scipy: ``Q c`` and ``Q^T c``
    with the reflectors of ``solver.lapack.geqp3``, and ``R^{-1} b``, ``R^{-T} b`` with its
    triangle read in place (Fortran) and from a C-order copy; inputs left unchanged."""
    import scipy.linalg as sl
    from solver import jit_nullspace, lapack
    g = np.random.default_rng(3)
    a = g.standard_normal(shape)
    qr, tau, perm, info = lapack.geqp3(a)
    q = sl.qr(a, pivoting=True, mode="full")[0]
    for _ in range(3):
        c = g.standard_normal(shape[0])
        c0 = c.copy()
        for transpose, op in ((False, q), (True, q.T)):
            out = jit_nullspace.apply_q(qr, tau, c, transpose)
            np.testing.assert_allclose(out, op @ c, rtol=0, atol=1e-12 * np.abs(c).sum())
        assert np.array_equal(c, c0)
        r = min(shape)
        R = np.triu(qr[:r, :r])
        b = g.standard_normal(r + 2)     # only b[:r] is read
        b0 = b.copy()
        for trans in (False, True):
            exact = sl.solve_triangular(R, b[:r], lower=False, trans=1 if trans else 0)
            for factor in (qr, np.ascontiguousarray(qr)):
                y = jit_nullspace.upper_solve_vec(factor, r, b, trans)
                np.testing.assert_allclose(y, exact, rtol=1e-10, atol=1e-12)
            v = b[:r].copy()
            jit_nullspace.upper_solve_inplace(qr, r, v, trans)
            np.testing.assert_allclose(v, exact, rtol=1e-10, atol=1e-12)
        assert np.array_equal(b, b0)


def test_times_basis_is_the_product_and_the_twins_agree_bitwise():
    """solver.subspace.times_basis (rows with few entries added row by row, a square N
    taken for the identity) against the matrix product, and its compiled twin against it
    bit for bit (the same order of operations)."""
    from solver import jit_subspace
    from solver.subspace import times_basis
    rng = np.random.default_rng(7)
    for _ in range(300):
        m, n = int(rng.integers(0, 40)), int(rng.integers(2, 60))
        r = int(rng.integers(0, n))
        M = rng.standard_normal((m, n)) * (rng.random((m, n)) < rng.random() * 0.6)
        M[rng.random(m) < 0.2] = 0.0
        N = rng.standard_normal((n, r))
        P = times_basis(M, N)
        exact = M @ N
        np.testing.assert_allclose(P, exact, rtol=0, atol=1e-13 * (1 + np.abs(M).sum()))
        single = (M != 0).sum(axis=1) <= 1
        assert (P[single] == exact[single]).all()     # one entry: exactly the product
        out = np.full((m, r), np.nan)
        jit_subspace.times_basis(M, N, out)
        assert (out == P).all()
        if r < n:   # the entries found beforehand (the inactive set keeps them)
            cols, count = jit_subspace.sparsity(M)
            out[:] = np.nan
            jit_subspace.times_basis_with(M, cols, count, N, out)
            assert (out == P).all()
    M = rng.standard_normal((5, 4))
    assert (times_basis(M, np.eye(4)) == M).all()


def test_the_inactive_set_keeps_its_rows_entries():
    """The compiled inactive set's stored nonzero columns of every row are those a fresh
    scan finds, after rows join (bounds merging), leave and join again."""
    from solver import jit_active_set as jas
    from solver import jit_subspace
    rng = np.random.default_rng(3)
    n = 24
    st = jas.new_inactive(n, 200)
    m = 0
    for level in range(6):
        k = int(rng.integers(1, 25))
        G = rng.standard_normal((k, n)) * (rng.random((k, n)) < rng.random())
        src = rng.integers(0, 3, k)
        bound = src == 2
        G[bound] = 0.0
        idx = rng.integers(0, n, k)
        G[bound, idx[bound]] = 1.0
        side = np.where(rng.random(k) < 0.5, 1, -1)
        norms = np.sqrt((G * G).sum(axis=1))
        m = jas.add(st, m, level, G, rng.standard_normal(k), src, idx, side, norms,
                    np.arange(k))
        if m:
            m = jas.remove(st, m, rng.random(m) < 0.3)
        cols, count = jit_subspace.sparsity(st[0][:m])
        assert (st[9][:m] == count).all()
        for i in range(m):
            assert (st[8][i, :max(count[i], 0)] == cols[i, :max(count[i], 0)]).all()


def test_multipliers_run_compiled_on_the_case_set():
    """``Options(multipliers=True)`` runs compiled (the recursion (A4) over the nullspace
    updates the compiled core keeps), cold and warm-started, with the numpy solver's
    answer otherwise (every field of ``assert_same``) and multipliers that make every
    level stationary: ``grad f_k = sum_{j<k} A_j^T mu_j`` to ``1e-7 (1 + |grad f_k|)``.
    They are not compared with the numpy solver's: where dependent rows are active the
    multipliers are not unique, and rounding picks one or another (13-21 of the 141
    solves here); ``test_multipliers.py`` checks signs and complementarity against an
    independent cascade."""
    from solver import Options
    from solver.level import validate_levels
    from test_multipliers import multiplier_sum, objective_gradient
    opts = Options(multipliers=True)
    before = dict(core.FALLBACKS)
    for name in CASES:
        c = read_case(DATA / f"{name}.hlsp.txt")
        levels, n = validate_levels(c.levels, c.n)
        for method in ("auto", "nf", "ls"):
            b = nipm.solve(c.levels, method, opts, n=c.n)
            a = core.solve(c.levels, method, opts, n=c.n)
            assert_same(a, b, f"{name} {method}", c.levels, c.n, method)
            aw = core.solve(c.levels, method, opts, n=c.n, warm_start=b.warm_start)
            bw = nipm.solve(c.levels, method, opts, n=c.n, warm_start=b.warm_start)
            assert_same(aw, bw, f"{name} {method} warm", c.levels, c.n, method)
            for res, what in ((a, "cold"), (aw, "warm")):
                mults = res.multipliers
                assert mults is not None and len(mults) == len(levels), what
                for k, (lvl, lm, lr) in enumerate(zip(levels, mults, res.levels)):
                    assert (lm is None) == (lr.method == "skipped"), (name, method, what, k)
                    if lm is None:
                        continue
                    g = objective_gradient(lvl, res.x)
                    gap = np.abs(g - multiplier_sum(levels, lm, k, n)).max(initial=0.0)
                    assert gap <= 1e-7 * (1.0 + np.abs(g).max(initial=0.0)), \
                        f"{name} {method} {what}, level {k + 1}: stationarity {gap:.3g}"
    assert all(core.FALLBACKS[k] == before[k] for k in core.FALLBACKS), core.FALLBACKS
