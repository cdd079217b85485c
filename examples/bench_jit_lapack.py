"""Benchmark: solver.lapack's compiled LAPACK wrappers, compile and cache costs, per-call time.

Three measurements, one BLAS thread (four with ``--core``):

1. **empty cache** (a subprocess with a new ``NUMBA_CACHE_DIR``): the import of
   ``solver.lapack`` and the first call of every wrapper, i.e. its compile;
2. **warm cache** (a second subprocess, same folder): the import and the first call of every
   wrapper, now a load from the cache; numba's own counters must show cache hits only (no
   recompilation), else the script says so and exits with status 1;
3. **per call**, n = 7, 38, 74 (square matrices, one right-hand side), median of
   interleaved batches: scipy.linalg's function, the raw routines through
   ``scipy.linalg.lapack`` (f2py, what ``solver/`` calls today), our wrapper called from
   Python, and our wrapper called from compiled code (a jitted loop: how the compiled core
   will call it), with the ratios to f2py.

4. with ``--core``, **the whole numeric core** (about three minutes on 2 cores): a
   subprocess with a new ``NUMBA_CACHE_DIR`` imports the solver and solves one case of
   ``tests/data`` cold, i.e. compiles everything a solve runs; a second one with the same
   folder does the same from the cache. Both times, the first-compile log line and its
   estimate are printed.

Prints the tables, writes JSON and a PNG (per-call times per size).

    python examples/bench_jit_lapack.py [--sizes 7,38,74] [--core]
        [--json out/bench_jit_lapack.json] [--out out] [--no-plot]

Without numba (``pip install numba``) the wrappers run as plain Python through scipy: the
script then measures only that and says so.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy is imported

import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg as sl  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from common import legend_outside, parser, pyplot, save, version, write_outputs  # noqa: E402
from solver import jit, lapack  # noqa: E402

WRAPPERS = ("cholesky", "cho_solve", "solve_triangular", "qr_pivoted", "ormqr", "eigh", "svd")

# a child process: import, then call every wrapper once, timing each call
PROBE = r"""
import json, os, sys, time
t0 = time.perf_counter()
import numpy as np
import scipy.linalg
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
from solver import lapack
t_import = time.perf_counter() - t0
t_parts = {"numpy_scipy_s": t1 - t0, "numba_s": t2 - t1, "solver_s": time.perf_counter() - t2}
n = 7
g = np.random.default_rng(0)
a = g.standard_normal((n, n)); s = a @ a.T + n * np.eye(n); b = g.standard_normal(n)
l = np.linalg.cholesky(s)
qr, tau = np.asfortranarray(a), np.zeros(n)
calls = {"cholesky": lambda: lapack.cholesky(s), "cho_solve": lambda: lapack.cho_solve(l, b),
         "solve_triangular": lambda: lapack.solve_triangular(l, b, True, False),
         "qr_pivoted": lambda: lapack.qr_pivoted(a, False),
         "ormqr": lambda: lapack.ormqr(qr, tau, b, False),
         "eigh": lambda: lapack.eigh(s), "svd": lambda: lapack.svd(a)}
first = {}
for name, call in calls.items():
    t = time.perf_counter(); call(); first[name] = time.perf_counter() - t
hits = misses = 0
for name in calls:
    st = getattr(getattr(lapack, name), "stats", None)
    if st is not None:
        hits += sum(st.cache_hits.values()); misses += sum(st.cache_misses.values())
print(json.dumps({"import_s": t_import, "import_parts": t_parts, "first_call_s": first, "cache_hits": hits,
                  "cache_misses": misses}))
"""


# a child process: import the solver, then one cold solve (the whole core compiled or loaded)
CORE_PROBE = r"""
import json, time
t0 = time.perf_counter()
from solver import solve
from solver.io import read_case
t_import = time.perf_counter() - t0
case = read_case("tests/data/c_mixnp_n20_p4_s1.hlsp.txt")
t1 = time.perf_counter()
res = solve(case.levels, n=case.n)
t_solve = time.perf_counter() - t1
t2 = time.perf_counter()
solve(case.levels, n=case.n)
print(json.dumps({"import_s": t_import, "first_solve_s": t_solve,
                  "second_solve_s": time.perf_counter() - t2, "success": bool(res.success)}))
