"""solver.lapack against numpy/scipy, compiled and as plain Python; solver.jit's cache.

Every wrapper is checked on random and rank-deficient matrices (square, tall, wide, empty)
against numpy/scipy and against its defining identities. The same tests run twice: in this
process (compiled when numba is installed) and, by ``test_plain_python_mode``, in a
subprocess with ``NUMBA_DISABLE_JIT=1`` (the wrappers as plain Python, the raw routines
through scipy's f2py wrappers). With numba, two more subprocesses share an empty cache
folder: the first compiles (and logs the one-line message), the second loads from the
cache and compiles nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sl

from solver import jit, lapack

ROOT = Path(__file__).resolve().parents[1]
CHILD = os.environ.get("HLSP_LAPACK_TEST_CHILD") == "1"
SIZES = [1, 7, 38]
SHAPES = [(7, 7), (12, 5), (5, 12), (38, 20), (1, 4), (4, 1)]


def rng(seed=0):
    return np.random.default_rng(seed)


def low_rank(m, n, r, seed=1):
    g = rng(seed)
    return g.standard_normal((m, r)) @ g.standard_normal((r, n))


def spd(n, seed=2):
    a = rng(seed).standard_normal((n, n))
    return a @ a.T + n * np.eye(n)


def close(a, b, tol=1e-10):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = 1.0 + max(np.abs(b).max(initial=0.0), np.abs(a).max(initial=0.0))
    assert np.abs(a - b).max(initial=0.0) <= tol * scale, np.abs(a - b).max()


def test_mode_matches_the_environment():
    disabled = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
    assert jit.JIT_ENABLED == (jit.NUMBA_AVAILABLE and not disabled)
    if jit.JIT_ENABLED:
        assert hasattr(lapack.cholesky, "py_func")        # a numba dispatcher
    else:
        assert not hasattr(lapack.cholesky, "py_func")    # the plain function


def test_routines_match_scipys_signatures():
    for name, kinds in lapack.ROUTINES.items():
        lapack._check_signature(name, kinds)               # raises on a mismatch
    with pytest.raises(ImportError):
        lapack._check_signature("dpotrf", "ciA")


def test_compiled_sources_cover_the_compiled_modules():
    names = {p.name for p in jit.compiled_sources()}
    assert {"jit.py", "lapack.py"} <= names
    package = jit.PACKAGE_DIR
    defining = {p.name for p in package.glob("*.py") if "@njit" in p.read_text()}
    assert defining <= names and "jit_nipm.py" in defining
    # the Python glue around the compiled call and the numpy solver: not in the stamp
    # (editing them must not recompile the core), as long as no compiled module imports them
    assert not {"core.py", "nipm.py", "ipm.py", "polish.py"} & names


# ---------------------------------------------------------------------- Cholesky
@pytest.mark.parametrize("n", SIZES)
def test_cholesky(n):
    a = spd(n)
    a0 = a.copy()
    l, info = lapack.cholesky(a)
    assert info == 0
    close(l, np.linalg.cholesky(a))
    assert np.array_equal(a, a0)                           # input untouched
    assert np.all(np.triu(l, 1) == 0.0)


def test_cholesky_reports_the_failing_minor():
    _, info = lapack.cholesky(np.diag([1.0, 2.0, 0.0, 3.0]))     # singular at order 3
    assert info == 3
    _, info = lapack.cholesky(np.diag([1.0, -1.0, 2.0]))         # indefinite at order 2
    assert info == 2
    b = low_rank(6, 6, 3)
    a = b @ b.T                                                  # rank 3 of 6
    l, info = lapack.cholesky(a)
    # rounding decides whether pivot 4 comes out as a tiny positive number or not
    assert 4 <= info <= 6 or (info == 0 and np.allclose(l @ l.T, a, atol=1e-8))


@pytest.mark.parametrize("n", SIZES)
def test_cho_solve(n):
    a = spd(n)
    l, _ = lapack.cholesky(a)
    for b in (rng(3).standard_normal(n), rng(4).standard_normal((n, 3))):
        b0 = b.copy()
        x, info = lapack.cho_solve(l, b)
        assert info == 0 and x.shape == b.shape
        close(x, sl.cho_solve((np.linalg.cholesky(a), True), b), 1e-9)
        close(a @ x, b, 1e-9)
        assert np.array_equal(b, b0)


# ---------------------------------------------------------------------- triangular solves
@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("trans", [False, True])
def test_solve_triangular(n, lower, trans):
    g = rng(5)
    t = np.tril(g.standard_normal((n, n))) + 3 * np.eye(n)
    if not lower:
        t = t.T.copy()
    full = t + (np.triu(np.ones((n, n)), 1) if lower else np.tril(np.ones((n, n)), -1))
    for b in (g.standard_normal(n), g.standard_normal((n, 2))):
        x, info = lapack.solve_triangular(full, b, lower, trans)   # other triangle ignored
        assert info == 0
        close(x, sl.solve_triangular(t, b, lower=lower, trans=int(trans)), 1e-9)


def test_solve_triangular_reports_a_zero_pivot():
    t = np.tril(np.ones((4, 4)))
    t[2, 2] = 0.0
    _, info = lapack.solve_triangular(t, np.ones(4), True, False)
    assert info == 3


# ---------------------------------------------------------------------- pivoted QR
def check_qr(a, q, r, perm, full):
    m, n = a.shape
    k = min(m, n)
    cols = m if full else k
    assert q.shape == (m, cols) and r.shape == (cols, n) and perm.shape == (n,)
    assert sorted(perm.tolist()) == list(range(n))
    close(q @ r, a[:, perm], 1e-10)
    close(q.T @ q, np.eye(cols), 1e-12)
    assert np.all(np.tril(r, -1) == 0.0)
    d = np.abs(np.diag(r))
    assert np.all(d[1:] <= d[:-1] * (1 + 1e-12) + 1e-300)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("full", [False, True])
def test_qr_pivoted(shape, full):
    a = rng(6).standard_normal(shape)
    a0 = a.copy()
    q, r, perm, info = lapack.qr_pivoted(a, full)
    assert info == 0
    check_qr(a, q, r, perm, full)
    qs, rs, ps = sl.qr(a, pivoting=True, mode="full" if full else "economic")
    assert np.array_equal(perm, ps)                        # the same LAPACK, the same pivots
    close(np.abs(np.diag(r)), np.abs(np.diag(rs)), 1e-12)
    assert np.array_equal(a, a0)


@pytest.mark.parametrize("m,n,rank", [(7, 7, 4), (12, 5, 2), (5, 12, 3), (38, 38, 20)])
def test_qr_pivoted_rank_deficient(m, n, rank):
    a = low_rank(m, n, rank)
    q, r, perm, info = lapack.qr_pivoted(a, True)
    assert info == 0
    check_qr(a, q, r, perm, True)
    d = np.abs(np.diag(r))
    assert d[rank - 1] > 1e-8 * d[0]
    assert np.all(d[rank:] <= 1e-12 * d[0])                # the rank shows on the diagonal
    close(a.T @ q[:, rank:], np.zeros((n, m - rank)), 1e-11)   # complement of the range


def test_qr_pivoted_empty():
    for shape in ((0, 3), (3, 0)):
        q, r, perm, info = lapack.qr_pivoted(np.zeros(shape), True)
        assert info == 0 and q.shape == (shape[0], shape[0]) and r.shape == shape
        assert perm.tolist() == list(range(shape[1]))


@pytest.mark.parametrize("shape", [(7, 7), (12, 5), (5, 12), (38, 20)])
@pytest.mark.parametrize("transpose", [False, True])
def test_ormqr(shape, transpose):
    g = rng(7)
    a = low_rank(*shape, min(shape) - 1) if shape[0] > 6 else g.standard_normal(shape)
    qr, tau, perm, info = lapack.geqp3(a)
    assert info == 0
    qs = sl.qr(a, pivoting=True, mode="full")[0]
    op = qs.T if transpose else qs
    for c in (g.standard_normal(shape[0]), g.standard_normal((shape[0], 3))):
        c0 = c.copy()
        out, info = lapack.ormqr(qr, tau, c, transpose)
        assert info == 0 and out.shape == c.shape
        close(out, op @ c, 1e-11)
        assert np.array_equal(c, c0)


# ---------------------------------------------------------------------- eigen and singular values
@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("deficient", [False, True])
def test_eigh(n, deficient):
    if deficient and n > 1:
        b = low_rank(n, n, max(1, n // 2))
        a = b @ b.T
    else:
        a = rng(8).standard_normal((n, n))
        a = a + a.T
    w, v, info = lapack.eigh(a)
    assert info == 0
    close(w, np.linalg.eigh(a)[0], 1e-10)
    close(a @ v, v * w, 1e-10)
    close(v.T @ v, np.eye(n), 1e-12)
    lower_only = np.tril(a) + np.triu(np.full((n, n), 7.0), 1)   # the upper part is not read
    close(lapack.eigh(lower_only)[0], w, 1e-12)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("deficient", [False, True])
def test_svd(shape, deficient):
    k = min(shape)
    a = low_rank(*shape, max(1, k // 2)) if deficient else rng(9).standard_normal(shape)
    a0 = a.copy()
    u, s, vt, info = lapack.svd(a)
    assert info == 0
    assert u.shape == (shape[0], k) and s.shape == (k,) and vt.shape == (k, shape[1])
    close(s, np.linalg.svd(a, compute_uv=False), 1e-10)
    close((u * s) @ vt, a, 1e-10)
    close(u.T @ u, np.eye(k), 1e-10)
    close(vt @ vt.T, np.eye(k), 1e-10)
    assert np.array_equal(a, a0)


def test_svd_empty():
    u, s, vt, info = lapack.svd(np.zeros((3, 0)))
    assert info == 0 and u.shape == (3, 0) and s.shape == (0,) and vt.shape == (0, 0)


def test_inputs_of_any_layout():
    """Fortran-order and strided inputs give the same answers as C-order ones."""
    a = rng(10).standard_normal((9, 6))
    for view in (np.asfortranarray(a), a[::2, :]):
        check_qr(view, *lapack.qr_pivoted(view, False)[:3], False)
        u, s, vt, _ = lapack.svd(view)
        close((u * s) @ vt, view)
    m = spd(6)
    mf = np.asfortranarray(m)
    l, _ = lapack.cholesky(mf)
    close(l, np.linalg.cholesky(m))
    w, v, _ = lapack.eigh(mf)
    close(m @ v, v * w)
    b = np.asfortranarray(rng(11).standard_normal((6, 2)))
    close(m @ lapack.cho_solve(np.asfortranarray(l), b)[0], b, 1e-9)


# ---------------------------------------------------------------------- modes and cache
@pytest.mark.skipif(CHILD, reason="inside the plain-Python run already")
def test_plain_python_mode():
    """The same tests with NUMBA_DISABLE_JIT=1: wrappers as plain Python, scipy's LAPACK."""
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "HLSP_LAPACK_TEST_CHILD": "1"}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(Path(__file__))], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