"""


def run_probe(cache: Path, code: str = PROBE, timeout: float = 600) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    env.update(NUMBA_CACHE_DIR=str(cache), OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    if proc.returncode != 0:
        raise SystemExit(f"probe failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


# ---------------------------------------------------------------------- per-call timing
def _reps(fn, budget: float) -> int:
    """Calls of ``fn()`` that take about ``budget`` seconds (after a warm-up call)."""
    fn()
    t0 = time.perf_counter()
    fn()
    return max(1, int(budget / max(time.perf_counter() - t0, 1e-8)))


def _batch(fn, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def interleaved(candidates: dict, budget: float = 0.01, batches: int = 9) -> dict:
    """Median seconds per call of every candidate, the candidates timed in turn within
    each batch (so that a burst of load from other processes hits them alike).

    A candidate is ``fn`` (timed in a Python loop) or ``("loop", loop, args)``: a compiled
    loop ``loop(*args, reps)`` calling the function ``reps`` times.
    """
    plans = {}
    for key, cand in candidates.items():
        if isinstance(cand, tuple):
            _, loop, args = cand
            reps = 10 * _reps(lambda: loop(*args, 10), budget)
            plans[key] = (lambda loop=loop, args=args, reps=reps:
                          _batch(lambda: loop(*args, reps), 1) / reps)
        else:
            reps = _reps(cand, budget)
            plans[key] = lambda cand=cand, reps=reps: _batch(cand, reps)
    times: dict[str, list[float]] = {k: [] for k in plans}
    for i in range(batches):
        for key in (list(plans) if i % 2 == 0 else list(plans)[::-1]):
            times[key].append(plans[key]())
    return {k: statistics.median(v) for k, v in times.items()}


def compiled_loops():
    """Jitted loops calling each wrapper ``reps`` times (compiled code calling compiled code)."""
    from numba import njit

    @njit(cache=True)
    def loop_cholesky(s, reps):
        for _ in range(reps):
            lapack.cholesky(s)

    @njit(cache=True)
    def loop_cho_solve(l, b, reps):
        for _ in range(reps):
            lapack.cho_solve(l, b)

    @njit(cache=True)
    def loop_solve_triangular(l, b, reps):
        for _ in range(reps):
            lapack.solve_triangular(l, b, True, False)

    @njit(cache=True)
    def loop_qr_pivoted(a, reps):
        for _ in range(reps):
            lapack.qr_pivoted(a, False)

    @njit(cache=True)
    def loop_ormqr(qr, tau, b, reps):
        for _ in range(reps):
            lapack.ormqr(qr, tau, b, False)

    @njit(cache=True)
    def loop_eigh(s, reps):
        for _ in range(reps):
            lapack.eigh(s)

    @njit(cache=True)
    def loop_svd(a, reps):
        for _ in range(reps):
            lapack.svd(a)

    return {"cholesky": loop_cholesky, "cho_solve": loop_cho_solve,
            "solve_triangular": loop_solve_triangular, "qr_pivoted": loop_qr_pivoted,
            "ormqr": loop_ormqr, "eigh": loop_eigh, "svd": loop_svd}


def time_size(n: int, loops: dict | None) -> dict:
    g = np.random.default_rng(n)
    a = g.standard_normal((n, n))
    s = a @ a.T + n * np.eye(n)
    b = g.standard_normal(n)
    l = np.linalg.cholesky(s)
    qr, tau, _, _ = lapack.geqp3(a)
    qr_s, _, tau_s, _, _ = sl.lapack.dgeqp3(np.asfortranarray(a))
    lwork = int(sl.lapack.dormqr("L", "N", qr_s, tau_s, b[:, None], -1)[1][0])
    f2py = sl.lapack
    ormqr_f2py = lambda: f2py.dormqr("L", "N", qr_s, tau_s, b[:, None], lwork)  # noqa: E731
    scipy_calls = {    # scipy's functions (input checks included)
        "cholesky": lambda: sl.cholesky(s, lower=True),
        "cho_solve": lambda: sl.cho_solve((l, True), b),
        "solve_triangular": lambda: sl.solve_triangular(l, b, lower=True),
        "qr_pivoted": lambda: sl.qr(a, pivoting=True, mode="economic"),
        "ormqr": ormqr_f2py,   # no scipy function applies a stored Q
        "eigh": lambda: sl.eigh(s, driver="evd"),
        "svd": lambda: sl.svd(a, full_matrices=False, lapack_driver="gesdd"),
    }

    def qr_f2py():
        qr_, _, tau_, _, _ = f2py.dgeqp3(a)
        return f2py.dorgqr(qr_[:, :n], tau_)

    f2py_calls = {     # the raw routines through scipy.linalg.lapack (what solver/ calls now)
        "cholesky": lambda: f2py.dpotrf(s, lower=1),
        "cho_solve": lambda: f2py.dpotrs(l, b, lower=1),
        "solve_triangular": lambda: f2py.dtrtrs(l, b, lower=1),
        "qr_pivoted": qr_f2py,
        "ormqr": ormqr_f2py,
        "eigh": lambda: f2py.dsyevd(s),
        "svd": lambda: f2py.dgesdd(a, full_matrices=0),
    }
    ours = {
        "cholesky": lambda: lapack.cholesky(s),
        "cho_solve": lambda: lapack.cho_solve(l, b),
        "solve_triangular": lambda: lapack.solve_triangular(l, b, True, False),
        "qr_pivoted": lambda: lapack.qr_pivoted(a, False),
        "ormqr": lambda: lapack.ormqr(qr, tau, b, False),
        "eigh": lambda: lapack.eigh(s),
        "svd": lambda: lapack.svd(a),
    }
    loop_args = {"cholesky": (s,), "cho_solve": (l, b), "solve_triangular": (l, b),
                 "qr_pivoted": (a,), "ormqr": (qr, tau, b), "eigh": (s,), "svd": (a,)}
    row = {}
    for name in WRAPPERS:
        cands = {"scipy_us": scipy_calls[name], "f2py_us": f2py_calls[name],
                 "ours_from_python_us": ours[name]}
        if loops is not None:
            cands["ours_in_compiled_loop_us"] = ("loop", loops[name], loop_args[name])
        row[name] = {k: 1e6 * v for k, v in interleaved(cands).items()}
    return row


def main(argv=None) -> None:
    ap = parser(__doc__, "bench_jit_lapack", plot_help="save no figure (per-call times)")
    ap.add_argument("--sizes", default="7,38,74", help="matrix sizes n (default 7,38,74)")
    ap.add_argument("--no-cold", action="store_true",
                    help="skip the empty-cache and warm-cache subprocesses")
    ap.add_argument("--core", action="store_true",
                    help="also the whole numeric core's first compile and cache load (minutes)")
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    compiled = jit.JIT_ENABLED
    print(f"numba {version('numba') or 'not installed'}, llvmlite {version('llvmlite')}, "
          f"scipy {version('scipy')}, compiled: {compiled}")
    result: dict = {"script": "bench_jit_lapack", "compiled": compiled, "sizes": sizes,
                    "numba_version": version("numba"), "scipy_version": version("scipy"),
                    "cpu_count": os.cpu_count()}

    if compiled and not args.no_cold:
        with tempfile.TemporaryDirectory() as tmp:
            cold, cold_err = run_probe(Path(tmp))
            warm, _ = run_probe(Path(tmp))
        result["empty_cache"], result["warm_cache"] = cold, warm
        message = next((line for line in cold_err.splitlines()
                        if "compiling the numeric core" in line), None)
        result["first_compile_message"] = message
        print("\nfirst call of each wrapper in a new process (n = 7, seconds)")
        print(f"{'':18s} {'empty cache':>12s} {'warm cache':>11s}")
        print(f"{'import':18s} {cold['import_s']:12.2f} {warm['import_s']:11.2f}   "
              "(warm: numpy + scipy {numpy_scipy_s:.2f}, numba {numba_s:.2f}, "
              "solver {solver_s:.2f})".format(**warm["import_parts"]))
        for name in WRAPPERS:
            print(f"{name:18s} {cold['first_call_s'][name]:12.2f} {warm['first_call_s'][name]:11.3f}")
        total_c, total_w = (sum(d["first_call_s"].values()) for d in (cold, warm))
        print(f"{'all wrappers':18s} {total_c:12.2f} {total_w:11.3f}")
        print(f"cache: empty run {cold['cache_misses']} compiled / {cold['cache_hits']} loaded; "
              f"warm run {warm['cache_misses']} compiled / {warm['cache_hits']} loaded")
        print(f"first-compile log line: {message!r}")
        if warm["cache_misses"] != 0 or warm["cache_hits"] != len(WRAPPERS):
            print("the warm run recompiled: the cache does not work")
            write_outputs(args, result, "bench_jit_lapack.png", plot, result)
            raise SystemExit(1)

    if compiled and args.core:
        with tempfile.TemporaryDirectory() as tmp:
            cold, cold_err = run_probe(Path(tmp), CORE_PROBE, timeout=1800)
            warm, warm_err = run_probe(Path(tmp), CORE_PROBE, timeout=1800)
        message = next((line for line in cold_err.splitlines()
                        if "compiling the numeric core" in line), None)
        result["core"] = {"empty_cache": cold, "warm_cache": warm,
                          "first_compile_message": message}
        print("\nthe whole numeric core in a new process (one cold solve of c_mixnp_n20_p4_s1)")
        print(f"{'':18s} {'empty cache':>12s} {'warm cache':>11s}")
        for key, label in (("import_s", "import"), ("first_solve_s", "first solve"),
                           ("second_solve_s", "second solve")):
            print(f"{label:18s} {cold[key]:12.2f} {warm[key]:11.3f}")
        print(f"first-compile log line: {message!r}")
        if any("compiling the numeric core" in line for line in warm_err.splitlines()):
            print("the warm run recompiled: the cache does not work")
            write_outputs(args, result, "bench_jit_lapack.png", plot, result)
            raise SystemExit(1)

    loops = None
    if compiled:
        t0 = time.perf_counter()
        loops = compiled_loops()
        result["loop_setup_s"] = time.perf_counter() - t0
    per_size = {}
    for n in sizes:
        per_size[n] = time_size(n, loops)
    result["per_call"] = per_size

    print("\nper call, microseconds (median of interleaved batches); ratios: ours / f2py")
    print("scipy: scipy.linalg's function; f2py: the raw routine(s) through scipy.linalg.lapack")
    hdr = (f"{'wrapper':18s} {'n':>3s} {'scipy':>8s} {'f2py':>8s} {'ours (Python)':>14s} "
           f"{'ratio':>6s}")
    if compiled:
        hdr += f" {'ours (compiled)':>16s} {'ratio':>6s}"
    print(hdr)
    print("-" * len(hdr))
    for name in WRAPPERS:
        for n in sizes:
            e = per_size[n][name]
            line = (f"{name:18s} {n:3d} {e['scipy_us']:8.1f} {e['f2py_us']:8.1f} "
                    f"{e['ours_from_python_us']:14.1f} "
                    f"{e['ours_from_python_us'] / e['f2py_us']:6.2f}")
            if compiled:
                line += (f" {e['ours_in_compiled_loop_us']:16.1f} "
                         f"{e['ours_in_compiled_loop_us'] / e['f2py_us']:6.2f}")
            print(line)
    write_outputs(args, result, "bench_jit_lapack.png", plot, result)


def plot(path: Path, result: dict):
    """Per-call times per wrapper and size (log scale)."""
    plt = pyplot()
    if plt is None or "per_call" not in result:
        return None
    sizes = result["sizes"]
    kinds = [("scipy_us", "scipy.linalg function", "#d62728"),
             ("f2py_us", "scipy.linalg.lapack (f2py)", "#ff9896"),
             ("ours_from_python_us", "ours from Python", "#7f7f7f")]
    if result["compiled"]:
        kinds.append(("ours_in_compiled_loop_us", "ours in compiled code", "#1f77b4"))
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.6), sharey=True)
    axes = np.atleast_1d(axes)
    width = 0.8 / len(kinds)
    for ax, n in zip(axes, sizes):
        for i, (key, label, colour) in enumerate(kinds):
            vals = [result["per_call"][n][w][key] for w in WRAPPERS]
            ax.bar(np.arange(len(WRAPPERS)) + (i - (len(kinds) - 1) / 2) * width, vals, width,
                   color=colour, label=label)
        ax.set_yscale("log")
        ax.set_xticks(range(len(WRAPPERS)))
        ax.set_xticklabels(WRAPPERS, rotation=40, ha="right", fontsize=8)
        ax.set_title(f"n = {n}")
    axes[0].set_ylabel("time per call (us)")
    legend_outside(axes[-1])
    return save(fig, path, plt)


if __name__ == "__main__":
    main()