CACHE_PROBE = """
import json, time
t0 = time.perf_counter()
import numpy as np
from solver import lapack
t1 = time.perf_counter()
l, info = lapack.cholesky(np.eye(3) * 4.0)
t2 = time.perf_counter()
st = lapack.cholesky.stats
print(json.dumps({"hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values()),
                  "path": st.cache_path, "import_s": t1 - t0, "first_call_s": t2 - t1,
                  "ok": bool(info == 0 and abs(l[0, 0] - 2.0) < 1e-15)}))
"""


def test_the_compile_estimate_counts_only_what_must_compile(monkeypatch):
    """The first-compile message's estimate: functions loaded, always inlined, or with a
    valid cache index (another signature compiles in a second) are not counted; those
    without one are, and so is one whose index numba cannot read."""
    from types import SimpleNamespace as NS

    def fake(overloads=None, inline=None, index=None, broken=False):
        def load():
            if broken:
                raise AttributeError("numba moved it")
            return index or {}
        return NS(overloads=overloads or {}, targetoptions={"inline": inline} if inline else {},
                  _cache=NS(_cache_file=NS(_load_index=load)))

    def body():   # 10 lines of code
        a = 1
        a += 1
        a += 1
        a += 1
        a += 1
        a += 1
        a += 1
        a += 1
        a += 1
        return a
    cases = [(fake(overloads={"sig": 1}), False), (fake(inline="always"), False),
             (fake(index={"sig": 1}), False), (fake(), True), (fake(broken=True), True)]
    for disp, counted in cases:
        assert jit._needs_compile(disp) is counted
    monkeypatch.setattr(jit, "_registry", [(d, body) for d, _ in cases])
    assert jit._estimate_seconds() == pytest.approx(jit.FIRST_COMPILE_OVERHEAD_S
                                                    + 2 * 10 * jit.SECONDS_PER_LINE)


@pytest.mark.skipif(CHILD or not jit.JIT_ENABLED, reason="needs numba (compiled mode)")
def test_cache_is_reused_by_a_second_process(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    runs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", CACHE_PROBE], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs.append((json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr))
    (first, first_err), (second, second_err) = runs
    assert first["ok"] and second["ok"]
    assert first["misses"] == 1 and first["hits"] == 0
    assert second["misses"] == 0 and second["hits"] == 1       # loaded, not compiled
    assert Path(first["path"]) == tmp_path.resolve() / jit.CACHE_SUBDIR
    assert "compiling the numeric core" in first_err           # the one-line message
    assert "compiling the numeric core" not in second_err
